"""Bad input straight into the compiled module: every function and method of
``dexman._core``, called with arguments drawn from pools of good and bad values by the
parameter's type (the stub generator's tables), raises a Python exception or returns, and
never lets a Rust panic through (``pyo3_runtime.PanicException``)."""

from __future__ import annotations

import importlib.util
import inspect
import itertools
from pathlib import Path

import numpy as np
import pytest

from dexman import _core, geom
from dexman import robot as robot_mod

_spec = importlib.util.spec_from_file_location(
    "gen_stub", Path(__file__).resolve().parents[1] / "tools" / "gen_stub.py"
)
stub = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(stub)

CALLS = 200
"""Argument draws per function."""

_ALIASES = {"F1": 1, "F2": 2, "F3": 3, "F4": 4, "I2": 2, "B1": 1, "B2": 2, "B3": 3}


def _array_dims() -> dict[tuple[str, str], int]:
    """``(function, parameter) → ndim`` of the binding's array parameters, read from its
    Rust sources, so that most draws get past the conversion into the Rust code."""
    import re

    dims: dict[tuple[str, str], int] = {}
    src = Path(__file__).resolve().parents[1] / "crates" / "dexman-py" / "src"
    arr = re.compile(r"(\w+): (?:Option<)?(?:(F[1-4]|I2|B[1-3])|PyReadonlyArray(\d))<'py")
    for path in sorted(src.rglob("*.rs")):
        for m in re.finditer(r"fn (\w+)(?:<'py>)?\((.*?)\)\s*(?:->|\{)", path.read_text(),
                             re.S):  # fmt: skip
            name = "__init__" if m.group(1) == "new" else m.group(1)
            for a in arr.finditer(m.group(2)):
                dims[(name, a.group(1))] = _ALIASES.get(a.group(2)) or int(a.group(3))
    return dims


DIMS = _array_dims()


def _box():
    v = np.array([[x, y, z] for x in (-0.03, 0.03) for y in (-0.03, 0.03) for z in (-0.03, 0.03)])
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    return v, f


def _pools(robot_core):
    rng = np.random.default_rng(0)
    v, f = _box()
    eye = np.tile(np.eye(4), (2, 1, 1))
    nan = rng.normal(size=(5, 3))
    nan[2, 1] = np.nan
    K = np.array([[50.0, 0, 4], [0, 50, 4], [0, 0, 1]])
    f64 = [np.zeros(0), np.zeros(3), np.zeros((0, 3)), rng.normal(size=(5, 3)), nan,
           rng.normal(size=(5, 2)), np.eye(4), eye, eye[:, :3], K, np.zeros((3, 3)),
           np.full((2, 8, 8), 0.5), np.full((2, 8, 8), -1.0), rng.normal(size=(2, 2, 9, 3)),
           np.full((4, 4), np.inf), v, np.zeros((2, 1, 4, 4)), rng.normal(size=(2, 3)),
           rng.normal(size=(3, 58))]  # fmt: skip
    objects = [(v, f, np.eye(4), 0.1, True, None), (v, f + 20, np.eye(4), -1.0, False, None),
               (v[:0], f[:0], np.eye(4)[:3], 0.1, True, [v, v[:2]])]  # fmt: skip
    return {
        "F64": f64,
        "I64": [f, f + 8, -f, f[:0], f[:, :2], np.zeros((3, 3), np.int64)],
        "B": [
            np.ones((2, 8, 8), bool),
            np.zeros((8, 8), bool),
            np.zeros(0, bool),
            np.ones(5, bool),
        ],
        "U8": [np.ones((2, 8, 8), np.uint8), np.zeros((8, 8), np.uint8)],
        "float": [0.0, 0.01, 1.0, -1.0, float("nan"), float("inf")],
        "int": [0, 1, 3, -1],
        "bool": [True, False],
        "str": ["", "x", "<mujoco/>", "/nonexistent.xml"],
        "list[int]": [[], [0], [0, 0], [7], [2, 2, 2], [0, 0, 0], [100000, 100000, 100000]],
        "list[float]": [[], [0.0, 0.0, 0.0], [float("nan")] * 3],
        "list[float] | None": [None, [0.75, 0.3, 0.0, 0.8, 1.0, 0.04], [float("nan")] * 6, []],
        "list[F64]": [[v], [], [v[:0]], [nan]],
        stub._OBJECTS: [[objects[0]], [objects[1]], [objects[2]], []],
        "RobotModel | None": [None, robot_core],
        "RobotModel": [robot_core],
    }


