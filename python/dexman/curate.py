"""The curation engine: demos in, a skill dataset out (``dexman curate``).

Per demo, in a worker: perceive → scene (alignment and stable placement, §3.3) → retarget →
train (residual PPO, §3.4) → evaluate (10 rollouts, §4.2). Each stage's artifact is cached
in ``WORK/<config hash>/<demo id>/`` and written atomically, so a rerun (or a run resumed
after a kill) skips what is done and a changed config starts afresh. The successful rollouts
come back to the parent process, the only writer of the dataset, which appends them as
episodes (:class:`dexman.datasets.DatasetWriter`) with their trajectory→mask IoU (§4.3).

Faults stay with their demo: a demo that cannot be read, a stage that raises, a worker that
dies (each demo runs in a process of its own) are reported in the summary and the others go
on. Only when no demo could be processed at all is the run a failure.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing as mp
import multiprocessing.connection
import os
import pickle
import shutil
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dexman._artifacts import atomic_write
from dexman.errors import DexmanError, InvalidInputError
from dexman.perception import PerceptionConfig
from dexman.rl.runs import TrainConfig

__all__ = ["STAGES", "CurateConfig", "curate", "process_demo"]

STAGES = ("perceive", "scene", "retarget", "train", "evaluate")
FAULT_ENV = "DEXMAN_FAULT"
"""Test hook: ``<demo id>:<stage>:<raise|exit|kill>`` makes that stage of that demo fail in
the given way, to exercise fault isolation end to end."""


@dataclass(frozen=True)
class CurateConfig:
    """Settings of a curation run; its hash names the work dir and tags every episode."""

    train: TrainConfig = field(default_factory=TrainConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    rollouts: int = 10
    """Evaluation rollouts per demo; the successful ones become episodes."""
    seed: int = 0
    place: bool = True
    """Replace the perceived first pose by a stable one nearby (§3.3)."""
    robot: str = "g1_shadow"

    def __post_init__(self) -> None:
        if not (isinstance(self.rollouts, int) and self.rollouts >= 1):
            raise InvalidInputError(f"rollouts: a positive integer, got {self.rollouts!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> CurateConfig:
        d = dict(d)
        try:
            train = TrainConfig.from_dict(d.pop("train", {}))
            p = dict(d.pop("perception", {}))
            if "scales" in p:
                p["scales"] = tuple(p["scales"])
            return cls(train=train, perception=PerceptionConfig(**p), **d)
        except TypeError as exc:
            raise InvalidInputError(f"config: {exc}") from exc

    def hash(self) -> str:
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


PRESETS = {
    "default": CurateConfig(),
    # The bundled samples in minutes on two cores (``make demo``).
    "demo": CurateConfig(train=TrainConfig(num_envs=64, updates=60)),
}


# --------------------------------------------------------------------------- one demo


def demo_id(path: Path, root: Path) -> str:
    """A stable name for a demo: its path under the videos folder, ``/`` as ``__``."""
    rel = path.relative_to(root) if path != root else Path(path.name)
    return "__".join(rel.with_suffix("").parts) if path.is_file() else "__".join(rel.parts)


def _atomic_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, lambda p: p.write_bytes(data))


def _fault(name: str, stage: str) -> None:
    spec = os.environ.get(FAULT_ENV, "")
    if not spec:
        return
    d, s, how = [*spec.split(":"), "raise"][:3]
    if d != name or s != stage:
        return
    if how == "exit":
        os._exit(3)
    if how == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    raise RuntimeError(f"injected fault in {stage}")


def _task_text(demo, track) -> str:
    """The episode's task string: ``task.txt`` of the demo when there is one, else what the
    track shows (which hands, which object)."""
    src = Path(demo.path)
    f = (src if src.is_dir() else src.parent) / "task.txt"
    if src.is_dir() and f.exists():
        text = f.read_text().strip()
        if text:
            return text
    used = track.hand_valid.any(axis=0)
    hands = "both hands" if used.all() else ("the left hand" if used[0] else "the right hand")
    obj = getattr(demo, "mesh_name", None) or "object"
    return f"manipulate the {obj} with {hands} as demonstrated"


def _mask_iou(track, C: np.ndarray, object_poses: np.ndarray, frames: np.ndarray):
    """Mean IoU (§4.3) of the simulated object rendered into the demo camera against the
    demo's masks, over the frames whose mask is not empty; None without masks.

    ``object_poses (L, 4, 4)`` simulator-world poses at reference ``frames (L,)``; the world
    is the demo's simulator frame moved by the placement correction ``C``.
    """
    from dexman import geom

    if track.masks is None:
        return None
    H, W = track.masks.shape[1:]
    T_cam_world = np.linalg.inv(C @ track.T_sim_cam)
    rendered = geom.rasterize(
        track.vertices, track.faces, T_cam_world @ object_poses, track.K, H, W
    ).mask
    demo = track.masks[frames]
    keep = demo.reshape(len(demo), -1).any(axis=1)
    if not keep.any():
        return None
    return float(np.mean(geom.mask_iou(rendered[keep], demo[keep])))


def process_demo(
    path: str, name: str, work: str, config: dict, threads: int | None = None, say=print
) -> dict:
    """Runs (or resumes) every stage of one demo; returns its summary and episodes.

    Args:
        path: the demo (folder, video or mocap npz).
        name: its id (:func:`demo_id`).
        work: the demo's work dir (stage artifacts).
        config: :meth:`CurateConfig.to_dict`.
        threads: Rust and torch threads for this demo (default: all cores).
        say: called with one line per stage.

    Returns:
        ``{"demo", "source", "stage", "error", "times", "metrics", "episodes", ...}``;
        ``stage`` is the last stage finished, ``episodes`` the successful rollouts (the
        arrays of :func:`dexman.rl.runs.evaluate` with ``record``, plus ``"meta"``).
        Errors of the demo or a stage are caught and returned in ``error``.
    """
    import torch

    from dexman import geom, perception, pipeline, sim
    from dexman.retarget import Reference, retarget
    from dexman.rl import runs
    from dexman.sources import load_demo

    if threads:
        geom.set_num_threads(threads)
        torch.set_num_threads(threads)
    started = time.perf_counter()
    cfg = CurateConfig.from_dict(config)
    wd = Path(work)
    wd.mkdir(parents=True, exist_ok=True)
    out: dict[str, Any] = {
        "demo": name,
        "source": str(path),
        "stage": None,
        "error": None,
        "times": {},
        "metrics": {},
        "episodes": [],
    }
    stage = "load"
    try:
        demo = load_demo(path)
        for stage in STAGES:
            done = wd / f"{stage}.done.json"
            cached = done.exists()
            t0 = time.perf_counter()
            if stage == "perceive":
                if not cached:
                    _fault(name, stage)
                    track = perception.perceive(demo, cfg.perception)
                    track.save(wd / "track")
                track = perception.HandObjectTrack.load(wd / "track")
            elif stage == "scene":
                if not cached:
                    _fault(name, stage)
                    scene, C = pipeline.scene_from_track(track, place=cfg.place, seed=cfg.seed)
                    scene.save(wd / "scene")
                    np.save(wd / "scene" / "correction.npy", C)
                scene = sim.Scene.load(wd / "scene")
                C = np.load(wd / "scene" / "correction.npy")
                hands = track.hands @ C[:3, :3].T + C[:3, 3]  # the placed scene's frame
            elif stage == "retarget":
                if not cached:
                    _fault(name, stage)
                    retarget(hands, fps=track.fps, robot=cfg.robot).save(wd / "reference")
                reference = Reference.load(wd / "reference")
            elif stage == "train":
                if not cached:
                    _fault(name, stage)
                    data = pipeline.task_data(track, reference=reference, scene=(scene, C))
                    runs.train(data, wd / "run", cfg.train, resume=True, log=lambda m: None)
            elif stage == "evaluate":
                if not cached:
                    _fault(name, stage)
                    metrics, episodes = runs.evaluate(
                        wd / "run", cfg.rollouts, seed=cfg.seed, record=True
                    )
                    kept = [e for e in episodes if e["meta"]["success"]]
                    for e in kept:
                        poses = e["observation.object_pose"][:, 0]
                        e["meta"]["mask_iou"] = _mask_iou(track, C, poses, e["frame"])
                    ious = [e["meta"]["mask_iou"] for e in kept]
                    ious = [v for v in ious if v is not None]
                    metrics["mask_iou"] = float(np.mean(ious)) if ious else None
                    metrics["episodes"] = len(kept)
                    metrics["mask_iou_perception"] = _mask_iou(
                        track, C, C @ track.object_poses, np.arange(track.num_frames)
                    )
                    _atomic_bytes(wd / "episodes.pkl", pickle.dumps(kept))
                    _atomic_bytes(wd / "metrics.json", json.dumps(metrics).encode())
                out["metrics"] = json.loads((wd / "metrics.json").read_text())
                out["episodes"] = pickle.loads((wd / "episodes.pkl").read_bytes())
            if cached:
                secs = json.loads(done.read_text())["seconds"]
            else:
                secs = time.perf_counter() - t0
                _atomic_bytes(done, json.dumps({"seconds": secs}).encode())
            out["times"][stage] = secs
            out["stage"] = stage
            say(f"{name}: {stage} {'cached' if cached else 'done'} ({secs:.1f} s)")
    except KeyboardInterrupt:
        raise
    except Exception as exc:
        detail = str(exc) if isinstance(exc, DexmanError) else f"{type(exc).__name__}: {exc}"
        out["error"] = f"{stage}: {detail}"
        if not isinstance(exc, DexmanError):
            out["traceback"] = traceback.format_exc()
        say(f"{name}: {stage} failed: {detail}")
        out["seconds"] = time.perf_counter() - started
        return out
    out["task"] = _task_text(demo, track)
    out["fps"] = track.fps
    out["camera"] = None
    if track.masks is not None:
        H, W = track.masks.shape[1:]
        out["camera"] = {
            "K": track.K.tolist(),
            "T_world_cam": (C @ track.T_sim_cam).tolist(),
            "height": int(H),
            "width": int(W),
        }
    out["mesh"] = (track.vertices, track.faces)
    out["robot_base"] = scene.robot_base.tolist()
    out["table"] = dataclasses.asdict(scene.table)
    out["human_keypoints"] = pipeline.human_keypoints(hands)
    out["reference_q"] = reference.q
    out["joint_names"] = list(reference.joint_names)
    out["targets"] = C @ track.object_poses
    out["seconds"] = time.perf_counter() - started
    return out


# --------------------------------------------------------------------------- executors


def _worker(path, name, work, config, threads, conn) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    res = process_demo(path, name, work, config, threads, say=conn.send)
    _atomic_bytes(Path(work) / "result.pkl", pickle.dumps(res))
    conn.close()


def _drain(conn, emit) -> bool:
    """Emits every line waiting on ``conn``; False once its worker's end is closed.

    A worker killed in the middle of a send leaves a partial message: that reads as the
    end of the pipe, never as a hang."""
    try:
        while conn.poll():
            emit(conn.recv())
        return True
    except (EOFError, OSError, pickle.UnpicklingError):
        conn.close()
        return False


def _run_local(jobs, workers: int, threads: int, emit, finish) -> None:
    """One process per demo (so a crash takes only its demo), ``workers`` at a time.

    Each worker has a pipe of its own for its progress lines. A queue shared by all
    workers would not do: a worker killed halfway through writing a line leaves a partial
    message in the shared pipe, and the parent's next read waits for its rest forever
    (the other workers keep the pipe open)."""
    ctx = mp.get_context("spawn")
    todo = list(jobs)
    running: dict[str, list] = {}  # name -> [process, pipe end or None, job]
    try:
        while todo or running:
            while todo and len(running) < workers:
                job = todo.pop(0)
                recv, send = ctx.Pipe(duplex=False)
                p = ctx.Process(
                    target=_worker,
                    args=(job["path"], job["name"], job["work"], job["config"], threads, send),
                    daemon=True,
                )
                p.start()
                send.close()  # the worker holds the only write end: its death reads as EOF
                job["launched"] = time.perf_counter()
                running[job["name"]] = [p, recv, job]
            waits = [r[1] for r in running.values() if r[1] is not None]
            waits += [r[0].sentinel for r in running.values()]
            mp.connection.wait(waits, timeout=0.5)
            for name, entry in list(running.items()):
                p, conn, job = entry
                if conn is not None and not _drain(conn, emit):
                    entry[1] = conn = None
                if p.is_alive():
                    continue
                p.join()
                if conn is not None:
                    _drain(conn, emit)
                    conn.close()
                del running[name]
                res_path = Path(job["work"]) / "result.pkl"
                if p.exitcode == 0 and res_path.exists():
                    res = pickle.loads(res_path.read_bytes())
                    res_path.unlink()
                else:
                    code = p.exitcode
                    why = (
                        f"killed by {signal.Signals(-code).name}"
                        if code is not None and code < 0
                        else f"exit status {code}"
                    )
                    res = _dead(job, f"the worker died ({why})")
                    emit(f"{name}: {res['error']}")
                finish(res)
    finally:
        for p, *_ in running.values():
            p.terminate()
        for p, *_ in running.values():
            p.join(5)


def _dead(job: dict, why: str) -> dict:
    stages = [s for s in STAGES if (Path(job["work"]) / f"{s}.done.json").exists()]
    return {
        "seconds": time.perf_counter() - job.get("launched", time.perf_counter()),
        "demo": job["name"],
        "source": job["path"],
        "stage": stages[-1] if stages else None,
        "error": why,
        "times": {},
        "metrics": {},
        "episodes": [],
    }


def _run_ray(jobs, workers: int, threads: int, address: str | None, emit, finish) -> None:
    """One Ray task per demo; a task that raises or whose worker dies fails only its demo.
    The work dir must be on a filesystem every node sees."""
    try:
        import ray
    except ImportError as exc:
        raise DexmanError("--executor ray needs Ray: pip install 'dexman[ray]'") from exc
    if not ray.is_initialized():
        kw = {"address": address} if address else {"num_cpus": workers * threads}
        ray.init(log_to_driver=True, include_dashboard=False, **kw)
    remote = ray.remote(num_cpus=threads, max_retries=0)(process_demo)
    refs = {}
    for j in jobs:
        j["launched"] = time.perf_counter()
        refs[remote.remote(j["path"], j["name"], j["work"], j["config"], threads)] = j
    while refs:
        ready, _ = ray.wait(list(refs), num_returns=1)
        job = refs.pop(ready[0])
        try:
            res = ray.get(ready[0])
        except Exception as exc:
            res = _dead(job, f"the Ray task failed ({type(exc).__name__}: {exc})")
            emit(f"{job['name']}: {res['error']}")
        finish(res)


# --------------------------------------------------------------------------- the run


def _existing(writer) -> dict[tuple[str, str], set[int]]:
    """Rollouts already in the dataset by ``(demo, config hash)``."""
    out: dict[tuple[str, str], set[int]] = {}
    for e in writer.episodes:
        m = json.loads(e["meta"])
        out.setdefault((m.get("demo"), m.get("config_hash")), set()).add(m.get("rollout"))
    return out


def _write_episodes(
    writer, res: dict, cfg_hash: str, cfg: CurateConfig, present: set[int]
) -> list[int]:
    """Appends the demo's successful rollouts that are not ``present`` yet (a run killed
    between two episodes of a demo leaves some); returns their episode indices."""
    from dexman import __version__

    if all(k in present for k in range(len(res["episodes"]))):
        return []
    import trimesh

    asset = f"assets/{res['demo']}.obj"
    obj = trimesh.Trimesh(*res["mesh"], process=False).export(file_type="obj")
    _atomic_bytes(writer.root / asset, obj.encode())
    written = []
    for k, e in enumerate(res["episodes"]):
        if k in present:
            continue
        fr = e["frame"]
        frames = {k2: v for k2, v in e.items() if k2 not in ("meta", "frame")}
        frames["reference.q"] = res["reference_q"][fr]
        frames["reference.object_pose"] = res["targets"][fr][:, None]
        human = res["human_keypoints"][fr]
        frames["reference.human_valid"] = np.isfinite(human).all(axis=(2, 3))
        frames["reference.human_keypoints"] = np.nan_to_num(human)  # 0 where not detected
        meta = {
            "demo": res["demo"],
            "source": res["source"],
            "rollout": k,
            "object_mesh": asset,
            "success": e["meta"]["success"],
            "E_t": e["meta"]["E_t"],
            "E_r": e["meta"]["E_r"],
            "mask_iou": e["meta"].get("mask_iou"),
            "camera": res["camera"],
            "robot_base": res["robot_base"],
            "table": res["table"],
            "config_hash": cfg_hash,
            "seed": cfg.seed,
            "dexman_version": __version__,
        }
        joints = res["joint_names"]
        names = {k: joints for k in ("observation.state", "observation.velocity", "action")}
        names["reference.q"] = joints
        written.append(writer.add_episode(frames, res["task"], meta, names))
    return written


def find_jobs(videos: Path, work: Path, cfg: CurateConfig) -> list[dict]:
    from dexman.sources import find_demos

    demos = find_demos(videos)
    if not demos:
        raise DexmanError(
            f"{videos}: no demos found (folders with a video or frames/, videos, mocap .npz)"
        )
    h = cfg.hash()
    return [
        {
            "path": str(d),
            "name": demo_id(d, videos),
            "work": str(work / h / demo_id(d, videos)),
            "config": cfg.to_dict(),
        }
        for d in demos
    ]


def _row(res: dict, seconds: float, episodes: int) -> dict:
    m = res.get("metrics") or {}
    return {
        "demo": res["demo"],
        "source": res["source"],
        "stage": res["stage"],
        "success_rate": m.get("success_rate"),
        "E_r": m.get("E_r"),
        "E_t": m.get("E_t"),
        "baseline_success_rate": m.get("baseline_success_rate"),
        "mask_iou": m.get("mask_iou"),
        "episodes": episodes,
        "seconds": seconds,
        "stage_seconds": res.get("times", {}),
        "error": res["error"],
    }


def _fmt(v, pct=False) -> str:
    if v is None:
        return "-"
    return f"{v:.0%}" if pct else f"{v:.3f}"


def summary_table(rows: list[dict]) -> str:
    head = ["demo", "stage", "success", "E_r", "E_t", "mask IoU", "episodes", "time", "error"]
    body = [
        [
            r["demo"],
            r["stage"] or "-",
            _fmt(r["success_rate"], pct=True),
            _fmt(r["E_r"]),
            _fmt(r["E_t"]),
            _fmt(r["mask_iou"]),
            str(r["episodes"]),
            f"{r['seconds']:.0f} s",
            (r["error"] or "")[:60],
        ]
        for r in rows
    ]
    widths = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    lines = [
        "  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)) for row in [head, *body]
    ]
    return "\n".join(lines)


def curate(
    videos: str | os.PathLike,
    out: str | os.PathLike,
    config: CurateConfig | None = None,
    *,
    workers: int | None = None,
    executor: str = "local",
    address: str | None = None,
    resume: bool = True,
    work: str | os.PathLike | None = None,
    log=print,
) -> dict:
    """Curates every demo under ``videos`` into the dataset ``out``; returns the report.

    Args:
        workers: demos processed at once (default: one per two cores, at least one); each
            gets ``cores // workers`` threads.
        executor: ``"local"`` (a process per demo) or ``"ray"`` (a task per demo;
            ``address`` of a cluster, else a local Ray).
        resume: reuse the cached stages and skip demos whose episodes are in the dataset;
            ``False`` recomputes every stage (episodes already written are kept, not doubled).
        work: the stage cache (default ``out/.work``).

    The report (also ``out/report.json``) has one row per demo: stage reached, success rate,
    ``E_r``, ``E_t``, mask IoU, episodes written, wall time, error. ``report["processed"]``
    counts the demos that got through every stage.
    """
    from dexman.datasets import DatasetError, DatasetWriter, check_writable

    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        tqdm = None
    cfg = config or CurateConfig()
    if executor not in ("local", "ray"):
        raise InvalidInputError(f"executor: local or ray, got {executor!r}")
    videos, out = Path(videos), Path(out)
    if not videos.is_dir():
        raise DexmanError(f"{videos}: not a folder")
    work = Path(work) if work is not None else out / ".work"
    cfg_hash = cfg.hash()
    jobs = find_jobs(videos, work, cfg)
    check_writable(out)
    writer = None
    if (out / "meta" / "info.json").exists():
        writer = DatasetWriter(out, fps=json.loads((out / "meta" / "info.json").read_text())["fps"])
    try:
        work.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DatasetError(f"{work}: cannot write the stage cache here ({exc})") from exc
    if not resume:
        for j in jobs:
            shutil.rmtree(j["work"], ignore_errors=True)
    done_before = _existing(writer) if writer else {}
    cores = os.cpu_count() or 1
    n_workers = max(1, min(len(jobs), workers or max(1, cores // 2)))
    threads = max(1, cores // n_workers)
    rows: list[dict] = []
    started = time.perf_counter()
    todo = []
    for j in jobs:
        present = done_before.get((j["name"], cfg_hash), set())
        metrics = Path(j["work"]) / "metrics.json"
        m = json.loads(metrics.read_text()) if metrics.exists() else {}
        if resume and present and len(present) == m.get("episodes"):
            res = {"demo": j["name"], "source": j["path"], "stage": "evaluate", "error": None,
                   "times": {}, "metrics": m, "episodes": []}  # fmt: skip
            rows.append(_row(res, 0.0, len(present)))
            log(f"{j['name']}: already in the dataset, skipped")
        else:
            todo.append(j)
    bar = (
        tqdm(
            total=len(jobs),
            initial=len(rows),
            unit="demo",
            file=sys.stderr,
            disable=not sys.stderr.isatty(),
        )
        if tqdm
        else None
    )
    emit = bar.write if bar is not None and not bar.disable else log

    def finish(res: dict) -> None:
        nonlocal writer
        written: list[int] = []
        if res["error"] is None and res["episodes"]:
            try:
                if writer is None:
                    writer = DatasetWriter(out, fps=res["fps"])
                present = done_before.get((res["demo"], cfg_hash), set())
                written = _write_episodes(writer, res, cfg_hash, cfg, present)
            except (OSError, DexmanError) as exc:
                res["error"] = f"writing the dataset: {exc}"
                emit(f"{res['demo']}: {res['error']}")
        rows.append(_row(res, res.get("seconds", 0.0), len(written)))
        if bar:
            bar.update(1)

    interrupted = False
    try:
        if executor == "local":
            _run_local(todo, n_workers, threads, emit, finish)
        else:
            _run_ray(todo, n_workers, threads, address, emit, finish)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar:
            bar.close()
    order = {j["name"]: k for k, j in enumerate(jobs)}
    rows.sort(key=lambda r: order[r["demo"]])
    processed = sum(1 for r in rows if r["error"] is None and r["stage"] == STAGES[-1])
    report = {
        "videos": str(videos),
        "dataset": str(out),
        "config_hash": cfg_hash,
        "demos": len(jobs),
        "processed": processed,
        "episodes": sum(r["episodes"] for r in rows),
        "interrupted": interrupted,
        "seconds": time.perf_counter() - started,
        "rows": rows,
    }
    try:
        _atomic_bytes(out / "report.json", json.dumps(report, indent=2).encode())
    except OSError as exc:
        log(f"could not write {out / 'report.json'}: {exc}")
    log(summary_table(rows))
    if interrupted:
        raise KeyboardInterrupt
    return report
