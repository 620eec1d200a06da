"""The binding's contract: clear errors naming the argument, the GIL released, the stub in
step with the module, thread control, and fork safety."""

from __future__ import annotations

import ast
import importlib.util
import inspect
import multiprocessing as mp
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import dexman
from dexman import _core, geom
from dexman.errors import DegenerateGeometryError, DexmanError, InvalidInputError

CUBE_V = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1.0]]
)
CUBE_F = np.array(
    [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
     [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]]
)  # fmt: skip
P = np.random.default_rng(0).normal(size=(20, 3))
NAN_P = P.copy()
NAN_P[3, 1] = np.nan
INF_P = P.copy()
INF_P[0, 0] = np.inf
EYE = np.eye(4)
POSES = np.tile(EYE, (3, 1, 1))
K = np.array([[100.0, 0, 32], [0, 100, 24], [0, 0, 1]])
SCALED = np.diag([2.0, 1, 1, 1])

BAD_CALLS = {
    "nan points": (lambda: geom.nearest_vertices(NAN_P, P), "points"),
    "inf vertices": (lambda: geom.nearest_vertices(P, INF_P), "vertices"),
    "empty vertices": (lambda: geom.nearest_vertices(P, np.zeros((0, 3))), "vertices"),
    "points (N,2)": (lambda: geom.nearest_vertices(P[:, :2], P), "points"),
    "complex points": (lambda: geom.nearest_vertices(P.astype(complex), P), "points"),
    "string points": (lambda: geom.nearest_vertices([["a", "b", "c"]], P), "points"),
    "ragged points": (lambda: geom.nearest_vertices([[1, 2, 3], [1, 2]], P), "points"),
    "no faces": (lambda: geom.closest_points_on_mesh(P, CUBE_V, np.zeros((0, 3), int)), "faces"),
    "float faces": (lambda: geom.closest_points_on_mesh(P, CUBE_V, CUBE_F.astype(float)), "faces"),
    "face index out of range": (
        lambda: geom.closest_points_on_mesh(P, CUBE_V, CUBE_F + 1),
        "faces",
    ),
    "negative face index": (lambda: geom.closest_points_on_mesh(P, CUBE_V, CUBE_F - 1), "faces"),
    "collinear mesh": (
        lambda: geom.closest_points_on_mesh(P, np.outer(np.arange(3.0), [1, 1, 1]), [[0, 1, 2]]),
        "faces",
    ),
    "nan mesh vertex": (lambda: geom.closest_points_on_mesh(P, NAN_P[:8], CUBE_F), "vertices"),
    "contact keypoints (T,J,2)": (
        lambda: geom.contact_pairs(np.zeros((3, 2, 2)), [P], POSES[:, None], [0.1, 0.1]),
        "keypoints",
    ),
    "contact poses wrong T": (
        lambda: geom.contact_pairs(np.zeros((2, 2, 3)), [P], POSES[:, None], [0.1, 0.1]),
        "poses",
    ),
    "contact non-rigid pose": (
        lambda: geom.contact_pairs(np.zeros((1, 2, 3)), [P], SCALED[None, None], 0.1),
        "poses",
    ),
    "contact objects a 0-d array": (
        lambda: geom.contact_pairs(np.zeros((1, 2, 3)), np.array(1.0), EYE[None, None], 0.1),
        "objects",
    ),
    "contact no objects": (
        lambda: geom.contact_pairs(np.zeros((1, 2, 3)), [], np.zeros((1, 0, 4, 4)), 0.1),
        "objects",
    ),
    "contact thresholds length": (
        lambda: geom.contact_pairs(np.zeros((1, 2, 3)), [P], EYE[None, None], [0.1]),
        "thresholds",
    ),
    "contact negative threshold": (
        lambda: geom.contact_pairs(np.zeros((1, 2, 3)), [P], EYE[None, None], [0.1, -1]),
        "thresholds",
    ),
    "contact nan keypoint": (
        lambda: geom.contact_pairs(np.full((1, 2, 3), np.nan), [P], EYE[None, None], 0.1),
        "keypoints",
    ),
    "kabsch mismatched": (lambda: geom.kabsch(P, P[:10]), "Q"),
    "kabsch two points": (lambda: geom.kabsch(P[:2], P[:2]), "P"),
    "kabsch collinear": (lambda: geom.kabsch(np.outer(np.arange(5.0), [1, 0, 0]), P[:5]), "P"),
    "kabsch nan": (lambda: geom.kabsch(NAN_P, P), "P"),
    "kabsch negative weight": (lambda: geom.kabsch(P, P, -np.ones(20)), "weights"),
    "kabsch zero weights": (lambda: geom.kabsch(P, P, np.zeros(20)), "weights"),
    "umeyama coincident": (lambda: geom.umeyama(np.ones((5, 3)), P[:5]), "P"),
    "ransac threshold": (lambda: geom.kabsch_ransac(P, P, threshold=0.0), "threshold"),
    "ransac iterations": (lambda: geom.kabsch_ransac(P, P, max_iterations=0), "max_iterations"),
    "plane collinear": (lambda: geom.fit_plane(np.outer(np.arange(5.0), [1, 2, 3])), "points"),
    "plane two points": (lambda: geom.fit_plane(P[:2]), "points"),
    "plane empty": (lambda: geom.fit_plane(np.zeros((0, 3))), "points"),
    "icp nan target": (lambda: geom.icp(P, NAN_P), "target"),
    "icp bad distance": (lambda: geom.icp(P, P, max_correspondence_distance=-1), "max_corr"),
    "raster K": (lambda: geom.rasterize(CUBE_V, CUBE_F, EYE, np.eye(3) * 0, 4, 4), "K"),
    "raster height": (lambda: geom.rasterize(CUBE_V, CUBE_F, EYE, K, 0, 4), "height"),
    "raster T shape": (lambda: geom.rasterize(CUBE_V, CUBE_F, EYE[:3], K, 4, 4), "T"),
    "add_s lengths": (lambda: geom.add_s(POSES, POSES[:2], P), "T_gt"),
    "add_s nan pose": (lambda: geom.add_s(np.full((2, 4, 4), np.nan), POSES[:2], P), "T_pred"),
    "add_s empty model": (lambda: geom.add_s(POSES, POSES, np.zeros((0, 3))), "model_points"),
    "auc nan": (lambda: geom.auc([0.1, np.nan]), "errors"),
    "auc range": (lambda: geom.auc([0.1], max_threshold=0.0), "threshold"),
    "stability one frame": (lambda: geom.temporal_stability(POSES[:1], POSES[:1]), "T_pred"),
    "affine shapes": (lambda: geom.affine_align(np.ones((4, 4)), np.ones((4, 5))), "d_dst"),
    "affine constant": (lambda: geom.affine_align(np.ones((4, 4)), np.ones((4, 4))), "d_src"),
    "threads zero": (lambda: geom.set_num_threads(0), "n"),
    "threads huge": (lambda: geom.set_num_threads(2**64), "n"),
    "seed huge": (lambda: geom.kabsch_ransac(P, P, seed=2**64), "seed"),
    "threshold None": (lambda: geom.kabsch_ransac(P, P, threshold=None), "threshold"),
    "icp distance None": (lambda: geom.icp(P, P, max_correspondence_distance=None), "max_corr"),
    "vsd delta string": (
        lambda: geom.vsd(
            POSES,
            POSES,
            CUBE_V,
            CUBE_F,
            np.ones((3, 4, 4)),
            np.ones((3, 4, 4), bool),
            K,
            delta="a",
        ),
        "delta",
    ),
    "failure iou nan": (
        lambda: geom.failure_rate(
            POSES, POSES, CUBE_V, np.ones((3, 4, 4), bool), K, iou_threshold=np.nan
        ),
        "iou_threshold",
    ),
    "kabsch overflow": (lambda: geom.kabsch(P * 1e160, P * 1e160), "P"),
    "kabsch weight overflow": (lambda: geom.kabsch(P[:5], P[:5], [1e308] * 5), "weights"),
    "plane overflow": (lambda: geom.fit_plane(P * 1e160), "points"),
    "normals k": (lambda: geom.estimate_normals(P, 2), "k"),
    "silhouette too large": (
        lambda: geom.silhouette(P * 0.01 + [0, 0, 0.5], EYE, K, 2**32, 2**32),
        "height",
    ),
    "raster too large": (lambda: geom.rasterize(CUBE_V, CUBE_F, EYE, K, 2**40, 2**40), "height"),
}


