"""The MJCF file of a :class:`dexman.sim.Scene`, for MuJoCo (``Scene.to_mjcf``)."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from dexman import _rotations
from dexman.collision import CollisionConfig, collision_shape


def write_scene_mjcf(
    scene,
    path: str | os.PathLike,
    gravity_compensation: bool,
    collision: CollisionConfig | None,
    frictions: tuple[float, float],
) -> Path:
    """Writes ``scene`` to ``path`` as :meth:`dexman.sim.Scene.to_mjcf` documents, with the
    sliding ``frictions`` (table, objects) the simulator uses; returns the path."""
    table_friction, object_friction = frictions
    from dexman import robot as robot_mod

    src = robot_mod.load(scene.robot).mjcf_path
    root = ET.parse(src).getroot()
    root.set("model", "dexman_scene")
    world = root.find("worldbody")
    base = ET.Element("body", name="robot_base", pos=_v(scene.robot_base[:3, 3]),
                      quat=_v(_quat(scene.robot_base[:3, :3])))  # fmt: skip
    for child in list(world):
        world.remove(child)
        base.append(child)
    if gravity_compensation:
        for body in base.iter("body"):
            body.set("gravcomp", "1")
    world.append(base)
    t = scene.table
    world.append(ET.Element(
        "geom", name="table", type="box",
        pos=_v([*t.center, t.height - t.thickness / 2]),
        size=_v([t.size[0] / 2, t.size[1] / 2, t.thickness / 2]),
        friction=f"{table_friction} 0.005 0.0001", rgba="0.6 0.45 0.3 1",
    ))  # fmt: skip
    asset = root.find("asset")
    if asset is None:
        asset = ET.Element("asset")
        root.insert(list(root).index(world), asset)
    for o in scene.objects:
        shape = collision_shape(o.vertices, o.faces, collision)
        # MuJoCo takes each mesh geom's convex hull, as rapier does each part.
        meshes = ([(o.vertices, o.faces)] if shape.is_plain_hull
                  else [(p, None) for p in shape.parts])  # fmt: skip
        body = ET.SubElement(world, "body", name=o.name, pos=_v(o.pose[:3, 3]),
                             quat=_v(_quat(o.pose[:3, :3])))  # fmt: skip
        ET.SubElement(body, "freejoint", name=f"{o.name}_free")
        for k, (mv, mf) in enumerate(meshes):
            name = f"{o.name}_mesh" + (f"_{k}" if k else "")
            mesh = ET.SubElement(asset, "mesh", name=name, vertex=_v(mv.ravel()))
            if mf is not None:
                mesh.set("face", " ".join(map(str, mf.ravel())))
            ET.SubElement(body, "geom", type="mesh", mesh=name, density=_v([o.density]),
                          friction=f"{object_friction} 0.005 0.0001", condim="4")  # fmt: skip
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(out, encoding="unicode")
    return out


def _v(xs) -> str:
    return " ".join(f"{float(x) + 0.0:.9g}" for x in xs)


def _quat(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix, ``w >= 0``."""
    q = _rotations.quat_wxyz(R)
    return -q if q[0] < 0 else q
