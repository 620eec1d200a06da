"""Writes ``python/dexman/_core.pyi`` from the compiled module, or checks it (``--check``).

Names, parameters, defaults and docstrings come from ``dexman._core`` itself (pyo3's
``__text_signature__`` and doc comments), so the stub cannot drift from the bindings; only the
types, which the compiled module does not carry, come from the tables below. A function,
parameter or property missing from the tables is an error: a new binding gets its types here.

    python tools/gen_stub.py           # rewrite the stub (then formatted with ruff if found)
    python tools/gen_stub.py --check   # exit 1 if the stub differs from what would be written
"""

from __future__ import annotations

import argparse
import ast
import inspect
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

HEADER = """\
# Type stub of the compiled module dexman._core (crates/dexman-py), written by
# tools/gen_stub.py from the module's signatures: rerun it after changing a binding. Users call
# the façades (dexman.geom, dexman.robot, dexman.sim), which check and convert arguments; these
# functions expect C-contiguous float64 arrays (int64 faces, bool masks) of the shapes noted.
import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]
U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
U32 = npt.NDArray[np.uint32]

__version__: str
"""

_OBJECTS = "list[tuple[F64, I64, F64, float, bool, list[F64] | None]]"

# Parameter types by name; `= None` defaults add `| None`.
PARAMS: dict[str, str] = {
    **dict.fromkeys(
        "points vertices p q weights source target init target_normals t k t_pred t_gt "
        "model_points values depth d_src d_dst depth_map hand_points depth_points keypoints "
        "poses thresholds t_init targets q_init base q0 joint_targets object_poses".split(),
        "F64",
    ),
    "faces": "I64",
    **dict.fromkeys("masks mask_pred mask_gt valid mask".split(), "B"),
    **dict.fromkeys(
        "threshold confidence max_correspondence_distance tolerance min_threshold "
        "max_threshold delta iou_threshold table_height max_angle stable_angle density "
        "pos_tolerance rot_tolerance object_pos_noise object_yaw_noise dt "
        "contact_prediction".split(),
        "float",
    ),
    **dict.fromkeys(
        "max_iterations seed normal_neighbours height width n_samples steps site restarts "
        "num_envs substeps solver_iterations pgs_iterations n".split(),
        "int",
    ),
    **dict.fromkeys(
        "with_scale align higher_is_better trajectory gravity_compensation".split(), "bool"
    ),
    **dict.fromkeys("path text name".split(), "str"),
    **dict.fromkeys("sites joints env_ids contact_sites counts".split(), "list[int]"),
    "table": "list[float] | None",
    "robot": "RobotModel | None",
}

# Where a name means something else in one function: (qualified name, parameter) → type.
OVERRIDES: dict[tuple[str, str], str] = {
    ("estimate_normals", "k"): "int",
    ("failure_rate", "valid"): "B | None",
    ("contact_pairs", "objects"): "list[F64]",
    ("rollout_objects", "objects"): _OBJECTS,
    ("VecEnvCore.__init__", "objects"): _OBJECTS,
    ("fuse_tsdf", "labels"): "U8",
    ("fuse_tsdf", "t_cam_vol"): "F64",
    ("fuse_tsdf", "origin"): "list[float]",
    ("fuse_tsdf", "voxel"): "float",
    ("fuse_tsdf", "dims"): "list[int]",
    ("fuse_tsdf", "trunc"): "float",
}

RETURNS: dict[str, str] = {
    "nearest_vertices": "tuple[I64, F64]",
    "closest_points_on_mesh": "tuple[F64, F64, I64, F64]",
    "contact_pairs": "tuple[I64, I64, I64, I64, F64]",
    "kabsch": "F64",
    "umeyama": "tuple[F64, float]",
    "kabsch_ransac": "tuple[F64, B]",
    "register_batch": "tuple[F64, F64, list[Exception | None]]",
    "fit_plane": "tuple[F64, float]",
    "fit_plane_ransac": "tuple[F64, float, B]",
    "icp": "tuple[F64, float, float, int, bool]",
    "estimate_normals": "F64",
    "rasterize": "tuple[F64, B]",
    "silhouette": "B",
    "align_first_frame": "F64",
    "add_s": "F64",
    "add": "F64",
    "auc": "float",
    "vsd": "F64",
    "mask_iou": "F64",
    "failure_rate": "tuple[float, F64, B]",
    "temporal_stability": "tuple[float, float, F64]",
    "affine_align": "tuple[float, float]",
    "unproject_depth": "F64",
    "fuse_tsdf": "tuple[F32, F32, U32]",
    "hand_width_scale": "float",
    "sample_stable_pose": "tuple[F64, bool, float, int, F64, F64, F64, B]",
    "rollout_objects": "F64",
    "set_num_threads": "None",
    "get_num_threads": "int",
    "RobotModel.from_file": "RobotModel",
    "RobotModel.from_string": "RobotModel",
    "RobotModel.site_joints": "list[int]",
    "RobotModel.fk": "F64",
    "RobotModel.geoms": (
        "list[tuple[int, str, tuple[float, float, float], tuple[float, float, float], "
        "tuple[float, float, float, float]]]"
    ),
    "RobotModel.site_poses": "F64",
    "RobotModel.site_jacobians": "F64",
    "RobotModel.ik": "tuple[F64, F64, F64, B]",
    "VecEnvCore.__init__": "None",
    "VecEnvCore.reset": "None",
    "VecEnvCore.step": "None",
    "VecEnvCore.step_some": "None",
    "VecEnvCore.reset_counts": "list[int]",
    "VecEnvCore.set_reset_counts": "None",
    "VecEnvCore.observe": "tuple[F64, F64, F64, F64, F64, F64]",
}