@pytest.mark.parametrize("case", sorted(BAD_CALLS))
def test_bad_input_raises_a_dexman_error_naming_the_argument(case):
    call, arg = BAD_CALLS[case]
    with pytest.raises(DexmanError) as info:
        call()
    assert isinstance(info.value, ValueError)
    assert arg in str(info.value), f"{case}: {info.value!r} does not name {arg!r}"


def test_degenerate_errors_have_their_own_class():
    with pytest.raises(DegenerateGeometryError):
        geom.kabsch(np.outer(np.arange(5.0), [1, 0, 0]), P[:5])
    with pytest.raises(DegenerateGeometryError):
        geom.closest_points_on_mesh(P, CUBE_V, np.zeros((0, 3), int))
    assert issubclass(DegenerateGeometryError, InvalidInputError)
    assert dexman.DexmanError is DexmanError


def test_empty_queries_are_fine():
    nn = geom.nearest_vertices(np.zeros((0, 3)), P)
    idx, d = nn.index, nn.distance
    assert idx.shape == (0,) and d.shape == (0,)
    res = geom.closest_points_on_mesh(np.zeros((0, 3)), CUBE_V, CUBE_F)
    assert res.points.shape == (0, 3)


def test_non_contiguous_and_integer_inputs_are_converted():
    big = np.asfortranarray(np.random.default_rng(1).normal(size=(50, 6)))[:, ::2]
    assert not big.flags.c_contiguous
    idx = geom.nearest_vertices(big, big).index
    np.testing.assert_array_equal(idx, np.arange(50))
    T = geom.kabsch(np.eye(3, dtype=int) * 2, np.eye(3, dtype=int) * 2)
    np.testing.assert_allclose(T, np.eye(4), atol=1e-12)


