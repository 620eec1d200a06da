"""The ``dexman`` command line: ``curate``, ``inspect``, ``render``, ``view``, ``synth``,
``perceive``, ``train``, ``evaluate``.

Errors the user can act on (bad paths, unreadable demos, bad specs) print one line naming the
file and exit with status 2; nothing is left half-written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np

from dexman.errors import DexmanError

PRESETS = {
    "box": dict(name="box_lift"),
    "cylinder": dict(name="cylinder_lift", object="cylinder", size=(0.06, 0.06, 0.10)),
    "two_hands": dict(
        name="two_hand_lift", hands=2, size=(0.08, 0.26, 0.08), object_xy=(0.33, 0.0)
    ),
}


def _config(args, presets: dict, kind):
    """``--config F`` (a JSON ``kind``) if given, else the ``--preset``."""
    if not args.config:
        return presets[args.preset]
    try:
        return kind.from_dict(json.loads(Path(args.config).read_text()))
    except (OSError, ValueError) as exc:
        raise DexmanError(f"{args.config}: not a readable JSON config ({exc})") from exc


def _synth(args) -> int:
    from dexman.sources import synthetic

    seed = args.seed
    if args.spec in PRESETS:
        spec = synthetic.SynthSpec(**PRESETS[args.spec])
    elif _is_mocap_spec(args.spec):
        if args.frames:
            raise DexmanError("--frames: a mocap spec sets its own length (its phases' times)")
        mocap = synthetic.MocapSpec.from_json(args.spec)
        if seed is None:  # a take's <stem>.spec.json records the seed it was written with
            seed = json.loads(Path(args.spec).read_text()).get("seed", 0)
        out = synthetic.generate_mocap(mocap, args.out, seed=seed)
        with np.load(out) as z:
            print(f"wrote {len(z['hands'])} frames of {mocap.name!r} to {out}")
        return 0
    else:
        spec = synthetic.SynthSpec.from_json(args.spec)
        if seed is None:  # a demo's spec.json records the seed it was written with
            seed = json.loads(Path(args.spec).read_text()).get("seed", 0)
    if args.frames:
        spec.frames = args.frames
        spec.__post_init__()
    out = synthetic.generate(spec, args.out, seed=seed or 0)
    print(f"wrote {spec.frames} frames of {spec.name!r} to {out}")
    return 0


def _is_mocap_spec(path: str) -> bool:
    """Whether ``path`` is a JSON mocap spec (:class:`~dexman.sources.synthetic.MocapSpec`,
    which has a ``kind``) rather than a video demo's."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and "kind" in data


