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

import functools
import json
import os
import shutil
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from dexman._artifacts import atomic_write
from dexman._faults import fault
from dexman.errors import DatasetError, DexmanError, InvalidInputError
from dexman.executors import run_local, run_ray
from dexman.stages import STAGES, Context
from dexman.stages.config import PRESETS, PipelineConfig
from dexman.stages.evaluate import Evaluation

__all__ = ["PRESETS", "CameraConfig", "CurateConfig", "DemoResult", "curate", "process_demo"]

CurateConfig = PipelineConfig
"""The settings of a curation run: those of every stage (:class:`PipelineConfig`)."""


@dataclass
class DemoResult:
    """What one demo's worker sends back: how far it got and its evaluation."""

    demo: str
    source: str
    digest: str = ""
    """The SHA-256 of the demo's content (:func:`dexman.sources.demo_digest`)."""
    stage: str | None = None
    """The last stage finished."""
    error: str | None = None
    times: dict[str, float] = field(default_factory=dict)
    """Seconds per stage (a cached stage reports the time it took when it ran)."""
    seconds: float = 0.0
    evaluation: Evaluation | None = None
    traceback: str | None = None
    note: str | None = None
    """Why the demo was not processed although nothing failed (e.g. already in the dataset),
    or that it was run again."""
    retries: int = 0
    """Times it was run again after its Ray worker or node was lost."""


def _dead(job: dict, why: str) -> DemoResult:
    """The result of a job whose worker died: how far its stage cache got, and ``why``."""
    done = stages_done(Path(job["work"]))
    return DemoResult(
        job["name"],
        job["path"],
        job.get("digest", ""),
        stage=done[-1] if done else None,
        error=why,
        seconds=time.perf_counter() - job.get("launched", time.perf_counter()),
    )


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


def _estimators_for_workers(cfg) -> list:
    """The estimators registered in this process's code, for the workers to register too
    (entry-point plugins they find themselves). One that does not pickle cannot reach them:
    an error when the config names it, else it stays behind."""
    import pickle

    from dexman.perception import estimators

    named = {(k, getattr(cfg.perception, k)) for k in estimators.KINDS}
    out = []
    for kind, name, factory in estimators.registered():
        try:
            pickle.dumps(factory)
        except Exception as exc:
            if (kind, name) in named:
                raise InvalidInputError(
                    f"{kind} estimator {name!r}: registered in code, but its factory cannot be "
                    f"sent to curate's workers ({type(exc).__name__}: {exc}); define it at a "
                    "module's top level, or install it as a plugin (entry point group "
                    f"{estimators.ENTRY_POINTS!r})"
                ) from exc
            continue
        out.append((kind, name, factory))
    return out


def _with_estimators(entries, *args, **kwargs) -> DemoResult:
    """:func:`process_demo` in a worker, after registering the parent's estimators."""
    from dexman.perception import estimators

    estimators.restore(entries)
    return process_demo(*args, **kwargs)


def process_demo(
    path: str,
    name: str,
    work: str,
    config: dict,
    threads: int | None = None,
    say=print,
    digest: str = "",
    progress=None,
) -> DemoResult:
    """Runs (or resumes from the cache in ``work``) every stage of the demo at ``path`` (a
    folder, video or mocap npz) named ``name``, with ``config`` (:meth:`CurateConfig.to_dict`)
    and ``threads`` Rust and torch threads (default: all cores); ``say`` gets one line per
    stage. Errors of the demo or of a stage (a full disk included) are caught and returned in
    ``DemoResult.error``. ``digest`` is recorded in the result. ``progress(stage, done,
    total)`` is called as a long stage goes (see :class:`dexman.stages.Context`)."""
    import torch

    from dexman import geom
    from dexman.sources import load_demo

    if threads:
        geom.set_num_threads(threads)
        torch.set_num_threads(threads)
    started = time.perf_counter()
    cfg, wd = CurateConfig.from_dict(config), Path(work)
    out = DemoResult(name, str(path), digest)
    stage_name, artifacts, stale = "load", {}, False
    try:
        wd.mkdir(parents=True, exist_ok=True)
        demo = load_demo(path)
        for k, stage in enumerate(STAGES):
            stage_name, done, t0 = stage.name, wd / f"{stage.name}.done.json", time.perf_counter()
            art = _cached(stage, wd)
            cached = art is not None
            if not cached:
                if progress is not None:
                    progress(stage.name, 0, 0)  # the stage starts; its total is not known yet
                fault(name, stage.name)
                if stale:  # an input was recomputed: nothing of this stage's folder holds
                    shutil.rmtree(wd / stage.folder, ignore_errors=True)
                for later in STAGES[k:]:  # what follows a recomputed stage is stale
                    (wd / f"{later.name}.done.json").unlink(missing_ok=True)
                stale = True
                ctx = Context(demo, cfg, wd / stage.folder, say)
                if progress is not None:
                    ctx.progress = lambda d, t, s=stage.name: progress(s, d, t)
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


def demo_key(digest: str, cfg_hash: str) -> str:
    """The dataset's key of a demo's episodes: its content digest and the config's hash."""
    return f"{digest}:{cfg_hash}"


