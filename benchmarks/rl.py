"""The training loop's speed: env-steps/s of PPO on the residual tracking task, and the share
of its time in simulation, IK, rewards and the policy (rollout inference plus the update).

The task is a synthetic one-hand box lift built from the generator's ground truth (no
perception), at the default training settings (64 worlds, horizon 32); ``train_wall_s`` is the
wall time of the whole ``train`` call, set-up and first update included. The simulation
backend is dexman's rapier VecEnv; there is no MuJoCo backend for the task to compare against.
To compare two builds of the extension, run this script once with each, alternating, so that
load from other processes falls on both alike (the README gives the figures).

    python benchmarks/rl.py --quick --json
"""

from __future__ import annotations

import json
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
