"""Where a curation's demos run: a process each on this machine, or a Ray task each.

Both take jobs (``{"path", "name", "work", "config"}``), the function that runs one
(``task(path, name, work, config, threads, say=, digest=, progress=)``, a module-level
function, as :func:`dexman.curate.process_demo`) and the one that says how a job whose worker
died ended (``dead(job, why)``); they call ``finish(result)`` once per job with ``task``'s
result or ``dead``'s. Progress lines go to ``emit``. A job's fault never stops the others.
The executors import nothing of what they run.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection
import os
import pickle
import signal
import time
from pathlib import Path

from dexman._artifacts import atomic_write
from dexman._faults import fault
from dexman.errors import DexmanError

__all__ = ["run_local", "run_ray"]


def _stop_with_parent(parent: int) -> None:
    """Asks the kernel to end this process when its parent dies (Linux), so that a worker
    whose curate run was killed does not go on training for nobody."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # elsewhere, a send to the gone parent's pipe ends the worker
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def _worker(task, path, name, work, config, threads, conn, parent, digest="") -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    _stop_with_parent(parent)

    def say(line) -> None:
        try:
            conn.send(line)
        except OSError:  # the parent is gone: nobody waits for this demo any more
            os._exit(1)

    last = [0.0]

    def progress(stage: str, done: int, total: int) -> None:
        now = time.monotonic()
        if done >= total or now - last[0] > 0.5:  # a few updates a second at most
            last[0] = now
            say(("progress", stage, done, total))

    res = task(path, name, work, config, threads, say=say, digest=digest, progress=progress)
    try:
        fault(name, "result")
        atomic_write(Path(work) / "result.pkl", lambda p: p.write_bytes(pickle.dumps(res)))
    except OSError as exc:  # a full stage cache: the result goes through the pipe instead
        res.note = f"its result could not be saved in {work} ({exc})"
        try:
            conn.send(res)
        except OSError:
            os._exit(1)
    conn.close()


def _drain(conn, emit, results: list | None = None, progress=None) -> bool:
    """Emits every line waiting on ``conn`` (progress ``("progress", stage, done, total)``
    goes to ``progress(stage, done, total)``, a result sent instead of a line to
    ``results``); False once its worker's end is closed.

    A worker killed in the middle of a send leaves a partial message: that reads as the
    end of the pipe, never as a hang."""
    try:
        while conn.poll():
            msg = conn.recv()
            if isinstance(msg, str):
                emit(msg)
            elif isinstance(msg, tuple) and msg and msg[0] == "progress":
                if progress is not None:
                    progress(*msg[1:])
            elif results is not None:
                results.append(msg)
        return True
    except (EOFError, OSError, pickle.UnpicklingError):
        conn.close()
        return False


def run_local(jobs, task, dead, workers: int, threads: int, emit, finish,
              progress=None) -> None:  # fmt: skip
    """One process per demo (so a crash takes only its demo), ``workers`` at a time.

    Each worker has a pipe of its own for its progress lines. A queue shared by all
    workers would not do: a worker killed halfway through writing a line leaves a partial
    message in the shared pipe, and the parent's next read waits for its rest forever
    (the other workers keep the pipe open). ``progress(name, stage, done, total)`` gets the
    workers' progress as their long stages go."""
    ctx = mp.get_context("spawn")
    todo = list(jobs)
    running: dict[str, list] = {}  # name -> [process, pipe end or None, job, sent results]
    try:
        while todo or running:
            while todo and len(running) < workers:
                job = todo.pop(0)
                recv, send = ctx.Pipe(duplex=False)
                p = ctx.Process(
                    target=_worker,
                    args=(task, job["path"], job["name"], job["work"], job["config"], threads, send,
                          os.getpid(), job.get("digest", "")),
                    daemon=True,
                )  # fmt: skip
                p.start()
                send.close()  # the worker holds the only write end: its death reads as EOF
                job["launched"] = time.perf_counter()
                running[job["name"]] = [p, recv, job, []]
            waits = [r[1] for r in running.values() if r[1] is not None]
            waits += [r[0].sentinel for r in running.values()]
            mp.connection.wait(waits, timeout=0.5)
            for name, entry in list(running.items()):
                p, conn, job, sent = entry
                tell = None if progress is None else (lambda *a, n=name: progress(n, *a))
                if conn is not None and not _drain(conn, emit, sent, tell):
                    entry[1] = conn = None
                if p.is_alive():
                    continue
                p.join()
                if conn is not None:
                    _drain(conn, emit, sent, tell)
                    conn.close()
                del running[name]
                res_path = Path(job["work"]) / "result.pkl"
                if p.exitcode == 0 and sent:
                    res = sent[-1]
                    emit(f"{name}: {res.note}")
                elif p.exitcode == 0 and res_path.exists():
                    res = pickle.loads(res_path.read_bytes())
                    res_path.unlink()
                else:
                    code = p.exitcode
                    why = (
                        f"killed by {signal.Signals(-code).name}"
                        if code is not None and code < 0
                        else f"exit status {code}"
                    )
                    res = dead(job, f"the worker died ({why})")
                    emit(f"{name}: {res.error}")
                finish(res)
    finally:
        for p, *_ in running.values():
            p.terminate()
        for p, *_ in running.values():
            p.join(5)