MAX_VIEW_PIXELS = 3840 * 2160
"""The largest camera view, pixels (4K UHD)."""


@dataclass(frozen=True)
class CameraConfig:
    """The camera views rendered into every episode written (:mod:`dexman.cameras`). They do
    not change what the stages compute, so they are not part of the config hash."""

    names: tuple[str, ...] = ("third_person", "head")
    """Which views (``observation.images.<name>``); empty for none."""
    height: int = 96
    width: int = 128
    """Pixels; even (H.264's yuv420p)."""

    def __post_init__(self) -> None:
        from dexman.cameras import CAMERAS

        bad = [n for n in self.names if n not in CAMERAS]
        if bad:
            raise InvalidInputError(f"cameras: {bad} not among {list(CAMERAS)}")
        for what, v in (("height", self.height), ("width", self.width)):
            if not (isinstance(v, int) and 16 <= v <= 4096 and v % 2 == 0):
                raise InvalidInputError(
                    f"cameras: {what} must be an even integer in [16, 4096], got {v}"
                )
        if self.height * self.width > MAX_VIEW_PIXELS:
            raise InvalidInputError(
                f"cameras: {self.height}x{self.width} views exceed {MAX_VIEW_PIXELS:,} pixels "
                "(4K UHD): an episode's frames are held in memory while it is encoded"
            )


def episodes_of(res: DemoResult, cfg: CurateConfig, cameras: CameraConfig | None = None):
    """The demo's successful rollouts as dataset episodes: 1-D named features
    (:func:`dexman.features.from_episode`), the camera views, and the metadata. Returns
    ``(episodes, names)``."""
    from dexman import __version__, features
    from dexman import cameras as cam_mod
    from dexman import robot as robot_mod
    from dexman.datasets import Episode

    cameras = CameraConfig() if cameras is None else cameras
    ev, cfg_hash = res.evaluation, cfg.hash()
    asset = f"assets/{res.demo}-{res.digest[:12]}.obj"
    robot = robot_mod.load(ev.info["robot"])
    kp_names = [f"{side}_{k}" for side in robot.hands for k in robot_mod.KEYPOINTS]
    scene = cam_mod.Scene(robot, ev.vertices, ev.faces, ev.info["table"], ev.info["robot_base"])
    views = cam_mod.episode_cameras(ev.info, robot, cameras.height, cameras.width)
    episodes, names = [], {}
    for k, (cols, em) in enumerate(zip(ev.episodes, ev.episode_meta, strict=True)):
        frames, names = features.from_episode(
            cols, ev.info["joint_names"], kp_names, list(robot_mod.KEYPOINTS)
        )
        videos = {
            f"observation.images.{n}": cam_mod.render(
                scene, views[n], cols["observation.state"], cols["observation.object_pose"]
            )
            for n in cameras.names
        }
        meta = {"demo": res.demo, "source": str(Path(res.source).resolve()),
                "demo_digest": res.digest, "rollout": k, "object_mesh": asset,
                "success": em["success"], "E_t": em["E_t"], "E_r": em["E_r"],
                "mask_iou": em.get("mask_iou"), "camera": ev.info["camera"],
                "robot_base": ev.info["robot_base"], "table": ev.info["table"],
                "config_hash": cfg_hash, "seed": cfg.seed,
                "dexman_version": __version__}  # fmt: skip
        episodes.append(Episode(frames, ev.info["task"], meta, videos))
    return episodes, names


def _write_episodes(writer, res: DemoResult, cfg: CurateConfig, cameras=None) -> list[int]:
    """Appends the demo's successful rollouts in one commit (none of them if it fails);
    returns their episode indices. A demo whose episodes are committed already (another run
    wrote them) is not written twice: its indices come back."""
    import trimesh

    ev = res.evaluation
    episodes, names = episodes_of(res, cfg, cameras)
    asset = episodes[0].metadata["object_mesh"]
    obj = trimesh.Trimesh(ev.vertices, ev.faces, process=False).export(file_type="obj")
    atomic_write(writer.root / asset, lambda p: p.write_bytes(obj.encode()))
    return writer.add_episodes(episodes, names, key=demo_key(res.digest, cfg.hash()))