def tick_rate(call) -> float:
    """Loop turns per second this thread makes while ``call`` runs in another thread, counted
    over the middle 80% of the call."""
    window = {}

    def work():
        window["start"] = time.perf_counter()
        call()
        window["end"] = time.perf_counter()

    t = threading.Thread(target=work)
    stamps = []
    t.start()
    while t.is_alive():
        stamps.append(time.perf_counter())
    t.join()
    s, e = window["start"], window["end"]
    lo, hi = s + 0.1 * (e - s), e - 0.1 * (e - s)
    assert e - s > 0.05, "the call is too short to tell"
    return sum(lo < x < hi for x in stamps) / (hi - lo)


def test_long_calls_release_the_gil():
    rng = np.random.default_rng(0)
    model = rng.normal(size=(100_000, 3))
    poses = np.tile(np.eye(4), (40, 1, 1))
    poses[:, :3, 3] = rng.normal(scale=0.01, size=(40, 3))
    alone = tick_rate(lambda: time.sleep(0.3))  # sleeping releases the GIL
    # One kernel worker: with one per core, the probe loop also competes for a core, and any
    # other load on a 2-core machine then starves it as a held GIL would.
    threads = geom.get_num_threads()
    geom.set_num_threads(1)
    try:
        released = tick_rate(
            lambda: geom.add_s(poses, np.tile(np.eye(4), (40, 1, 1)), model, align=False)
        )
    finally:
        geom.set_num_threads(threads)
    # A C call that holds the GIL stops this thread almost entirely: the probe can tell.
    big = rng.random(3_000_000).tolist()
    held = tick_rate(lambda: sorted(big))
    assert released > 0.2 * alone, (released, alone)
    assert held < 0.05 * alone, (held, alone)


def _stub() -> tuple[dict[str, list[str]], dict[str, dict[str, list[str]]]]:
    """Functions (name → parameters) and classes (name → member → parameters) of the stub."""
    tree = ast.parse(Path(_core.__file__).with_name("_core.pyi").read_text())

    def params(f):
        return [a.arg for a in f.args.args if a.arg != "self"]

    funcs = {n.name: params(n) for n in tree.body if isinstance(n, ast.FunctionDef)}
    classes = {
        c.name: {f.name: params(f) for f in c.body if isinstance(f, ast.FunctionDef)}
        for c in tree.body
        if isinstance(c, ast.ClassDef)
    }
    return funcs, classes


