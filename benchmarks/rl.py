"""The training loop's speed: env-steps/s of PPO on the residual tracking task, and the share
of its time in simulation, IK, rewards and the policy (rollout inference plus the update).

The task is a synthetic one-hand box lift built from the generator's ground truth (no
perception), at the default training settings (64 worlds, horizon 32); ``train_wall_s`` is the
wall time of the whole ``train`` call, set-up and first update included. The simulation
backend is dexman's rapier VecEnv; there is no MuJoCo backend for the task to compare against.

With ``DEXMAN_BASELINE`` set to a directory holding another build of the package (a copy of
``python/dexman`` with that build's ``_core``), the script measures both, alternating twice
(once with ``--quick``) so that load from other processes falls on both alike, and reports
the baseline's figures under ``baseline`` and the ratio of the env-step rates as ``speedup``.

    python benchmarks/rl.py --quick --json
    DEXMAN_BASELINE=/tmp/before python benchmarks/rl.py --json
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dexman import perception
from dexman.geom import get_num_threads
from dexman.rl.runs import TrainConfig, train
from dexman.sources import MocapDemo, synthetic
from dexman.stages.train import task_data

from _common import main


def run(quick: bool) -> dict:
    baseline = os.environ.get("DEXMAN_BASELINE")
    if not baseline:
        return measure(quick)
    cmd = [sys.executable, __file__, "--json"] + (["--quick"] if quick else [])
    env = {**os.environ, "PYTHONPATH": baseline, "DEXMAN_BASELINE": ""}
    ours, theirs = [], []
    for _ in range(1 if quick else 2):
        ours.append(measure(quick))
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
        theirs.append(json.loads(out))

    def mean(rows):
        return {k: float(np.mean([r[k] for r in rows])) if isinstance(v, float) else v
                for k, v in rows[0].items()}  # fmt: skip

    res, base = mean(ours), mean(theirs)
    return {**res, "baseline": base, "speedup": res["env_steps_per_s"] / base["env_steps_per_s"]}


def measure(quick: bool) -> dict:
    """One training run's figures (see the module docstring)."""
    updates, envs = (3, 32) if quick else (10, 64)
    with tempfile.TemporaryDirectory() as tmp:
        p = synthetic.generate(synthetic.SynthSpec(frames=60, image_size=(60, 80)), Path(tmp) / "d")
        t = np.load(p / "truth.npz")
        demo = MocapDemo(p, "d", t["hands_sim"], t["vertices"], t["faces"], t["T_sim_obj"],
                         30.0, 0.75)  # fmt: skip
        data = task_data(perception.perceive(demo), place_object=False)
        cfg = TrainConfig(num_envs=envs, updates=updates, checkpoint_every=10**6)
        rows = []
        t0 = time.perf_counter()
        train(data, Path(tmp) / "run", cfg, resume=False, log=lambda m: None)
        wall = time.perf_counter() - t0
        for line in (Path(tmp) / "run" / "log.jsonl").read_text().splitlines():
            rows.append(json.loads(line))
    rows = rows[1:] or rows  # the first update also pays for warm-up
    mean = lambda k: float(np.mean([r[k] for r in rows]))  # noqa: E731
    return {
        "env_steps_per_s": mean("env_steps_per_s"),
        "train_wall_s": wall,
        "sim_fraction": mean("time/sim"),
        "ik_fraction": mean("time/ik"),
        "reward_fraction": mean("time/reward"),
        "policy_fraction": mean("time/policy"),
        "num_envs": envs,
        "updates": updates,
        "threads": get_num_threads(),
        "mujoco_backend": "none",
    }


if __name__ == "__main__":
    main(run, __doc__)
