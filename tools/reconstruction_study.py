"""Measures perception without the object's mesh against perception given it, on synthetic
demos with ground truth, and prints one JSON object.

    python tools/reconstruction_study.py box cylinder tools/rl_study_specs/box_lift_drift.json \\
        --ycb ../shared/assets/ycb/006_mustard_bottle_textured.obj --out runs/rec [--curate]

Each spec (a ``dexman synth`` preset or a JSON spec) is generated once with every sidecar; a
copy without ``object.obj`` is perceived beside it. Per demo: the Chamfer distance (mm) from
the reconstructed mesh to the true one (both posed in the first frame's camera frame), the
ADD-S AUC (0.10 m) of both pipelines' poses, each with its own mesh against the posed truth,
and whether the mesh is watertight. With ``--curate``, both folders also go through ``dexman
curate`` (``--preset``, ``--rollouts`` evaluation rollouts each) and the curated success
rates are compared.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import time
from pathlib import Path

import numpy as np

from dexman import geom, perception
from dexman.cli import PRESETS
from dexman.errors import DemoError
from dexman.sources import load_demo, synthetic


def posed(v: np.ndarray, T: np.ndarray) -> np.ndarray:
    return v @ T[:3, :3].T + T[:3, 3]


def _name(spec: str) -> str:
    p = Path(spec)
    if p.suffix != ".json":
        return spec
    return p.parent.name if p.name == "spec.json" else p.stem


def spec_of(name: str) -> synthetic.SynthSpec:
    if name in PRESETS:
        return synthetic.SynthSpec(**PRESETS[name])
    return synthetic.SynthSpec.from_json(name)


def measure(with_mesh: Path, without: Path) -> dict:
    import trimesh

    t = np.load(with_mesh / "truth.npz")
    t0 = time.perf_counter()
    rec = perception.perceive(load_demo(without))
    seconds = time.perf_counter() - t0
    given = perception.perceive(load_demo(with_mesh))
    ch = geom.chamfer(
        posed(rec.vertices, rec.T_cam_obj[0]),
        rec.faces,
        posed(t["vertices"], t["T_cam_obj"][0]),
        t["faces"],
    )

    mesh = trimesh.Trimesh(rec.vertices, rec.faces)
    truth_pts = geom.sample_surface(t["vertices"], t["faces"], 2000, 0)

    def auc(tr):
        """ADD-S AUC (0.10 m) with each pipeline's own model: the posed samples of its mesh
        against the truth's posed surface, frame by frame, in the camera frame (no first-frame
        alignment: the poses are metric, and a reconstruction's object frame is its own)."""
        own = geom.sample_surface(tr.vertices, tr.faces, 2000, 1)
        err = [
            geom.nearest_vertices(posed(own, P), posed(truth_pts, G)).distance.mean()
            for P, G in zip(tr.T_cam_obj, t["T_cam_obj"], strict=True)
        ]
        return float(geom.auc(np.array(err), 0.10))

    return {
        "chamfer_mm": round(ch.symmetric * 1000, 2),
        "reconstructed_to_true_mm": round(ch.a_to_b * 1000, 2),
        "true_to_reconstructed_mm": round(ch.b_to_a * 1000, 2),
        "watertight": bool(mesh.is_watertight),
        "volume_ratio": round(mesh.volume / trimesh.Trimesh(t["vertices"], t["faces"]).volume, 3),
        "faces": len(rec.faces),
        "add_s_auc": round(auc(rec), 3),
        "add_s_auc_given_mesh": round(auc(given), 3),
        "perceive_seconds": round(seconds, 1),
        "notes": [n for n in rec.notes if "mesh" in n],
    }


def curated(folder: Path, out: Path, preset: str, rollouts: int) -> float | None:
    from dexman import curate

    cfg = dataclasses.replace(curate.PRESETS[preset], rollouts=rollouts)
    report = curate.curate(folder, out, cfg, workers=1)
    rows = report["rows"]
    return rows[0]["success_rate"] if rows else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specs", nargs="*", default=["box", "cylinder"])
    ap.add_argument("--ycb", action="append", default=[], help="a YCB mesh file (repeatable)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--curate", action="store_true")
    ap.add_argument("--preset", default="demo")
    ap.add_argument("--rollouts", type=int, default=20)
    args = ap.parse_args()
    out = Path(args.out)
    specs = [(_name(s), spec_of(s)) for s in args.specs]
    for mesh in args.ycb:
        base = synthetic.SynthSpec(**PRESETS["cylinder"])
        specs.append(
            (Path(mesh).stem, dataclasses.replace(base, object=mesh, size=(0.06, 0.06, 0.12)))
        )
    results = []
    for name, spec in specs:
        if "object.obj" not in spec.sidecars:
            spec = dataclasses.replace(spec, sidecars=(*spec.sidecars, "object.obj"))
        with_mesh = synthetic.generate(spec, out / "with_mesh" / name)
        without = out / "without_mesh" / name
        shutil.rmtree(without, ignore_errors=True)
        shutil.copytree(with_mesh, without)
        (without / "object.obj").unlink()
        try:
            row = {"demo": name, **measure(with_mesh, without)}
        except DemoError as exc:  # named per demo, as curate reports it
            row = {"demo": name, "error": str(exc)}
            print(json.dumps(row), flush=True)
            results.append(row)
            continue
        if args.curate:
            for key, folder in (("given_mesh", with_mesh), ("reconstructed", without)):
                single = out / "curate_in" / key / name
                shutil.rmtree(single, ignore_errors=True)
                shutil.copytree(folder, single / name)
                row[f"success_{key}"] = curated(
                    single, out / "curate_out" / key / name, args.preset, args.rollouts
                )
        print(json.dumps(row), flush=True)
        results.append(row)
    print(json.dumps({"results": results}))


if __name__ == "__main__":
    main()
