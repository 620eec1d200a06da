"""Trains and evaluates residual policies on demos with several contact terms at one budget
(the direction of DexMan Tab. 3), and prints one JSON object with the results.

    python tools/rl_study.py datasets/samples/box_lift --contact dexman none --out runs/study

Each (demo, contact term) is a run folder under ``--out``; a finished run is evaluated again
without retraining, an interrupted one resumes.

``tools/rl_study_specs/`` holds the samples' specs with video-estimator-like hand errors along
the viewing axis: ``*_drift`` a smooth zero-mean one (``hand_drift``, 2 cm), ``*_bias`` a steady
one (``hand_depth_bias``, every hand 2.5 cm nearer the camera than it was, so the retargeted
hand closes beside the object); ``*_grip`` a grip the estimator misses (``hand_grip_error``
0.3: the grasping fingertips stand 0.4–2.8 cm off the object, the palm where it was). Make those
demos with
``dexman synth tools/rl_study_specs/box_lift_bias.json --out demos/box_lift_bias``.

Independent runs share 2 cores best as separate processes, one per contact term, each with
``--threads 1``: two such runs made about 540 env-steps/s each, against about 760 for one run
alone and 310 each for two runs with torch on both cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
from pathlib import Path

import torch

from dexman import geom, perception
from dexman.perception import window
from dexman.reach import ReachConfig
from dexman.rl import runs
from dexman.rl.ppo import PPOConfig
from dexman.rl.rewards import RewardConfig
from dexman.rl.task import TaskConfig
from dexman.sources import load_demo
from dexman.stages.scene import place
from dexman.stages.train import task_data


def learning_curve(log: list[dict], parts: int = 10) -> list[float | None]:
    """Mean training success rate over each of ``parts`` equal spans of the updates: how soon
    a run learns, which the final evaluation does not show. Updates in which no episode ended
    (``success_rate`` None) are left out; a span with none left is None."""
    s = [r["success_rate"] for r in log]
    bounds = [round(i * len(s) / parts) for i in range(parts + 1)]
    spans = ([x for x in s[a:b] if x is not None] for a, b in itertools.pairwise(bounds))
    return [round(sum(v) / len(v), 3) if v else None for v in spans]


def settings(flag: str, items: list[str], defaults: object) -> dict:
    """``KEY=VALUE`` items as a dict of ``defaults``' fields, each value parsed as the type of
    the field's default (float, int or str); an unknown key or a bad value exits naming it."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        default = getattr(defaults, key, None)
        if not sep or type(default) not in (float, int, str):
            kind = type(defaults).__name__
            raise SystemExit(f"{flag} {item}: expected KEY=VALUE, KEY a {kind} setting")
        try:
            out[key] = type(default)(value)
        except ValueError:
            raise SystemExit(
                f"{flag} {item}: {value!r} is not a {type(default).__name__}"
            ) from None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demos", nargs="+")
    ap.add_argument("--contact", nargs="+", default=["dexman", "none"])
    ap.add_argument("--updates", type=int, default=runs.TrainConfig().updates)
    ap.add_argument("--num-envs", type=int, default=runs.TrainConfig().num_envs)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rollouts", type=int, default=10)
    ap.add_argument("--hold", type=int, default=None, help="TaskConfig.hold_steps")
    ap.add_argument("--threads", type=int, default=None, help="torch and geometry threads")
    ap.add_argument(
        "--reward",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a RewardConfig setting, e.g. w_tip=0.125 or finger_term=mean (repeatable; "
        "named in the run folder)",
    )
    ap.add_argument(
        "--task",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a TaskConfig setting, e.g. reference_init=0.5 (repeatable; named in the run folder)",
    )
    ap.add_argument(
        "--ppo",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a PPOConfig setting, e.g. init_log_std=-1.5 (repeatable; named in the run folder)",
    )
    ap.add_argument(
        "--budget",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a BudgetConfig setting, e.g. eval_every=0 for a fixed budget (repeatable; named "
        "in the run folder)",
    )
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    if args.threads:
        geom.set_num_threads(args.threads)
        torch.set_num_threads(args.threads)
    weights = settings("--reward", args.reward, RewardConfig())
    task_settings = settings("--task", args.task, TaskConfig())
    ppo_settings = settings("--ppo", args.ppo, PPOConfig())
    budget_settings = settings("--budget", args.budget, runs.BudgetConfig())
    tag = "".join(
        f"-{k}{v:g}" if isinstance(v, float) else f"-{k}{v}"
        for k, v in (weights | task_settings | ppo_settings | budget_settings).items()
    )
    results = []
    for demo in args.demos:
        name = Path(demo).stem if Path(demo).is_file() else Path(demo).name
        # As the pipeline takes a demo: its manipulation window at the control rate, placed
        # where the arms reach it (a 2 s sample is left as it is by both).
        track = window.prepare(perception.perceive(load_demo(demo)))
        data = task_data(track, placed=place(track, reach=ReachConfig()))
        for contact in args.contact:
            base = runs.TrainConfig(num_envs=args.num_envs, updates=args.updates, seed=args.seed)
            rewards = dataclasses.replace(base.task.rewards, contact=contact, **weights)
            task = dataclasses.replace(base.task, rewards=rewards, **task_settings)
            if args.hold is not None:
                task = dataclasses.replace(task, hold_steps=args.hold)
            ppo = dataclasses.replace(base.ppo, **ppo_settings)
            budget = dataclasses.replace(base.budget, **budget_settings)
            cfg = dataclasses.replace(base, task=task, ppo=ppo, budget=budget)
            # A run folder resumes with its own saved config (all but the number of updates), so
            # the seed is in its name, and other envs are refused rather than silently ignored.
            run = Path(args.out) / f"{name}-{contact}{tag}-hold{task.hold_steps}-seed{args.seed}"
            saved = run / "config.json"
            if saved.exists() and json.loads(saved.read_text())["num_envs"] != args.num_envs:
                raise SystemExit(f"{run}: trained with other --num-envs; use another --out")
            runs.train(data, run, cfg, resume=True, log=lambda m: None)
            log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines() if x]
            steps = cfg.ppo.horizon * cfg.num_envs
            seconds = sum(steps / r["env_steps_per_s"] + r.get("eval/seconds", 0) for r in log)
            res = runs.evaluate(run, args.rollouts, seed=args.seed)
            row = {"demo": name, "contact": contact, "weights": weights, "task": task_settings,
                   "ppo": ppo_settings, "budget": budget_settings}  # fmt: skip
            row |= {"seed": args.seed, "train_seconds": seconds}
            row |= res
            row["train_success_by_tenth"] = learning_curve(log)
            print(json.dumps(row), flush=True)
            results.append(row)
    print(json.dumps({"updates": args.updates, "num_envs": args.num_envs, "results": results}))


if __name__ == "__main__":
    main()
