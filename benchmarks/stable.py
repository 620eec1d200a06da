"""Stable placement (DexMan Tab. 4): the share of objects that rest stably on the table when
placed as they are and when placed by sampling, on the YCB meshes (when ../shared is present)
and trimesh primitives, at random initial orientations resting on the table.

A placement is stable when the object settles within 0.75 rad of its initial pose (the paper's
criterion). The paper reports 98% with sampling against 86% without, on estimated poses of
real objects; random orientations are harder for both.

    python benchmarks/stable.py --quick --json
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from dexman import sim

from _common import main

YCB = Path(__file__).resolve().parents[2] / "shared" / "assets" / "ycb"


def objects() -> dict[str, np.ndarray]:
    out = {
        "box_flat": trimesh.creation.box(extents=(0.2, 0.12, 0.04)),
        "box_tall": trimesh.creation.box(extents=(0.05, 0.05, 0.2)),
        "cube": trimesh.creation.box(extents=(0.08, 0.08, 0.08)),
        "cylinder": trimesh.creation.cylinder(radius=0.035, height=0.12, sections=24),
        "cone": trimesh.creation.cone(radius=0.05, height=0.1, sections=24),
        "capsule": trimesh.creation.capsule(radius=0.03, height=0.1),
    }
    for path in sorted(YCB.glob("*.obj")) if YCB.is_dir() else []:
        out[path.stem.replace("_textured", "")] = trimesh.load(path, force="mesh", process=False)
    return {k: np.asarray(m.vertices) for k, m in out.items()}


def run(quick: bool) -> dict:
    rng = np.random.default_rng(0)
    poses_per_object = 10 if quick else 50
    table = 0.75
    res: dict = {"quick": quick, "poses_per_object": poses_per_object, "per_object": {}}
    total = {"asis": 0, "sampled": 0, "n": 0}
    t0 = time.perf_counter()
    for name, verts in objects().items():
        ok_asis = ok_sampled = 0
        deviations = []
        for k in range(poses_per_object):
            T = np.eye(4)
            T[:3, :3] = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
            T[:3, 3] = [0.3, 0.0, table + 0.1]
            asis = sim.sample_stable_pose(verts, T, table, n_samples=0, seed=k)
            sampled = sim.sample_stable_pose(verts, T, table, seed=k)
            ok_asis += asis.stable
            ok_sampled += sampled.stable
            if sampled.stable:
                deviations.append(sampled.deviation_rad)
        res["per_object"][name] = {
            "stable_without_sampling": ok_asis / poses_per_object,
            "stable_with_sampling": ok_sampled / poses_per_object,
            "mean_deviation_rad": float(np.mean(deviations)) if deviations else None,
        }
        total["asis"] += ok_asis
        total["sampled"] += ok_sampled
        total["n"] += poses_per_object
    res["stable_without_sampling"] = total["asis"] / total["n"]
    res["stable_with_sampling"] = total["sampled"] / total["n"]
    res["placements"] = total["n"]
    res["seconds_per_sampled_placement"] = (time.perf_counter() - t0) / total["n"]
    return res


if __name__ == "__main__":
    main(run, __doc__)
