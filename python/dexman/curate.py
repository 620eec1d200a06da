"""The curation engine: demos in, a skill dataset out (``dexman curate``).

Per demo, in a worker (:mod:`dexman.executors`), the stages of :mod:`dexman.stages` run in
order. Each stage's artifact is cached in ``WORK/<config hash>/<demo id>/<folder>/`` with a
``<stage>.done.json`` marker written after it, so a rerun (or a run resumed after a kill)
loads what is done and a changed config starts afresh. The evaluation comes back to the parent
process, the only writer of the dataset, which appends its successful rollouts as episodes
(:class:`dexman.datasets.DatasetWriter`).

Faults stay with their demo: a demo that cannot be read, a stage that raises, a worker that
dies are reported in the summary and the others go on. Only when no demo could be processed at
all is the run a failure.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from dexman._artifacts import atomic_write
from dexman.errors import DatasetError, DexmanError, InvalidInputError
from dexman.executors import run_local, run_ray
from dexman.stages import STAGES, Context
from dexman.stages.config import PRESETS, PipelineConfig
from dexman.stages.evaluate import Evaluation

__all__ = ["PRESETS", "CurateConfig", "DemoResult", "curate", "process_demo"]

CurateConfig = PipelineConfig
"""The settings of a curation run: those of every stage (:class:`PipelineConfig`)."""
FAULT_ENV = "DEXMAN_FAULT"
"""Test hook: ``<demo id>:<stage>:<raise|exit|kill>`` fails that stage of that demo so."""


@dataclass
class DemoResult:
    """What one demo's worker sends back: how far it got and its evaluation."""

    demo: str
    source: str
    stage: str | None = None
    """The last stage finished."""
    error: str | None = None
    times: dict[str, float] = field(default_factory=dict)
    """Seconds per stage (a cached stage reports the time it took when it ran)."""
    seconds: float = 0.0
    evaluation: Evaluation | None = None
    traceback: str | None = None


def _fault(name: str, stage: str) -> None:
    d, s, how = [*os.environ.get(FAULT_ENV, "").split(":"), "raise", "raise"][:3]
    if d != name or s != stage:
        return
    if how == "exit":
        os._exit(3)
    if how == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    raise RuntimeError(f"injected fault in {stage}")


def stages_done(work: Path) -> list[str]:
    """The stages whose ``<stage>.done.json`` marker is in a demo's work dir, in order."""
    return [s.name for s in STAGES if (work / f"{s.name}.done.json").exists()]


def _cached(stage, work: Path):
    """The stage's cached artifact, or None when it is not done or does not load."""
    try:
        if (work / f"{stage.name}.done.json").exists():
            return stage.artifact.load(work / stage.folder)
    except DexmanError:
        return None


def process_demo(
    path: str, name: str, work: str, config: dict, threads: int | None = None, say=print
) -> DemoResult:
    """Runs (or resumes from the cache in ``work``) every stage of the demo at ``path`` (a
    folder, video or mocap npz) named ``name``, with ``config`` (:meth:`CurateConfig.to_dict`)
    and ``threads`` Rust and torch threads (default: all cores); ``say`` gets one line per
    stage. Errors of the demo or of a stage are caught and returned in ``DemoResult.error``."""
    import torch

    from dexman import geom
    from dexman.sources import load_demo

    if threads:
        geom.set_num_threads(threads)
        torch.set_num_threads(threads)
    started = time.perf_counter()
    cfg, wd = CurateConfig.from_dict(config), Path(work)
    wd.mkdir(parents=True, exist_ok=True)
    out = DemoResult(name, str(path))
    stage_name, artifacts, stale = "load", {}, False
    try:
        demo = load_demo(path)
        for k, stage in enumerate(STAGES):
            stage_name, done, t0 = stage.name, wd / f"{stage.name}.done.json", time.perf_counter()
            art = _cached(stage, wd)
            cached = art is not None
            if not cached:
                _fault(name, stage.name)
                if stale:  # an input was recomputed: nothing of this stage's folder holds
                    shutil.rmtree(wd / stage.folder, ignore_errors=True)
                for later in STAGES[k:]:  # what follows a recomputed stage is stale
                    (wd / f"{later.name}.done.json").unlink(missing_ok=True)
                stale = True
                ctx = Context(demo, cfg, wd / stage.folder, say)
                stage.run(ctx, *(artifacts[i] for i in stage.inputs)).save(ctx.directory)
                art = stage.artifact.load(ctx.directory)
                secs = time.perf_counter() - t0
                atomic_write(done, lambda p, s=secs: p.write_text(json.dumps({"seconds": s})))
            else:
                secs = json.loads(done.read_text())["seconds"]
            artifacts[stage.name] = art
            out.times[stage.name], out.stage = secs, stage.name
            say(f"{name}: {stage.name} {'cached' if cached else 'done'} ({secs:.1f} s)")
    except Exception as exc:  # not KeyboardInterrupt: Ctrl-C stops the run
        detail = str(exc) if isinstance(exc, DexmanError) else f"{type(exc).__name__}: {exc}"
        out.error = f"{stage_name}: {detail}"
        if not isinstance(exc, DexmanError):
            out.traceback = traceback.format_exc()
        say(f"{name}: {stage_name} failed: {detail}")
    out.evaluation = artifacts.get("evaluate")
    out.seconds = time.perf_counter() - started
    return out