PROPERTIES: dict[str, str] = {
    "RobotModel.dof": "int",
    "RobotModel.joint_names": "list[str]",
    "RobotModel.body_names": "list[str]",
    "RobotModel.site_names": "list[str]",
    "RobotModel.body_parents": "list[int]",
    "RobotModel.limits": "F64",
    "VecEnvCore.sizes": "tuple[int, int, int, int, int]",
}

STUB = Path(__file__).resolve().parents[1] / "python" / "dexman" / "_core.pyi"


class MissingType(LookupError):
    """A function, parameter or property of the module that the type tables do not cover."""


def _signature(qualname: str, obj, method: bool = False) -> str:
    """``(params) -> return`` of ``obj``, typed from the tables; ``self`` first for a method."""
    params = ["self"] if method else []
    for p in inspect.signature(obj).parameters.values():
        if p.name == "self":
            continue
        t = OVERRIDES.get((qualname, p.name)) or PARAMS.get(p.name)
        if t is None:
            raise MissingType(f"{qualname}: no type for parameter {p.name!r}")
        if p.default is inspect.Parameter.empty:
            params.append(f"{p.name}: {t}")
        else:
            if p.default is None and "None" not in t:
                t += " | None"
            params.append(f"{p.name}: {t} = {p.default!r}")
    if qualname not in RETURNS:
        raise MissingType(f"{qualname}: no return type")
    return f"({', '.join(params)}) -> {RETURNS[qualname]}"


def _doc(obj, indent: str) -> list[str]:
    """The docstring of ``obj`` as stub lines (none for pyo3's bare signature text)."""
    doc = inspect.getdoc(obj)
    if not doc or doc.startswith(obj.__name__ + "("):
        return []
    lines = doc.replace('"""', "'''").splitlines()
    if len(lines) == 1:
        return [f'{indent}"""{lines[0]}"""']
    body = [f"{indent}{line}" if line else "" for line in lines[1:]]
    return [f'{indent}"""{lines[0]}', *body, f'{indent}"""']


def _def(head: str, doc: list[str]) -> list[str]:
    return [head, *doc] if doc else [f"{head} ..."]


def _class(name: str, cls: type) -> list[str]:
    out = [f"class {name}:", *_doc(cls, "    ")]
    if cls.__text_signature__ is not None:
        out.append(f"    def __init__{_signature(f'{name}.__init__', cls, method=True)}: ...")
    for member in sorted(m for m in vars(cls) if not m.startswith("_")):
        raw = vars(cls)[member]
        qual = f"{name}.{member}"
        if inspect.isgetsetdescriptor(raw) or inspect.ismemberdescriptor(raw):
            if qual not in PROPERTIES:
                raise MissingType(f"{qual}: no property type")
            out += ["    @property", f"    def {member}(self) -> {PROPERTIES[qual]}: ..."]
        elif isinstance(raw, staticmethod):
            out += ["    @staticmethod", f"    def {member}{_signature(qual, raw.__func__)}: ..."]
        else:
            sig = _signature(qual, getattr(cls, member), method=True)
            out.append(f"    def {member}{sig}: ...")
    return out


def generate(core: ModuleType) -> str:
    """The stub's text for the compiled module ``core``, unformatted."""
    names = sorted(n for n in dir(core) if not n.startswith("_"))
    funcs = [n for n in names if not isinstance(getattr(core, n), type)]
    classes = [n for n in names if isinstance(getattr(core, n), type)]
    out = [HEADER]
    for n in funcs:
        f = getattr(core, n)
        out += _def(f"def {n}{_signature(n, f)}:", _doc(f, "    "))
    for n in classes:
        out += ["", *_class(n, getattr(core, n))]
    return "\n".join(out) + "\n"


def _format(path: Path) -> None:
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if ruff:
        subprocess.run([ruff, "format", "--quiet", str(path)], check=True)


def _same(a: str, b: str) -> bool:
    """Same stub up to layout and comments."""
    return ast.dump(ast.parse(a)) == ast.dump(ast.parse(b))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare instead of writing")
    ap.add_argument("--stub", type=Path, default=STUB, help="the stub file (%(default)s)")
    args = ap.parse_args(argv)
    from dexman import _core

    text = generate(_core)
    if args.check:
        current = args.stub.read_text() if args.stub.is_file() else ""
        if not _same(text, current):
            print(f"{args.stub} is out of date: run python tools/gen_stub.py", file=sys.stderr)
            return 1
        return 0
    args.stub.write_text(text)
    _format(args.stub)
    return 0


if __name__ == "__main__":
    sys.exit(main())