def _values(pools, t: str):
    if t in pools:
        return pools[t]
    if t.endswith(" | None"):
        return [None, *_values(pools, t.removesuffix(" | None"))]
    raise KeyError(t)


def _cases():
    out = []
    for name in sorted(dir(_core)):
        obj = getattr(_core, name)
        if name.startswith("_") or name in ("set_num_threads",):
            continue
        if inspect.isclass(obj):
            for m in sorted(vars(obj)):
                if not m.startswith("_") and callable(getattr(obj, m)):
                    out.append(f"{name}.{m}")
            if getattr(obj, "__text_signature__", None):
                out.append(f"{name}.__init__")
        elif callable(obj):
            out.append(name)
    return out


@pytest.fixture(scope="module")
def targets():
    robot = robot_mod.load("g1_shadow")
    from dexman import sim

    v, f = _box()
    T = np.eye(4)
    T[:3, 3] = (0.32, -0.15, 0.78)
    scene = sim.Scene(sim.Table(), [sim.SceneObject("box", v, f, T)])
    env = sim.VecEnv(scene, robot, num_envs=2)
    return {"RobotModel": robot._core, "VecEnvCore": env._core}


@pytest.mark.parametrize("qualname", _cases())
def test_no_panic_crosses_the_binding(qualname, targets):
    cls_name, _, method = qualname.rpartition(".")
    if cls_name:
        cls = getattr(_core, cls_name)
        fn = cls if method == "__init__" else getattr(targets[cls_name], method)
        sig_of = cls if method == "__init__" else getattr(cls, method)
    else:
        fn = sig_of = getattr(_core, qualname)
    try:
        params = [p for p in inspect.signature(sig_of).parameters.values() if p.name != "self"]
    except (ValueError, TypeError):  # a getter without a signature
        params = []
    pools = _pools(targets["RobotModel"])
    choices = []
    for p in params:
        t = stub.OVERRIDES.get((qualname, p.name)) or stub.PARAMS.get(p.name)
        if t is None:
            pytest.fail(f"{qualname}: no type for {p.name!r} in tools/gen_stub.py")
        if p.default is None and "None" not in t:
            t += " | None"
        values = _values(pools, t)
        nd = DIMS.get((method or qualname, p.name))
        if nd is not None:  # mostly arrays of the right rank, some not
            right = [x for x in values if not isinstance(x, np.ndarray) or x.ndim == nd]
            wrong = [x for x in values if all(x is not r for r in right)]
            values = right * 4 + wrong[:2]
        choices.append(values)
    rng = np.random.default_rng(abs(hash(qualname)) % 2**32)
    total = int(np.prod([len(c) for c in choices])) if choices else 1
    draws = (itertools.product(*choices) if total <= CALLS else
             ([c[rng.integers(len(c))] for c in choices] for _ in range(CALLS)))  # fmt: skip
    try:
        for args in draws:
            try:
                fn(*args)
            except Exception:  # any Python error is fine; pyo3's PanicException is not one
                pass
            except BaseException as exc:
                pytest.fail(f"{qualname}{_shown(args)}: {type(exc).__name__}: {exc}")
    finally:
        geom.set_num_threads(None)


def _shown(args) -> str:
    def one(a):
        if isinstance(a, np.ndarray):
            return f"array{a.shape}{'+nan' if a.dtype.kind == 'f' and np.isnan(a).any() else ''}"
        return repr(a)[:40]

    return "(" + ", ".join(one(a) for a in args) + ")"