def test_stub_matches_the_compiled_module():
    funcs, classes = _stub()
    public = {n for n in dir(_core) if not n.startswith("_")}
    assert set(funcs) | set(classes) == public
    for name, params in funcs.items():
        assert list(inspect.signature(getattr(_core, name)).parameters) == params, name
    for cname, members in classes.items():
        cls = getattr(_core, cname)
        init = members.pop("__init__", None)
        assert {m for m in dir(cls) if not m.startswith("_")} == set(members), cname
        if init is not None:
            assert list(inspect.signature(cls).parameters) == init, f"{cname}()"
        for m, params in members.items():
            attr = getattr(cls, m)
            if callable(attr):
                got = [p for p in inspect.signature(attr).parameters if p != "self"]
                assert got == params, f"{cname}.{m}"
    assert (Path(dexman.__file__).parent / "py.typed").is_file()


def test_stub_is_what_the_generator_writes(tmp_path):
    """``tools/gen_stub.py --check`` passes on the committed stub and fails on a stale one."""
    path = Path(__file__).resolve().parents[1] / "tools" / "gen_stub.py"
    spec = importlib.util.spec_from_file_location("gen_stub", path)
    gen_stub = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen_stub)
    stub = Path(_core.__file__).with_name("_core.pyi")
    assert gen_stub.main(["--check", "--stub", str(stub)]) == 0
    stale = tmp_path / "_core.pyi"
    text = stub.read_text()
    assert "def kabsch(p: F64, q: F64," in text
    stale.write_text(text.replace("def kabsch(p: F64, q: F64,", "def kabsch(p: F64,"))
    assert gen_stub.main(["--check", "--stub", str(stale)]) == 1


def test_thread_count_can_be_set_and_results_do_not_depend_on_it():
    rng = np.random.default_rng(3)
    pts, verts = rng.normal(size=(20_000, 3)), rng.normal(size=(5000, 3))
    before = geom.get_num_threads()
    try:
        geom.set_num_threads(1)
        assert geom.get_num_threads() == 1
        one = geom.nearest_vertices(pts, verts)
        geom.set_num_threads(2)
        two = geom.nearest_vertices(pts, verts)
    finally:
        geom.set_num_threads(None)
    assert geom.get_num_threads() == before
    np.testing.assert_array_equal(one.index, two.index)
    np.testing.assert_array_equal(one.distance, two.distance)


def _child(q):
    rng = np.random.default_rng(5)
    pts, verts = rng.normal(size=(50_000, 3)), rng.normal(size=(5000, 3))
    q.put(float(geom.nearest_vertices(pts, verts).distance.sum()))


def test_kernels_work_in_a_forked_child_after_the_parent_used_the_pool():
    geom.set_num_threads(2)
    try:
        rng = np.random.default_rng(5)
        pts, verts = rng.normal(size=(50_000, 3)), rng.normal(size=(5000, 3))
        expected = float(geom.nearest_vertices(pts, verts).distance.sum())
        ctx = mp.get_context("fork")
        q = ctx.Queue()
        p = ctx.Process(target=_child, args=(q,))
        p.start()
        p.join(timeout=60)
        assert p.exitcode == 0, "the forked child hung or crashed"
        assert q.get(timeout=5) == expected
    finally:
        geom.set_num_threads(None)


def test_dense_vertices_keeps_the_corners_and_fills_the_faces():
    import trimesh

    box = trimesh.creation.box((0.06, 0.06, 0.06))
    dense = geom.dense_vertices(box.vertices, box.faces, 0.005)
    assert np.allclose(dense[: len(box.vertices)], box.vertices)
    # A point in the middle of a face now has a vertex within the spacing.
    probe = np.array([[0.03, 0.0, 0.0]])
    near = geom.nearest_vertices(probe, dense).distance
    assert near[0] <= 0.005 < geom.nearest_vertices(probe, box.vertices).distance[0]
    assert np.array_equal(geom.dense_vertices(box.vertices, box.faces, 1.0), box.vertices)
    with pytest.raises(InvalidInputError):
        geom.dense_vertices(box.vertices, [[0, 1, 99]], 0.005)
    with pytest.raises(InvalidInputError):
        geom.dense_vertices(box.vertices, box.faces, 0.0)