def _existing(writer) -> dict[tuple[str, str], set[int]]:
    """Rollouts already in the dataset by ``(demo, config hash)``."""
    out: dict[tuple[str, str], set[int]] = {}
    for e in writer.episodes:
        m = json.loads(e["meta"])
        out.setdefault((m.get("demo"), m.get("config_hash")), set()).add(m.get("rollout"))
    return out


def _write_episodes(writer, res: DemoResult, cfg: CurateConfig, present: set[int]) -> list[int]:
    """Appends the demo's successful rollouts that are not ``present`` yet (a run killed
    between two episodes of a demo leaves some); returns their episode indices."""
    import trimesh

    from dexman import __version__

    ev = res.evaluation
    if all(k in present for k in range(len(ev.episodes))):
        return []
    asset = f"assets/{res.demo}.obj"
    obj = trimesh.Trimesh(ev.vertices, ev.faces, process=False).export(file_type="obj")
    atomic_write(writer.root / asset, lambda p: p.write_bytes(obj.encode()))
    joints, cfg_hash = ev.info["joint_names"], cfg.hash()
    names = {k: joints for k in ("observation.state", "observation.velocity", "action")}
    names["reference.q"] = joints
    written = []
    for k, (frames, em) in enumerate(zip(ev.episodes, ev.episode_meta, strict=True)):
        if k in present:
            continue
        meta = {"demo": res.demo, "source": res.source, "rollout": k, "object_mesh": asset,
                "success": em["success"], "E_t": em["E_t"], "E_r": em["E_r"],
                "mask_iou": em.get("mask_iou"), "camera": ev.info["camera"],
                "robot_base": ev.info["robot_base"], "table": ev.info["table"],
                "config_hash": cfg_hash, "seed": cfg.seed,
                "dexman_version": __version__}  # fmt: skip
        written.append(writer.add_episode(frames, ev.info["task"], meta, names))
    return written


def find_jobs(videos: Path, work: Path, cfg: CurateConfig) -> list[dict]:
    """One job per demo under ``videos``: its path, id, work dir and config."""
    from dexman.sources import demo_id, find_demos

    demos = find_demos(videos)
    if not demos:
        raise DexmanError(
            f"{videos}: no demos found (folders with a video or frames/, videos, mocap .npz)"
        )
    h = cfg.hash()
    return [
        {"path": str(d), "name": demo_id(d, videos), "work": str(work / h / demo_id(d, videos)),
         "config": cfg.to_dict()}
        for d in demos
    ]  # fmt: skip


def _cached_metrics(work: Path) -> dict:
    try:
        return json.loads((work / STAGES[-1].folder / "evaluation.json").read_text())["metrics"]
    except (OSError, ValueError, KeyError):
        return {}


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

    The report (also ``out/report.json``) has one row per demo (:func:`dexman.report.row`).
    ``report["processed"]`` counts the demos that got through every stage.
    """
    from dexman import report as report_mod
    from dexman.datasets import DatasetWriter, check_writable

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
        m = _cached_metrics(Path(j["work"]))
        if resume and present and len(present) == m.get("episodes"):
            res = DemoResult(j["name"], j["path"], stage=STAGES[-1].name)
            rows.append(report_mod.row(res, m, len(present)))
            log(f"{j['name']}: already in the dataset, skipped")
        else:
            todo.append(j)
    bar = report_mod.progress(len(jobs), len(rows))
    emit = bar.write if bar is not None and not bar.disable else log

    def finish(res: DemoResult) -> None:
        nonlocal writer
        written: list[int] = []
        if res.error is None and res.evaluation is not None and res.evaluation.episodes:
            try:
                if writer is None:
                    writer = DatasetWriter(out, fps=res.evaluation.info["fps"],
                                           robot_type=res.evaluation.info["robot"])  # fmt: skip
                present = done_before.get((res.demo, cfg_hash), set())
                written = _write_episodes(writer, res, cfg, present)
            except (OSError, DexmanError) as exc:
                res.error = f"writing the dataset: {exc}"
                emit(f"{res.demo}: {res.error}")
        metrics = res.evaluation.metrics if res.evaluation is not None else {}
        rows.append(report_mod.row(res, metrics, len(written)))
        if bar:
            bar.update(1)

    interrupted = False
    try:
        if executor == "local":
            run_local(todo, n_workers, threads, emit, finish)
        else:
            run_ray(todo, n_workers, threads, address, emit, finish)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar:
            bar.close()
    names = [j["name"] for j in jobs]
    report = report_mod.write(out, videos, cfg_hash, names, rows, interrupted, started, log)
    if interrupted:
        raise KeyboardInterrupt
    return report