def _perceive(args) -> int:
    from dexman import perception
    from dexman.perception import window
    from dexman.sources import load_demo

    t0 = time.perf_counter()
    demo = load_demo(args.demo)
    cfg = _estimators(args, perception.PerceptionConfig(method=args.method))
    track = perception.perceive(demo, cfg, log=lambda m: print(f"  {m}"))
    track = window.prepare(track)  # the manipulation window, at the control rate
    out = Path(args.out)
    track.save(out)
    report = {
        "demo": str(demo.path),
        "frames": track.num_frames,
        "fps": track.fps,
        "hands_detected": float(track.hand_valid.any(axis=1).mean()),
        "pose_valid": float(track.pose_valid.mean()),
        "mean_confidence": float(np.mean(track.confidence)),
        "object_scale": track.scale,
        "table_height": track.table_height,
        "provenance": track.provenance,
        "notes": track.notes,
        "timings_s": track.timings,
        "seconds": time.perf_counter() - t0,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(
        f"{demo.name}: {track.num_frames} frames, hands in {report['hands_detected']:.0%}, "
        f"object pose valid in {report['pose_valid']:.0%} -> {out}"
    )
    for k, v in track.provenance.items():
        print(f"  {k}: {v}")
    for n in track.notes:
        print(f"  note: {n}")
    return 0


def _estimator_flags(p) -> None:
    """The perception estimator options of ``perceive`` and ``curate``."""
    g = p.add_argument_group("estimators (dexman.perception.estimators)")
    g.add_argument("--hands", help="auto (hands.npz, else mediapipe), sidecar or a name")
    g.add_argument("--depth", help="auto (depth/), sidecar or a name (depth-anything)")
    g.add_argument("--masks", help="auto (masks/, else grabcut), sidecar or a name (sam2)")
    g.add_argument("--depth-model", help="the depth estimator's weights: a folder or hub id")
    g.add_argument("--mask-model", help="the masks estimator's weights: a folder or hub id")
    g.add_argument("--device", help="where the estimators run (a torch device; default cpu)")


def _estimators(args, cfg):
    """``cfg`` (a PerceptionConfig) with the estimator flags that were given."""
    keys = ("hands", "depth", "masks", "depth_model", "mask_model", "device")
    given = {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}
    return dataclasses.replace(cfg, **given) if given else cfg


def _load_track(src: Path):
    from dexman import perception
    from dexman.perception import window
    from dexman.sources import load_demo

    if (src / "track.json").exists():
        track = perception.HandObjectTrack.load(src)
    else:
        print(f"perceiving {src} ...")
        track = perception.perceive(load_demo(src), log=lambda m: print(f"  {m}"))
    # The manipulation window (unless the track has one) at the control rate.
    return window.prepare(track)


def _train(args) -> int:
    import dataclasses

    from dexman.rl import runs as rl_train
    from dexman.stages.train import task_data

    src, out = Path(args.source), Path(args.out)
    base = _config(args, rl_train.PRESETS, rl_train.TrainConfig)
    changes = {
        k: v
        for k, v in (("num_envs", args.num_envs), ("updates", args.updates), ("seed", args.seed))
        if v is not None
    }
    cfg = dataclasses.replace(base, **changes)
    if args.contact:
        rewards = dataclasses.replace(cfg.task.rewards, contact=args.contact)
        cfg = dataclasses.replace(cfg, task=dataclasses.replace(cfg.task, rewards=rewards))
    resuming = not args.no_resume and (out / "checkpoint.pt").exists()
    data = None if resuming else task_data(_load_track(src))
    rl_train.train(data, out, cfg, resume=not args.no_resume)
    summary = out / "budget.json"  # a run of an older dexman has none
    budget = json.loads(summary.read_text()) if summary.exists() else {"stop": None, "best": None}
    best, done = budget["best"], len((out / "log.jsonl").read_text().splitlines())
    kept = "" if best is None else f", kept update {best['update']}'s policy"
    print(f"trained {done} updates (stop: {budget['stop']}{kept}) -> {out} (budget.json, "
          "log.jsonl, curve.png, checkpoint.pt)")  # fmt: skip
    return 0


def _evaluate(args) -> int:
    from dexman.rl import runs as rl_train

    res = rl_train.evaluate(args.run_dir, args.rollouts, seed=args.seed, stochastic=args.stochastic)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            print(f"{k:24s} {v}")
    return 0


def _curate(args) -> int:
    from dexman import curate

    cfg = _config(args, curate.PRESETS, curate.CurateConfig)
    cfg = dataclasses.replace(cfg, perception=_estimators(args, cfg.perception))
    names = () if args.cameras == "none" else tuple(n.strip() for n in args.cameras.split(","))
    if not all(names):
        raise DexmanError(
            f"--cameras: view names separated by commas, or none; got {args.cameras!r}"
        )
    try:
        h, w = (int(v) for v in args.image_size.lower().split("x"))
    except ValueError as exc:
        raise DexmanError(f"--image-size: HEIGHTxWIDTH, got {args.image_size!r}") from exc
    cameras = curate.CameraConfig(names, h, w)
    try:
        report = curate.curate(
            args.videos,
            args.out,
            cfg,
            workers=args.workers,
            executor=args.executor,
            address=args.address,
            resume=args.resume,
            work=args.work,
            cameras=cameras,
            ray_timeout=args.ray_timeout,
        )
    except KeyboardInterrupt:
        print(
            f"interrupted: the finished episodes are in {args.out}; run the same command "
            "again to go on",
            file=sys.stderr,
        )
        return 130
    print(
        f"{report['processed']} of {report['demos']} demos processed, {report['episodes']} "
        f"episodes in the dataset from them -> {args.out} (reports/{report['run']}.json)"
    )
    if report["processed"] == 0:
        print("dexman curate: no demo could be processed", file=sys.stderr)
        return 1
    return 0


def _inspect(args) -> int:
    from dexman import datasets

    if args.check:
        problems = datasets.check(args.dataset, deep=True)
        if problems:
            print(f"{args.dataset}: {len(problems)} problem(s)", file=sys.stderr)
            for p in problems:
                print(f"  {p}", file=sys.stderr)
            return 1
        for rel in datasets.leftovers(args.dataset):
            print(f"  {rel}: left by an append that did not finish (the next append removes it)")
    ds = datasets.load(args.dataset)
    info = ds.info
    print(
        f"{ds.root}: LeRobot {info['codebase_version']}, robot {info.get('robot_type')}, "
        f"{info['total_episodes']} episodes, {info['total_frames']} frames at {info['fps']:g} fps"
    )
    print("features:")
    for name, f in info["features"].items():
        print(f"  {name:32s} {f['dtype']:8s} {tuple(f['shape'])}")
    print("tasks:")
    for k, t in enumerate(ds.tasks):
        print(f"  {k}: {t}")
    if ds.episodes:
        print("episodes:")
        print(f"  {'#':>4}  {'demo':24s} {'frames':>6}  {'E_t (m)':>8}  {'E_r (rad)':>9}  IoU")
        for e in ds.episodes:
            m = json.loads(e["meta"])
            iou = "-" if m.get("mask_iou") is None else f"{m['mask_iou']:.3f}"
            print(
                f"  {e['episode_index']:>4}  {m.get('demo', '-')!s:24s} {e['length']:>6}  "
                f"{m.get('E_t', float('nan')):>8.4f}  {m.get('E_r', float('nan')):>9.4f}  {iou}"
            )
    return 0


def _render(args) -> int:
    from dexman import datasets, render

    ds = datasets.load(args.dataset)
    out = render.render_episode(ds, args.episode, args.out, demo_frames=not args.no_demo)
    print(f"wrote {out}")
    return 0


def _view(args) -> int:
    from dexman import datasets, view

    src = Path(args.source)
    if (src / "config.json").is_file() and (src / "task.npz").is_file():  # a training run
        skill, default = view.from_run(src, seed=args.seed), "rollout.rrd"
    else:
        skill = view.from_dataset(datasets.load(src), args.episode)
        default = f"episode_{args.episode}.rrd"
    out = args.out or default
    print(f"wrote {view.write_recording(skill, out)}")
    if args.serve:
        view.serve(out, web_port=args.web_port, grpc_port=args.grpc_port)
    return 0


def _positive(kind):
    """An argparse type: a number of ``kind`` greater than 0."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return v

    parse.__name__ = kind.__name__  # argparse names the type in its errors
    return parse


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="dexman", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    c = sub.add_parser("curate", help="demos in, a skill dataset out (the whole pipeline)")
    c.add_argument("--videos", required=True, help="a folder of demos (searched recursively)")
    c.add_argument("--out", required=True, help="the dataset folder (created or appended to)")
    c.add_argument("--config", help="a JSON CurateConfig")
    c.add_argument("--preset", default="default", choices=["default", "demo"])
    c.add_argument("--workers", type=_positive(int), help="demos at once (default: cores / 2)")
    c.add_argument("--executor", default="local", choices=["local", "ray"])
    c.add_argument("--address", help="a Ray cluster's address (default: a local Ray)")
    c.add_argument("--ray-timeout", type=_positive(float), default=60.0,
                   help="seconds to reach the Ray cluster (or start a local one)")  # fmt: skip
    c.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True)
    c.add_argument("--work", help="the stage cache (default: OUT/.work)")
    c.add_argument(
        "--cameras",
        default="third_person,head",
        help="the camera views of every episode, comma-separated, or none",
    )
    c.add_argument("--image-size", default="96x128", help="HEIGHTxWIDTH of the views, pixels")
    _estimator_flags(c)
    c.set_defaults(run=_curate)
    i = sub.add_parser("inspect", help="what a skill dataset holds")
    i.add_argument("dataset")
    i.add_argument(
        "--check",
        action="store_true",
        help="check every file against the metadata first; exit 1 listing the problems",
    )
    i.set_defaults(run=_inspect)
    r = sub.add_parser("render", help="draw an episode beside its demo, as an mp4")
    r.add_argument("dataset")
    r.add_argument("--episode", type=int, default=0)
    r.add_argument("--out", required=True)
    r.add_argument("--no-demo", action="store_true", help="draw the simulation only")
    r.set_defaults(run=_render)
    v = sub.add_parser("view", help="an episode (or a run's rollout) as a rerun recording (.rrd)")
    v.add_argument("source", help="a skill dataset, or a training run (one rollout of its policy)")
    v.add_argument("--episode", type=int, default=0, help="the dataset's episode")
    v.add_argument("--seed", type=int, default=0, help="the run's evaluation start")
    v.add_argument("--out", help="the .rrd file (default: episode_K.rrd or rollout.rrd here)")
    v.add_argument("--serve", action="store_true", help="then serve it to rerun's web viewer")
    v.add_argument("--web-port", type=_positive(int), default=9090)
    v.add_argument("--grpc-port", type=_positive(int), default=9876)
    v.set_defaults(run=_view)
    s = sub.add_parser("synth", help="write a synthetic demo with ground truth")
    s.add_argument(
        "spec",
        help=f"a preset ({', '.join(PRESETS)}) or a JSON spec file: a video demo's (SynthSpec) "
        "or a mocap take's (MocapSpec, with a kind)",
    )
    s.add_argument("--out", required=True, help="a folder; for a mocap take also a .npz path")
    s.add_argument("--seed", type=int, default=None, help="default: the spec's, else 0")
    s.add_argument("--frames", type=_positive(int), default=None)
    s.set_defaults(run=_synth)
    p = sub.add_parser("perceive", help="hand and object tracks of a demo")
    p.add_argument("demo", help="a demo folder, a video file or a mocap .npz")
    p.add_argument("--out", required=True)
    p.add_argument("--method", default="ours", choices=["ours", "tracks", "refine"])
    _estimator_flags(p)
    p.set_defaults(run=_perceive)
    t = sub.add_parser("train", help="train a residual policy for a demo")
    t.add_argument("source", help="a demo, a perception output folder, or a run to resume")
    t.add_argument("--out", required=True, help="the run folder")
    t.add_argument("--config", help="a JSON TrainConfig")
    t.add_argument("--preset", default="default", choices=["default", "paper"])
    t.add_argument("--num-envs", type=_positive(int))
    t.add_argument("--updates", type=_positive(int))
    t.add_argument("--seed", type=int)
    t.add_argument("--contact", choices=["dexman", "none", "maniptrans", "dexmachina"])
    t.add_argument("--no-resume", action="store_true")
    t.set_defaults(run=_train)
    e = sub.add_parser("evaluate", help="success rate of a trained run and of the replay")
    e.add_argument("run_dir", metavar="RUN")
    e.add_argument("--rollouts", type=_positive(int), default=10)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--json", action="store_true")
    e.add_argument(
        "--stochastic", action="store_true", help="sample actions (default: the policy's mean)"
    )
    e.set_defaults(run=_evaluate)
    args = ap.parse_args(argv)
    if argv is None and hasattr(signal, "SIGPIPE"):  # `dexman inspect ds | head` ends quietly
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    try:
        return args.run(args)
    except DexmanError as exc:
        print(f"dexman {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