def _probe(address: str, timeout: float) -> None:
    """Raises :class:`DexmanError` unless a TCP connection to the Ray address ``host:port``
    (or ``ray://host:port``) opens within ``timeout`` s; ``auto`` and ``local`` are Ray's to
    resolve."""
    import socket

    if address in ("auto", "local"):
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not (sep and host and port.isdigit()):
        raise DexmanError(f"--address {address!r}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise DexmanError(
            f"--address {address}: no Ray cluster answers there within {timeout:g} s ({exc})"
        ) from exc


_RAY_PROBE = (
    "import sys, ray\n"
    "ray.init(address=sys.argv[1], include_dashboard=False, log_to_driver=False)\n"
    "ray.shutdown()\n"
)


def _init_ray(ray, address: str | None, num_cpus: int, timeout: float) -> None:
    """``ray.init``, its wait for a cluster bounded by ``timeout`` s. ``ray.init`` itself
    cannot be bounded here: it blocks in Ray's own code (two minutes for a port that is not
    Ray), and run in a thread it ties the local instance's processes to that thread, which
    end with it. So a cluster's address is first tried by a TCP connection, then by a Ray
    client in a child process killed after ``timeout``."""
    import subprocess
    import sys

    if address:
        _probe(address, timeout)
        try:
            done = subprocess.run([sys.executable, "-c", _RAY_PROBE, address], timeout=timeout,
                                  capture_output=True, text=True)  # fmt: skip
        except subprocess.TimeoutExpired:
            raise DexmanError(
                f"--address {address}: no Ray cluster answered within {timeout:g} s (--ray-timeout)"
            ) from None
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or ["no message"])[-1]
            raise DexmanError(f"--address {address}: Ray could not connect ({last})")
        ray.init(address=address, log_to_driver=True, include_dashboard=False)
    else:
        ray.init(num_cpus=num_cpus, log_to_driver=True, include_dashboard=False)


def _call(task, *args, **kwargs):
    """``task(*args, **kwargs)``: a Ray task's body."""
    return task(*args, **kwargs)


RAY_RETRIES = 2
"""Times a demo is run again after its Ray worker or node was lost (not after its own error)."""


def _lost(ray, exc: BaseException) -> str | None:
    """Why ``exc`` means the task's worker or node was lost (so another may run it), or None
    for the task's own failure."""
    ex = ray.exceptions
    names = ("NodeDiedError", "WorkerCrashedError", "LocalRayletDiedError", "ObjectLostError",
             "OwnerDiedError")  # fmt: skip
    kinds = tuple(getattr(ex, n) for n in names if hasattr(ex, n))
    if isinstance(exc, kinds):
        return type(exc).__name__
    return None


def run_ray(jobs, task, dead, workers: int, threads: int, address: str | None, emit, finish,
            timeout: float = 60.0) -> None:  # fmt: skip
    """One Ray task per demo; a task that raises fails only its demo, and one whose worker or
    node is lost (a node killed, a worker crashed) runs again on another, up to
    :data:`RAY_RETRIES` times, resuming from the stage cache: the result's ``retries`` and
    ``note`` say so. The work dir must be on a filesystem every node sees. Connecting to the
    cluster (or starting a local one) that takes longer than ``timeout`` s is an error naming
    it."""
    try:
        import ray
    except ImportError as exc:
        raise DexmanError("--executor ray needs Ray: pip install 'dexman[ray]'") from exc
    if not ray.is_initialized():
        _init_ray(ray, address, workers * threads, timeout)
    # Ray takes a function or a class, not a partial: the task rides along as an argument.
    remote = ray.remote(num_cpus=threads, max_retries=0)(_call)
    refs = {}

    def submit(j) -> None:
        args = (task, j["path"], j["name"], j["work"], j["config"], threads)
        refs[remote.remote(*args, digest=j.get("digest", ""))] = j

    for j in jobs:
        j["launched"] = time.perf_counter()
        submit(j)
    while refs:
        ready, _ = ray.wait(list(refs), num_returns=1)
        job = refs.pop(ready[0])
        try:
            res = ray.get(ready[0])
        except Exception as exc:
            why = _lost(ray, exc)
            if why is not None and job.get("retries", 0) < RAY_RETRIES:
                job["retries"] = job.get("retries", 0) + 1
                job.setdefault("lost", []).append(why)
                emit(f"{job['name']}: its Ray worker or node was lost ({why}); running it again")
                submit(job)
                continue
            res = dead(job, f"the Ray task failed ({type(exc).__name__}: {exc})")
            emit(f"{job['name']}: {res.error}")
        if job.get("retries"):
            res.retries = job["retries"]
            again = f"run {job['retries'] + 1} times: its Ray worker or node was lost " + (
                f"({', '.join(job['lost'])})"
            )
            res.note = f"{res.note}; {again}" if res.note else again
        finish(res)