def find_jobs(videos: Path, work: Path, cfg: CurateConfig) -> list[dict]:
    """One job per demo under ``videos``: its path, name, content digest, work dir (keyed by
    the digest, so a renamed copy shares it and a changed demo gets a new one) and config."""
    from dexman.sources import demo_digest, demo_id, find_demos

    demos = find_demos(videos)
    if not demos:
        raise DexmanError(
            f"{videos}: no demos found (folders with a video or frames/, videos, mocap .npz)"
        )
    h, jobs = cfg.hash(), []
    for d in demos:
        digest = demo_digest(d)
        jobs.append({"path": str(d), "name": demo_id(d, videos), "digest": digest,
                     "work": str(work / h / digest[:16]), "config": cfg.to_dict()})  # fmt: skip
    return jobs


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
    cameras: CameraConfig | None = None,
    ray_timeout: float = 60.0,
    log=print,
) -> dict:
    """Curates every demo under ``videos`` into the dataset ``out``; returns the report.

    Args:
        workers: demos processed at once (default: one per two cores, at least one); each
            gets ``cores // workers`` threads.
        executor: ``"local"`` (a process per demo) or ``"ray"`` (a task per demo;
            ``address`` of a cluster, else a local Ray; reaching it may take ``ray_timeout``
            s at most).
        resume: reuse the cached stages and skip demos whose episodes are in the dataset;
            ``False`` recomputes every stage (episodes already written are kept, not doubled).
        work: the stage cache (default ``out/.work``).
        cameras: the camera views of the episodes (default :class:`CameraConfig`).

    The report (also ``out/report.json``) has one row per demo (:func:`dexman.report.row`).
    ``report["processed"]`` counts the demos that got through every stage.
    """
    from dexman import datasets
    from dexman import report as report_mod

    cfg = config or CurateConfig()
    if executor not in ("local", "ray"):
        raise InvalidInputError(f"executor: local or ray, got {executor!r}")
    if workers is not None and not (isinstance(workers, int) and workers >= 1):
        raise InvalidInputError(f"workers: a positive integer, got {workers!r}")
    if not (isinstance(ray_timeout, int | float) and ray_timeout > 0):
        raise InvalidInputError(f"ray_timeout: positive seconds, got {ray_timeout!r}")
    videos, out = Path(videos), Path(out)
    if not videos.is_dir():
        raise DexmanError(f"{videos}: not a folder")
    work = Path(work) if work is not None else out / ".work"
    cfg_hash = cfg.hash()
    jobs = find_jobs(videos, work, cfg)
    datasets.check_writable(out)
    writer, committed = None, {}
    if (out / "meta" / "info.json").exists():
        # Refused before any demo's work: appending to a broken dataset would bury the damage.
        problems = datasets.check(out, deep=False)
        if problems:
            raise DatasetError(
                f"{out}: the dataset is damaged; nothing was appended "
                f"(dexman inspect --check {out}):\n  " + "\n  ".join(problems)
            )
        left = datasets.leftovers(out)
        if left:
            log(f"{out}: the next append removes {len(left)} file(s) an interrupted one left")
        writer = datasets.DatasetWriter(out, fps=None)
        committed = writer.keys()
    try:
        work.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DatasetError(f"{work}: cannot write the stage cache here ({exc})") from exc
    if not resume:
        for j in jobs:
            shutil.rmtree(j["work"], ignore_errors=True)
    cores = os.cpu_count() or 1
    rows: list[dict] = []
    started = time.perf_counter()
    todo, first = [], {}
    for j in jobs:
        res = DemoResult(j["name"], j["path"], j["digest"])
        present = committed.get(demo_key(j["digest"], cfg_hash))
        if j["digest"] in first:
            res.note = f"the same content as {first[j['digest']]}: processed once"
        elif resume and present:
            res.stage, res.note = STAGES[-1].name, "already in the dataset"
        else:
            first[j["digest"]] = j["name"]
            todo.append(j)
            continue
        rows.append(report_mod.row(res, _cached_metrics(Path(j["work"])), len(present or ())))
        log(f"{j['name']}: {res.note}, skipped")
    n_workers = max(1, min(len(todo), workers or max(1, cores // 2)))
    threads = max(1, cores // n_workers)
    bar = report_mod.progress(len(jobs), len(rows))
    live_terminal = bar is not None and not bar.disable
    emit = bar.write if live_terminal else log
    live = report_mod.LiveLines(live_terminal)

    def finish(res: DemoResult) -> None:
        nonlocal writer
        written: list[int] = []
        if res.error is None and res.evaluation is not None and res.evaluation.episodes:
            try:
                if writer is None:
                    info = res.evaluation.info
                    writer = datasets.DatasetWriter(out, info["fps"], robot_type=info["robot"])
                written = _write_episodes(writer, res, cfg, cameras)
            except Exception as exc:  # a fault of the disk or the dataset ends this demo only
                why = str(exc) if isinstance(exc, (OSError, DexmanError)) else repr(exc)
                res.error = f"writing the dataset: {why}"
                emit(f"{res.demo}: {res.error}")
        metrics = res.evaluation.metrics if res.evaluation is not None else {}
        rows.append(report_mod.row(res, metrics, len(written)))
        live.close(res.demo)
        if bar:
            bar.update(1)

    task = functools.partial(_with_estimators, _estimators_for_workers(cfg))
    interrupted = False
    try:
        if executor == "local":
            run_local(todo, task, _dead, n_workers, threads, emit, finish, live.update)
        else:
            run_ray(todo, task, _dead, n_workers, threads, address, emit, finish,
                    ray_timeout)  # fmt: skip
    except KeyboardInterrupt:
        interrupted = True
    finally:
        live.close_all()
        if bar:
            bar.close()
    names = [j["name"] for j in jobs]
    report = report_mod.write(out, videos, cfg_hash, names, rows, interrupted, started, log)
    if interrupted:
        raise KeyboardInterrupt
    return report
