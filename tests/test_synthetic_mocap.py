"""The mocap generator: long hand–object takes that load as mocap demos, start far from the
object, hold it rigidly with the fingertips on its surface, tilt and lift within their spec,
leave the robot's reach where asked, and carry dense or concave meshes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dexman import cli, geom, robot
from dexman.errors import InvalidInputError
from dexman.perception import HandObjectTrack
from dexman.sources import MocapDemo, load_demo
from dexman.sources.synthetic import MocapSpec, generate_mocap, shapes
from dexman.sources.synthetic.mocap import KINDS, PHASES
from dexman.stages.evaluate import task_text

from conftest import YCB_DIR

SPECS = Path(__file__).resolve().parents[1] / "tools" / "long_demo_specs"
TIPS = [4, 8, 12, 16, 20]
PALM = [5, 9, 13, 17]


def _take(path: Path) -> tuple[MocapDemo, dict, dict]:
    """The demo, its truth arrays and what its spec drew."""
    demo = load_demo(path)
    stem = str(path.with_suffix(""))
    with np.load(f"{stem}.truth.npz") as z:
        truth = {k: z[k] for k in z.files}
    return demo, truth, json.loads(Path(f"{stem}.spec.json").read_text())["drawn"]


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    """One take of each kind (a mug for the pour and the drink), generated once."""
    root = tmp_path_factory.mktemp("mocap")
    objects = {"pour": "mug", "drink": "mug", "carry": "cylinder"}
    out = {}
    for seed, kind in enumerate(KINDS):
        spec = MocapSpec(kind=kind, object=objects.get(kind, "box"), name=kind)
        out[kind] = _take(generate_mocap(spec, root, seed=seed))
    return out


def _in_object_frame(points: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """``points (T, K, 3)`` sim frame → object frame of ``poses (T, 4, 4)``."""
    R, t = poses[:, :3, :3], poses[:, :3, 3]
    return np.einsum("tji,tkj->tki", R, points - t[:, None])


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    c = (np.einsum("...ij,...ij->...", Ra, Rb) - 1) / 2
    return np.arccos(np.clip(c, -1.0, 1.0))


def _shoulders() -> dict[str, np.ndarray]:
    g1 = robot.load("g1_shadow")
    poses = g1.fk(g1.neutral())
    return {s: poses[g1.body_names.index(f"{s}_shoulder_pitch_link")][:3, 3] for s in g1.hands}


def test_a_take_loads_as_a_mocap_demo_at_120_hz_with_its_task(takes):
    demo, truth, drawn = takes["pour"]
    assert isinstance(demo, MocapDemo)
    n = drawn["frames"]
    assert demo.hands.shape == (n, 2, 21, 3) and demo.object_poses.shape == (n, 4, 4)
    assert demo.fps == 120.0 and demo.table_height == 0.75
    assert demo.faces.shape[1] == 3 and demo.vertices.shape[1] == 3
    np.testing.assert_allclose(demo.object_poses[:, 3], np.tile([0, 0, 0, 1.0], (n, 1)))
    R = demo.object_poses[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.tile(np.eye(3), (n, 1, 1)), atol=1e-9)
    assert demo.task == "pour from the mug with the right hand"
    assert task_text(demo, HandObjectTrack.from_mocap(demo)) == demo.task
    # The phases in order; the manipulation as long as asked.
    frames = truth["phase_frames"]
    assert list(truth["phase_names"]) == [*PHASES, "end"] and np.all(np.diff(frames) > 0)
    lo, hi = MocapSpec(kind="pour").manipulation
    assert lo - 0.01 <= (frames[4] - frames[3]) / demo.fps <= hi + 0.01


def test_the_same_seed_gives_the_same_take_and_another_seed_another(tmp_path):
    spec = MocapSpec(kind="lift", dropout=0.02)
    a, b, c = (generate_mocap(spec, tmp_path / f"{k}.npz", seed=s)
               for k, s in (("a", 4), ("b", 4), ("c", 5)))  # fmt: skip
    with np.load(a) as za, np.load(b) as zb, np.load(c) as zc:
        assert za.files == zb.files
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k])
        n = min(len(za["hands"]), len(zc["hands"]))  # another seed draws other times, too
        assert not np.allclose(za["hands"][:n, 1], zc["hands"][:n, 1], equal_nan=True)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_wrist_starts_far_within_the_requested_distance(tmp_path, seed):
    spec = MocapSpec(kind="carry", start_distance=(0.45, 0.55))
    demo, truth, drawn = _take(generate_mocap(spec, tmp_path, seed=seed))
    d = np.linalg.norm(demo.hands[0, 1, 0] - demo.object_poses[0, :3, 3])
    assert 0.45 - 0.01 <= d <= 0.55 + 0.01
    assert abs(d - drawn["right_reach_distance"]) < 0.01  # up to the recording's noise
    assert demo.hands[0, 1, 0, 0] < 0.1  # behind the person's torso
    # It reaches the object: at the grasp the wrist is within a hand's length of it.
    grasp = truth["phase_frames"][3]
    assert np.linalg.norm(truth["hands"][grasp, 1, 0] - truth["object_poses"][grasp, :3, 3]) < 0.12


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_pour_tilts_within_the_spec_about_a_horizontal_axis(tmp_path, seed):
    spec = MocapSpec(kind="pour", object="cylinder", tilt=(1.05, 2.09), lift=(0.2, 0.3))
    demo, truth, drawn = _take(generate_mocap(spec, tmp_path, seed=seed))
    R = demo.object_poses[:, :3, :3]
    tilt = _angle(R[:1], R)
    assert 1.05 - 0.03 <= tilt.max() <= 2.09 + 0.03
    assert abs(tilt.max() - drawn["tilt"]) < 0.03
    # The tilt is about a horizontal axis: the object's up axis leaves the vertical by as much.
    up = truth["object_poses"][:, :3, 2]
    np.testing.assert_allclose(np.arccos(np.clip(up[:, 2], -1, 1)).max(), drawn["tilt"], atol=1e-6)
    # The palm rises by the drawn lift before the tilt, then comes back down.
    palm = truth["hands"][:, 1][:, PALM].mean(axis=1)
    s, e = truth["phase_frames"][3:5]
    top = palm[s:e, 2].max() - palm[s, 2]
    assert top >= drawn["lift"] - 1e-6 and 0.2 <= drawn["lift"] <= 0.3
    assert abs(truth["object_poses"][-1, 2, 3] - truth["object_poses"][0, 2, 3]) < 1e-9


@pytest.mark.parametrize("kind", ["lift", "pour", "two_hand_carry"])
def test_the_object_follows_the_grasping_hands_rigidly(takes, kind):
    demo, truth, _ = takes[kind]
    s, e = truth["phase_frames"][3:5]
    for h in (0, 1) if kind == "two_hand_carry" else (1,):
        exact = _in_object_frame(truth["hands"][s:e, h], truth["object_poses"][s:e])
        assert np.abs(exact - exact[0]).max() < 1e-9
        seen = _in_object_frame(demo.hands[s:e, h], demo.object_poses[s:e])
        assert seen.std(axis=0).max() < 0.006  # the recording's noise only
        world = demo.hands[s:e, h]
        assert np.ptp(world, axis=0).max() > 0.05  # while the object moves


@pytest.mark.parametrize("kind", KINDS)
def test_a_grasp_puts_the_fingertips_on_the_surface_and_no_joint_inside(takes, kind):
    trimesh = pytest.importorskip("trimesh")
    demo, truth, _ = takes[kind]
    mesh = trimesh.Trimesh(demo.vertices, demo.faces, process=False)
    assert mesh.is_watertight
    for kp in truth["grasp"]:
        if np.isnan(kp).all():
            continue
        dist = geom.closest_points_on_mesh(kp[TIPS], demo.vertices, demo.faces).distance
        assert dist.max() < 1e-4
        depth = trimesh.proximity.signed_distance(mesh, kp)  # positive inside
        assert depth.max() < 0.002
        assert (
            geom.closest_points_on_mesh(kp[PALM], demo.vertices, demo.faces).distance.max() < 0.05
        )


def test_a_one_hand_take_misses_the_other_hand_throughout(tmp_path, takes):
    demo, _, _ = takes["lift"]
    assert np.isnan(demo.hands[:, 0]).all() and np.isfinite(demo.hands[:, 1]).all()
    left = load_demo(generate_mocap(MocapSpec(kind="lift", side="left"), tmp_path / "l.npz"))
    assert np.isnan(left.hands[:, 1]).all() and np.isfinite(left.hands[:, 0]).all()
    assert left.object_poses[0, 1, 3] > 0  # the left hand's object is on its side
    assert HandObjectTrack.from_mocap(left).hand_valid.sum(axis=0)[1] == 0


def test_dropouts_lose_whole_frames_of_a_hand_in_runs(tmp_path):
    spec = MocapSpec(kind="two_hand_carry", dropout=0.04, dropout_frames=10)
    demo, _, _ = _take(generate_mocap(spec, tmp_path, seed=3))
    for h in (0, 1):
        lost = np.isnan(demo.hands[:, h]).any(axis=(1, 2))
        assert (np.isnan(demo.hands[lost, h]).all()) and 0.02 <= lost.mean() <= 0.045
        starts = np.flatnonzero(np.diff(lost.astype(int)) == 1)
        assert len(starts) >= 3 and not lost[0] and not lost[-1]
    assert np.isfinite(demo.object_poses).all()


def test_two_hands_hold_the_box_between_their_palms(takes):
    demo, truth, drawn = takes["two_hand_carry"]
    assert np.isfinite(demo.hands).all()
    left, right = truth["grasp"]
    half = demo.vertices.max(axis=0)
    # The palms face each other across the box's width, just outside its sides.
    assert left[PALM, 1].min() > half[1] and right[PALM, 1].max() < -half[1]
    np.testing.assert_allclose(left[PALM, 1], half[1] + 0.012, atol=2e-3)
    np.testing.assert_allclose(right[PALM, 1], -half[1] - 0.012, atol=2e-3)
    z = truth["object_poses"][:, 2, 3]
    assert z.max() - z[0] >= drawn["lift"] - 1e-6
    moved = np.linalg.norm(truth["object_poses"][-1, :2, 3] - truth["object_poses"][0, :2, 3])
    assert abs(moved - drawn["carry"]) < 1e-9


def test_the_object_and_hands_stay_out_of_the_table(takes):
    for demo, truth, _ in takes.values():
        P = truth["object_poses"]
        low = (P[:, 2, :3] @ demo.vertices.T).min(axis=1) + P[:, 2, 3]
        assert low.min() >= 0.75 - 1e-3
        kp = truth["hands"][np.isfinite(truth["hands"])].reshape(-1, 3)
        over = (np.abs(kp[:, 0] - 0.45) <= 0.4) & (np.abs(kp[:, 1]) <= 0.6)
        assert kp[over & (kp[:, 2] > 0.71), 2].min() >= 0.75


def test_the_drink_leaves_the_robots_reach_and_the_others_stay_in_it(takes):
    shoulders = _shoulders()
    for kind, (demo, truth, _) in takes.items():
        s, e = truth["phase_frames"][2:6:3]
        far = 0.0
        for h, side in enumerate(("left", "right")):
            if np.isnan(truth["hands"][:, h]).all():
                continue
            d = np.linalg.norm(truth["hands"][s:e, h, 0] - shoulders[side], axis=1)
            far = max(far, d.max())
        if kind == "drink":
            wrist = demo.hands[:, 1, 0]
            assert min(np.linalg.norm(wrist - p, axis=1).max() for p in shoulders.values()) > 0.7
        else:  # a G1 arm reaches about 0.45 m from its shoulder
            assert far < 0.42, kind


def test_a_densified_mesh_has_about_the_asked_vertex_count(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    spec = MocapSpec(kind="lift", object="apple", vertices=31_000, scan_noise=0.0005)
    demo, truth, _ = _take(generate_mocap(spec, tmp_path, seed=0))
    assert abs(len(demo.vertices) - 31_000) <= 0.05 * 31_000
    mesh = trimesh.Trimesh(demo.vertices, demo.faces, process=False)
    assert mesh.is_watertight
    assert np.abs(np.ptp(demo.vertices, axis=0) - shapes.DEFAULT_SIZES["apple"]).max() < 0.004
    tips = truth["grasp"][1, TIPS]
    assert geom.closest_points_on_mesh(tips, demo.vertices, demo.faces).distance.max() < 1e-4


@pytest.mark.skipif(not YCB_DIR.is_dir(), reason="needs ../shared/assets/ycb")
def test_a_ycb_mesh_is_densified_to_a_scans_count_keeping_its_shape():
    trimesh = pytest.importorskip("trimesh")
    path = YCB_DIR / "005_tomato_soup_can_textured.obj"
    v, f = shapes.object_mesh(str(path), None, 30_000, 0.0, np.random.default_rng(0))
    assert abs(len(v) - 30_000) <= 0.05 * 30_000
    original = trimesh.load(path, force="mesh")
    np.testing.assert_allclose(np.ptp(v, axis=0), np.ptp(original.vertices, axis=0), atol=1e-9)
    np.testing.assert_allclose(trimesh.Trimesh(v, f).area, original.area, rtol=1e-6)


def test_the_mug_is_concave_with_a_finger_sized_handle_opening():
    trimesh = pytest.importorskip("trimesh")
    v, f = shapes.mug_mesh(0.08, 0.095)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    assert mesh.convex_hull.volume > 2.5 * mesh.volume
    # The handle (on +y) leaves a hole of about 2 cm between itself and the wall, along x.
    h = shapes.MUG_HANDLE
    hole_y = 0.04 + (h["radius"] - h["tube"] - h["sink"]) / 2
    line = np.array([[x, hole_y, 0.0] for x in np.linspace(-0.02, 0.02, 9)])
    assert geom.closest_points_on_mesh(line[4:5], v, f).distance[0] > 0.009
    assert geom.closest_points_on_mesh(line, v, f).distance.min() > 0.005
    assert not mesh.contains(line).any()
    assert v[:, 1].max() > 0.04 + 0.025  # the handle sticks out of the wall


def test_bad_specs_are_refused_naming_the_field(tmp_path):
    for kwargs, field in [
        (dict(kind="throw"), "kind"),
        (dict(side="middle"), "side"),
        (dict(tilt=(2.0, 1.0)), "tilt"),
        (dict(tilt=(1.0, 4.0)), "tilt"),
        (dict(start_distance=(0.01, 0.2)), "start_distance"),
        (dict(vertices=2), "vertices"),
        (dict(size=(0.06, 0.06)), "size"),
        (dict(fps=0.0), "fps"),
        (dict(carry_direction=(0.0, 0.0)), "carry_direction"),
        (dict(dropout=0.7), "dropout"),
    ]:
        with pytest.raises(InvalidInputError, match=field):
            MocapSpec(**kwargs)
    with pytest.raises(InvalidInputError, match="object"):
        generate_mocap(MocapSpec(object=str(tmp_path / "none.obj")), tmp_path)
    with pytest.raises(InvalidInputError, match="start_direction"):
        generate_mocap(MocapSpec(start_direction=(0.5, 0.0, -1.0), start_distance=0.3), tmp_path)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"kind": "lift", "speed": 2}))
    with pytest.raises(InvalidInputError, match=r"bad\.json.*speed"):
        MocapSpec.from_json(bad)


def test_the_study_specs_ask_for_long_takes_with_far_starts():
    files = sorted(SPECS.glob("*.json"))
    specs = {f.stem: MocapSpec.from_json(f) for f in files}
    assert {s.kind for s in specs.values()} == set(KINDS)
    assert any((s.vertices or 0) >= 30_000 for s in specs.values())
    for name, s in specs.items():
        assert s.manipulation[0] >= 5.0 and s.start_distance[0] >= 0.3, name
        assert s.fps == 120.0, name
    assert specs["drink"].lift[0] >= 0.9


def test_dexman_synth_writes_a_mocap_take_and_its_spec_replays_it(tmp_path, capsys):
    out = tmp_path / "take.npz"
    assert cli.main(["synth", str(SPECS / "lift.json"), "--out", str(out), "--seed", "7"]) == 0
    assert "long_lift_box" in capsys.readouterr().out
    demo = load_demo(out)
    assert np.isnan(demo.hands[:, 0]).all() and demo.fps == 120.0
    again = tmp_path / "again"
    assert cli.main(["synth", str(tmp_path / "take.spec.json"), "--out", str(again)]) == 0
    with np.load(out) as a, np.load(again / "long_lift_box.npz") as b:
        np.testing.assert_array_equal(a["hands"], b["hands"])  # the recorded seed, 7
    assert cli.main(["synth", str(SPECS / "lift.json"), "--out", str(out), "--frames", "50"]) == 2
