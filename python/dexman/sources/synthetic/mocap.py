"""Long motion-capture demonstrations with ground truth, as a hand–object mocap rig records them.

``generate_mocap(spec, path, seed)`` writes the mocap ``.npz`` that
:func:`dexman.sources.load_demo` reads (see :mod:`dexman.sources`): ``hands (T, 2, 21, 3)``
in the simulator frame (hands (left, right), MediaPipe order, NaN where a hand is missing),
``object_vertices (V, 3)``, ``object_faces (F, 3)``, ``object_poses (T, 4, 4)``
(object-to-simulator), ``fps``, ``table_height`` and ``task`` (the task in words). Beside it,
``<stem>.truth.npz`` holds the noise-free hands and poses, the grasps in the object frame and
the phase boundaries, and ``<stem>.spec.json`` the spec, the seed and what was drawn from it.

Frames: the simulator frame (z up, the person where the robot stands, facing +x; the table top
at ``table_height``, see :class:`dexman.sim.Table`). A demo runs: rest → reach (the wrist
starts ``start_distance`` from the object, often beside or behind the torso) → close the grip
→ manipulate (the object follows the grasping hands rigidly) → open → retreat → rest. Motions
are minimum-jerk between keyframes; the recorded hands and poses carry temporally correlated
noise and, optionally, dropouts (runs of NaN frames of a hand).

Kinds: ``lift`` (raise, small tilt, put down), ``pour`` (raise, tilt about a horizontal axis,
hold, tilt back, put down), ``carry`` (raise and move across the table, put down),
``two_hand_carry`` (a box held between both palms, carried) and ``drink`` (raise to the mouth,
tilt, bring back: far outside a robot arm's reach).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from dexman import _rotations as rotations
from dexman import geom
from dexman.errors import InvalidInputError
from dexman.sim import Table
from dexman.sources.synthetic import shapes
from dexman.sources.synthetic.hand import grasp, hand_template, thumb_to

__all__ = ["KINDS", "MocapSpec", "generate_mocap", "mocap_task_text"]

KINDS = ("lift", "pour", "carry", "two_hand_carry", "drink")
PHASES = ("rest", "reach", "close", "manipulation", "open", "retreat", "rest_after")
"""The phases of a demo, in order (``<stem>.truth.npz`` gives the frame each starts at)."""

Range = tuple[float, float]

_PALM = 0.012
"""How far the palm keypoints (wrist, MCPs) are from a surface the palm presses on, m."""

TWO_HAND_BOX = (0.16, 0.24, 0.14)
"""The box extents (m) of a two-hand carry when the spec gives none: wider than a palm."""

_XY = (0.32, -0.18)
_DEFAULTS = {  # per kind: lift (m), tilt (rad), carry (m), manipulation (s)
    "lift": ((0.10, 0.15), (0.05, 0.25), (0.0, 0.0), (5, 6)),
    "pour": ((0.20, 0.30), (1.05, 2.09), (0.0, 0.05), (6, 8)),
    "carry": ((0.05, 0.10), (0.0, 0.1), (0.20, 0.35), (5, 7)),
    "two_hand_carry": ((0.08, 0.15), (0.0, 0.05), (0.15, 0.25), (5, 7)),
    "drink": ((0.9, 0.9), (1.0, 1.4), (0.8, 0.8), (6, 8)),
}


@dataclass
class MocapSpec:
    """What to generate. Lengths in metres, angles in radians, times in seconds, simulator
    frame. A ``(lo, hi)`` range is drawn uniformly per seed; a number means ``(v, v)``.
    Fields left ``None`` take the kind's default (:func:`generate_mocap` records them)."""

    kind: str = "lift"
    """One of :data:`KINDS`."""
    object: str = "box"
    """``"box"``, ``"cylinder"``, ``"mug"``, ``"sphere"``, ``"apple"`` or a mesh file trimesh
    reads (a relative path in a JSON spec is taken from the spec's folder when it is there)."""
    size: tuple[float, float, float] | None = None
    """Extents: of a box; (diameter, diameter, height) of a cylinder or of a mug's body (its
    handle sticks out along the object's +y); a sphere's or apple's bounding box; a mesh file
    is scaled to fit it, or kept at its own scale when ``None``."""
    vertices: int | None = None
    """Densify the mesh to about this many vertices (midpoint subdivision, as a scan's density),
    with ``scan_noise``; ``None`` keeps it."""
    scan_noise: float = 0.0005
    """Standard deviation of a densified mesh's vertices along their normals."""
    side: str = "right"
    """The grasping hand of one-hand kinds; the other hand is missing (NaN) throughout."""
    object_xy: tuple[float, float] | None = None
    """Where the object rests on the table; ``None``: in reach of the grasping arm(s), a carry
    starting on the far side of its way (mirrored in y for the left hand)."""
    object_yaw: float = 0.0
    table_height: float = 0.75
    fps: float = 120.0
    start_distance: Range = (0.3, 0.6)
    """Distance from the wrist keypoint to the object frame's origin in the first frame."""
    start_direction: tuple[float, float, float] | None = None
    """Where the wrist starts from the object (unit-normalised, turned by about 0.2 rad per seed);
    ``None``: back, out to the hand's side and a little up, towards the person's hip."""
    lift: Range | None = None
    """How far the grasp (the palm) rises above where it took the object."""
    tilt: Range | None = None
    """How far the object turns about the tilt axis through the palm (two hands: its centre)."""
    tilt_axis: tuple[float, float] | None = None
    """Horizontal (x, y) axis of the tilt; ``None``: -x for the right hand, +x for the left, so
    the top tips towards the person's middle."""
    carry: Range | None = None
    """How far the object moves horizontally (a drink: towards the mouth)."""
    carry_direction: tuple[float, float] | None = None
    """Horizontal (x, y) direction of the carry; ``None``: across the table to the other side
    (+y for the right hand and two hands, -y for the left); for a drink, back and inwards."""
    manipulation: Range | None = None
    """From the closed grip to the start of the release."""
    rest: Range = (0.3, 0.8)
    """Still before the reach and after the retreat."""
    reach: Range = (0.8, 1.4)
    """The approach and, likewise, the retreat."""
    grip: float = 0.35
    """Closing the grip and, likewise, opening it."""
    joint_noise: float = 0.002
    """Standard deviation of every recorded hand joint's noise, per axis."""
    pose_noise: tuple[float, float] = (0.004, 0.001)
    """(rotation rad, translation m) standard deviation of the recorded object poses."""
    noise_frames: float = 4.0
    """Correlation length of the noise in frames (a Gaussian of half of it smooths white noise)."""
    dropout: float = 0.0
    """Fraction of a present hand's frames lost (NaN), in runs of ``dropout_frames``."""
    dropout_frames: int = 12
    name: str = "mocap"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InvalidInputError(f"kind: one of {KINDS}, got {self.kind!r}")
        if self.side not in ("left", "right"):
            raise InvalidInputError(f"side: 'left' or 'right', got {self.side!r}")
        if not isinstance(self.object, str | os.PathLike):
            raise InvalidInputError(f"object: one of {shapes.PRIMITIVES} or a mesh path")
        self.object = os.fspath(self.object)
        if self.size is not None:
            self.size = _floats(self.size, "size", 3)
            if not all(0.005 < s < 1.0 for s in self.size):
                raise InvalidInputError(f"size: three extents in (0.005, 1) m, got {self.size}")
        if self.vertices is not None and not (
            isinstance(self.vertices, int) and 4 <= self.vertices <= 2_000_000
        ):
            raise InvalidInputError(f"vertices: an integer in [4, 2e6], got {self.vertices!r}")
        if self.size is None and self.kind == "two_hand_carry" and self.object == "box":
            self.size = TWO_HAND_BOX
        for k, v in zip(
            ("lift", "tilt", "carry", "manipulation"), _DEFAULTS[self.kind], strict=True
        ):
            if getattr(self, k) is None:
                setattr(self, k, v)
        for k, lo in (("start_distance", 0.05), ("lift", 0.0), ("tilt", 0.0), ("carry", 0.0),
                      ("manipulation", 0.5), ("rest", 0.0), ("reach", 0.2)):  # fmt: skip
            r = getattr(self, k)
            r = (r, r) if isinstance(r, int | float) else r
            r = _floats(r, k, 2)
            if not lo <= r[0] <= r[1] < 1e3:
                raise InvalidInputError(f"{k}: a range lo <= hi with lo >= {lo}, got {r}")
            setattr(self, k, r)
        if self.tilt[1] > math.pi:
            raise InvalidInputError(f"tilt: at most pi rad, got {self.tilt}")
        sgn = 1.0 if self.side == "right" else -1.0
        if self.start_direction is None:
            self.start_direction = (-0.85, -0.45 * sgn, 0.25)
        if self.tilt_axis is None:
            self.tilt_axis = (-sgn, 0.0)
        if self.carry_direction is None:
            self.carry_direction = (-1.0, 0.25 * sgn) if self.kind == "drink" else (0.0, sgn)
        for k, n in (("start_direction", 3), ("tilt_axis", 2), ("carry_direction", 2)):
            v = _floats(getattr(self, k), k, n)
            if np.linalg.norm(v) < 1e-6:
                raise InvalidInputError(f"{k}: a non-zero direction, got {v}")
            setattr(self, k, v)
        if self.object_xy is None:
            x, y = {"carry": (0.30, -0.26), "two_hand_carry": (0.30, -0.1)}.get(self.kind, _XY)
            self.object_xy = (x, sgn * y)
        self.object_xy = _floats(self.object_xy, "object_xy", 2)
        self.pose_noise = _floats(self.pose_noise, "pose_noise", 2)
        for k in ("fps", "table_height", "grip", "scan_noise", "joint_noise", "noise_frames",
                  "dropout", "object_yaw"):  # fmt: skip
            setattr(self, k, _floats([getattr(self, k)], k, 1)[0])
        checks = {
            "fps": 1.0 <= self.fps <= 2000.0,
            "table_height": 0.0 <= self.table_height <= 2.0,
            "grip": 0.05 <= self.grip <= 5.0,
            "scan_noise": 0.0 <= self.scan_noise < 0.005,
            "joint_noise": 0.0 <= self.joint_noise < 0.05,
            "pose_noise": 0.0 <= min(self.pose_noise) and max(self.pose_noise) < 0.1,
            "noise_frames": self.noise_frames > 0,
            "dropout": 0.0 <= self.dropout < 0.5,
            "dropout_frames": isinstance(self.dropout_frames, int) and self.dropout_frames >= 1,
        }
        for k, ok in checks.items():
            if not ok:
                raise InvalidInputError(f"{k}: out of range, got {getattr(self, k)!r}")

    @property
    def hands(self) -> tuple[str, ...]:
        """The grasping hands, in (left, right) order."""
        return ("left", "right") if self.kind == "two_hand_carry" else (self.side,)

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> MocapSpec:
        """A spec from a JSON object of its fields (``seed`` and ``drawn``, which
        ``<stem>.spec.json`` records, are left out)."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise InvalidInputError(f"{path}: not a readable JSON spec ({exc})") from exc
        if not isinstance(data, dict):
            raise InvalidInputError(f"{path}: a JSON object of spec fields, got {type(data)}")
        data.pop("seed", None)
        data.pop("drawn", None)
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise InvalidInputError(f"{path}: unknown spec fields {sorted(unknown)}")
        obj = data.get("object")
        if isinstance(obj, str) and obj not in shapes.PRIMITIVES:
            data["object"] = str(Path(path).parent / obj)  # a relative path: beside the spec
        return cls(**data)


def _floats(v, name: str, n: int) -> tuple[float, ...]:
    try:
        out = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name}: {n} numbers, got {v!r}") from None
    if len(out) != n or not all(math.isfinite(x) for x in out):
        raise InvalidInputError(f"{name}: {n} finite numbers, got {v!r}")
    return out


def mocap_task_text(spec: MocapSpec) -> str:
    """What the demo shows, in words (the dataset's task string)."""
    words = Path(spec.object).stem.replace("_", " ").split()  # "005_tomato_soup_can_textured"
    obj = " ".join(w for w in words if not w.isdigit() and w != "textured") or "object"
    hand = "both hands" if len(spec.hands) == 2 else f"the {spec.side} hand"
    verb = {"lift": "lift the {} and put it down", "pour": "pour from the {}",
            "carry": "carry the {} across the table", "two_hand_carry": "carry the {}",
            "drink": "drink from the {}"}[spec.kind]  # fmt: skip
    return f"{verb.format(obj)} with {hand}"


def _minjerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u * u)


def _keyframes(spec: MocapSpec, d: dict, rng) -> list[tuple[float, np.ndarray, float]]:
    """The object's manipulation as ``(duration fraction, offset (3,) m, tilt rad)`` keyframes
    reached in turn from the resting pose ``(0, (0, 0, 0), 0)``."""
    h, a, c = d["lift"], d["tilt"], d["carry"]
    direction = np.array([*spec.carry_direction, 0.0]) / np.linalg.norm(spec.carry_direction)
    up = np.array([0.0, 0.0, h])

    def wobble(s: float) -> np.ndarray:  # a held object is never quite still
        return rng.normal(0, s, 3) * [1, 1, 0.5]

    zero = np.zeros(3)
    if spec.kind == "lift":
        return [(0.08, zero, 0.0), (0.3, up, a), (0.22, up + wobble(0.01), 0.6 * a),
                (0.3, wobble(0.008) * [1, 1, 0], 0.0), (0.1, zero, 0.0)]  # fmt: skip
    if spec.kind == "pour":
        top = up + c * direction
        return [(0.06, zero, 0.0), (0.2, top, 0.0), (0.16, top, a), (0.18, top + wobble(0.01), a),
                (0.14, top, 0.0), (0.2, zero, 0.0), (0.06, zero, 0.0)]  # fmt: skip
    if spec.kind in ("carry", "two_hand_carry"):
        return [(0.06, zero, 0.0), (0.22, up + 0.15 * c * direction, 0.5 * a),
                (0.38, up + 0.85 * c * direction + wobble(0.005), a), (0.26, c * direction, 0.0),
                (0.08, c * direction, 0.0)]  # fmt: skip
    mouth = up + c * direction
    return [(0.05, zero, 0.0), (0.25, mouth, 0.0), (0.1, mouth, a), (0.15, mouth + wobble(0.01), a),
            (0.1, mouth, 0.0), (0.27, zero, 0.0), (0.08, zero, 0.0)]  # fmt: skip


def _object_motion(spec, d, rng, T0, pivot, t):
    """Object poses ``(len(t), 4, 4)`` over manipulation times ``t`` (0 to 1): minimum-jerk
    between keyframes, tilted about ``pivot (3,)`` (sim frame) around the tilt axis."""
    keys = _keyframes(spec, d, rng)
    ends = np.cumsum([k[0] for k in keys])
    ends /= ends[-1]
    axis = np.array([*spec.tilt_axis, 0.0]) / np.linalg.norm(spec.tilt_axis)
    off, ang = np.zeros((len(t), 3)), np.zeros(len(t))
    prev_o, prev_a, start = np.zeros(3), 0.0, 0.0
    for (_, o, a), end in zip(keys, ends, strict=True):
        s = _minjerk((t - start) / (end - start))
        sel = t >= start
        off[sel] = prev_o + s[sel, None] * (o - prev_o)
        ang[sel] = prev_a + s[sel] * (a - prev_a)
        prev_o, prev_a, start = o, a, end
    R = rotations.exp(ang[:, None] * axis)
    P = np.repeat(np.eye(4)[None], len(t), axis=0)
    P[:, :3, :3] = R @ T0[:3, :3]
    P[:, :3, 3] = (T0[:3, 3] - pivot) @ np.swapaxes(R, 1, 2) + pivot + off
    return P


def _palm_grasp(vertices, faces, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The wrist frame's rotation ``(3, 3)`` and the open and closed keypoints ``(21, 3)``
    (object frame) of a flat hand pressing its palm on the object's side: the left hand on the
    +y side, the right on the -y side, fingers along +x ending short of the front edge, thumb
    up along the side, tips on the surface; the open hand 3.5 cm out from the side."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    sgn = 1.0 if side == "left" else -1.0
    z_w = np.array([0.0, sgn, 0.0])  # out of the palm's back: the palm faces the object
    x_w = np.array([1.0, 0.0, 0.0])
    R = np.column_stack([x_w, np.cross(z_w, x_w), z_w])
    # Wrist frame: the face is the plane z = -_PALM; curl the fingers until their tips reach it.
    curls = np.linspace(0.0, 0.6, 61)
    depth = [abs(hand_template(c, side)[[8, 12, 16], 2].mean() + _PALM) for c in curls]
    closed = hand_template(float(curls[int(np.argmin(depth))]), side)
    up = 1.0 if side == "right" else -1.0  # the thumb side, +z in the object frame both ways
    thumb_to(closed, np.array([0.075, up * 0.055, -_PALM]))
    # The tips end 1 cm short of the front edge, the MCPs at least 2 cm from the back one.
    reach = closed[[8, 12, 16], 0].max()
    x = max(hi[0] - 0.01 - reach, lo[0] + 0.02 - closed[[5, 17], 0].min())
    face = hi[1] if side == "left" else lo[1]
    wrist = np.array([x, face + sgn * _PALM, 0.5 * (lo[2] + hi[2])])
    closed = closed @ R.T + wrist
    on = geom.closest_points_on_mesh(closed[[4, 8, 12, 16, 20]], vertices, faces).points
    closed[[4, 8, 12, 16, 20]] = on
    opened = hand_template(0.1, side)
    thumb_to(opened, np.array([0.075, up * 0.065, -0.005]))
    return R, opened @ R.T + wrist + 0.035 * z_w, closed


def _noise(rng, shape: tuple[int, ...], sigma: float, frames: float) -> np.ndarray:
    """Temporally correlated noise ``shape`` (time first) of standard deviation ``sigma``:
    white noise smoothed by a Gaussian of ``frames / 2`` frames."""
    s = max(frames / 2, 1e-3)
    r = max(math.ceil(3 * s), 1)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / s) ** 2)
    k /= np.sqrt((k * k).sum())  # unit variance out of unit variance in
    w = rng.normal(size=(shape[0] + 2 * r, int(np.prod(shape[1:], dtype=int))))
    out = np.stack([np.convolve(w[:, j], k, mode="valid") for j in range(w.shape[1])], -1)
    return sigma * out.reshape(shape)


def generate_mocap(spec: MocapSpec, path: str | os.PathLike, seed: int = 0) -> Path:
    """Writes one mocap demo (see the module docstring) and returns the ``.npz`` path:
    ``path`` itself when it ends in ``.npz``, else ``path / f"{spec.name}.npz"``. Files are
    written atomically; the same ``spec`` and ``seed`` give the same arrays.

    Raises:
        InvalidInputError: an unreadable mesh (``object``), or a spec whose motion puts the
            object into the table or starts a wrist in it.
    """
    rng = np.random.default_rng(seed)
    out = Path(path)
    out = out if out.suffix == ".npz" else out / f"{spec.name}.npz"
    out.parent.mkdir(parents=True, exist_ok=True)
    vertices, faces = shapes.object_mesh(
        spec.object, spec.size, spec.vertices, spec.scan_noise, rng
    )
    d = {k: float(rng.uniform(*getattr(spec, k))) for k in ("lift", "tilt", "carry")}
    for k, r in (("rest", spec.rest), ("reach", spec.reach), ("manipulation", spec.manipulation),
                 ("retreat", spec.reach), ("rest_after", spec.rest)):  # fmt: skip
        d[k] = float(rng.uniform(*r))
    cy, sy = math.cos(spec.object_yaw), math.sin(spec.object_yaw)
    T0 = np.eye(4)
    T0[:3, :3] = [[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]
    T0[:3, 3] = [*spec.object_xy, spec.table_height - vertices[:, 2].min()]
    # Grasps in the object frame, with each hand's wrist frame rotation in it.
    grips = {}
    for side in spec.hands:
        if spec.kind == "two_hand_carry":
            grips[side] = _palm_grasp(vertices, faces, side)
        else:  # hand.grasp keeps the template's axes
            grips[side] = (np.eye(3), *grasp(vertices, faces, side, 0.0))
    # The timeline: phase k runs over [bounds[k], bounds[k + 1]) with progress u[k] 0 → 1.
    durs = [d["rest"], d["reach"], spec.grip, d["manipulation"], spec.grip, d["retreat"],
            d["rest_after"]]  # fmt: skip
    bounds = np.concatenate([[0.0], np.cumsum(durs)])
    n = round(bounds[-1] * spec.fps) + 1
    t = np.arange(n) / spec.fps
    u = np.clip((t[None] - bounds[:-1, None]) / np.maximum(durs, 1e-9)[:, None], 0.0, 1.0)
    phase_frames = np.minimum(np.searchsorted(t, bounds), n - 1)  # the first frame of each
    pivot = np.zeros(3)  # two hands turn the object about its centre, one about its palm
    if spec.kind != "two_hand_carry":
        pivot = grips[spec.side][2][[5, 9, 13, 17]].mean(axis=0)
    poses = _object_motion(spec, d, rng, T0, T0[:3, :3] @ pivot + T0[:3, 3], u[3])
    low = (poses[:, 2, :3] @ vertices.T).min(axis=1) + poses[:, 2, 3]
    if low.min() < spec.table_height - 1e-3:
        raise InvalidInputError(
            f"tilt, lift: the object goes {spec.table_height - low.min():.3f} m into the table "
            f"at {t[low.argmin()]:.2f} s (lift {d['lift']:.3f} m, tilt {d['tilt']:.2f} rad)"
        )
    hands = np.full((n, 2, 21, 3), np.nan)
    for side in spec.hands:
        h = ("left", "right").index(side)
        hands[:, h] = _hand_motion(spec, side, grips[side], poses, t, bounds, u, rng, d)
    rec, rec_poses = _record(spec, hands, poses, rng)
    _atomic(out, lambda f: np.savez(
        f, hands=rec, object_vertices=vertices, object_faces=faces, object_poses=rec_poses,
        fps=np.float64(spec.fps), table_height=np.float64(spec.table_height),
        task=np.array(mocap_task_text(spec))))  # fmt: skip
    grasp_obj = np.full((2, 21, 3), np.nan)
    for side in spec.hands:
        grasp_obj[("left", "right").index(side)] = grips[side][2]
    stem, names = out.with_suffix(""), (*PHASES, "end")
    _atomic(Path(f"{stem}.truth.npz"), lambda f: np.savez(
        f, hands=hands, object_poses=poses, grasp=grasp_obj, phase_frames=phase_frames,
        phase_names=np.array(names)))  # fmt: skip
    d |= {"frames": n, "phase_frames": dict(zip(names, phase_frames.tolist(), strict=True))}
    text = json.dumps(asdict(spec) | {"seed": seed, "drawn": d}, indent=1) + "\n"
    _atomic(Path(f"{stem}.spec.json"), lambda f: f.write(text.encode()))
    return out


def _hand_motion(spec, side, grip, poses, t, bounds, u, rng, d) -> np.ndarray:
    """``(T, 21, 3)`` keypoints of one hand (sim frame) over the timeline: far → open at the
    object → closed and carried rigidly with it → open → far."""
    R_g, opened, closed = grip
    S_open, S_closed = (opened - opened[0]) @ R_g, (closed - closed[0]) @ R_g  # wrist frame
    g = _minjerk(u[2]) - _minjerk(u[4])  # 0 open .. 1 closed
    w_obj = opened[0] + g[:, None] * (closed[0] - opened[0])
    S = S_open + g[:, None, None] * (S_closed - S_open)
    Wr = poses[:, :3, :3] @ R_g
    Wp = np.einsum("tij,tj->ti", poses[:, :3, :3], w_obj) + poses[:, :3, 3]
    S_relax = hand_template(0.35, side)
    table = Table(height=spec.table_height)
    for phase, k, at in (("reach", 1, 2), ("retreat", 5, 5)):
        i = min(np.searchsorted(t, bounds[at]), len(t) - 1)  # the frame at the object, open
        sel = (t < bounds[2]) if k == 1 else (t >= bounds[5])
        s = _minjerk(u[k][sel]) if k == 1 else 1 - _minjerk(u[k][sel])  # 0 far .. 1 there
        dist = float(rng.uniform(*spec.start_distance))
        direction = rotations.exp(rng.normal(0, 0.2 / math.sqrt(3), 3)) @ (
            np.array(spec.start_direction) / np.linalg.norm(spec.start_direction))  # fmt: skip
        R_far = rotations.exp(rng.normal(0, 0.5 / math.sqrt(3), 3)) @ Wr[i]
        arc = float(rng.uniform(0.04, 0.1))
        centre = poses[0 if k == 1 else -1, :3, 3]
        rel = rotations.log(R_far.T @ Wr[i])
        Wr[sel] = R_far @ rotations.exp(s[:, None] * rel)
        S[sel] = S_relax + s[:, None, None] * (S_open - S_relax)
        for _ in range(12):  # tip the far end up, then raise the arc, until clear of the table
            p_far = centre + dist * direction
            if _in_table(p_far, table, math.inf) > 0:
                raise InvalidInputError(
                    f"start_direction: the {side} wrist's {phase} ends at "
                    f"{np.round(p_far, 3).tolist()}, in or under the table"
                )
            Wp_sel = p_far + s[:, None] * (Wp[i] - p_far)
            Wp_sel[:, 2] += arc * np.sin(np.pi * s)
            kp = np.einsum("tkj,tij->tki", S[sel], Wr[sel]) + Wp_sel[:, None]
            depth = _in_table(kp, table).max(axis=1)
            far = s < 1e-9
            if depth[far].max(initial=0.0) > 0:
                direction = direction + np.array([0.0, 0.0, depth[far].max() / dist + 0.01])
                direction /= np.linalg.norm(direction)
            elif depth.max() > 0:
                arc += depth.max() + 0.01
            else:
                break
        else:
            raise InvalidInputError(f"start_direction: the {side} hand's {phase} hits the table")
        Wp[sel] = Wp_sel
        d[f"{side}_{phase}_distance"] = dist
    return np.einsum("tkj,tij->tki", S, Wr) + Wp[:, None]


def _in_table(p: np.ndarray, table: Table, thickness: float | None = None) -> np.ndarray:
    """How deep points ``p (..., 3)`` are below the table's top within its slab (``thickness``,
    default the table's; 0 outside it), m."""
    inside = np.ones(p.shape[:-1], bool)
    for i in range(2):
        inside &= np.abs(p[..., i] - table.center[i]) <= table.size[i] / 2
    inside &= p[..., 2] > table.height - (table.thickness if thickness is None else thickness)
    return np.where(inside, np.maximum(table.height + 0.002 - p[..., 2], 0.0), 0.0)


def _record(spec, hands, poses, rng) -> tuple[np.ndarray, np.ndarray]:
    """What the rig records: the hands and poses with correlated noise, and dropouts."""
    n = len(hands)
    present = [("left", "right").index(s) for s in spec.hands]
    rec = hands.copy()
    rec[:, present] += _noise(rng, (n, len(present), 21, 3), spec.joint_noise, spec.noise_frames)
    rec_poses = poses.copy()
    w = _noise(rng, (n, 3), spec.pose_noise[0] / math.sqrt(3), spec.noise_frames)
    rec_poses[:, :3, :3] = rotations.exp(w) @ poses[:, :3, :3]
    rec_poses[:, :3, 3] += _noise(rng, (n, 3), spec.pose_noise[1] / math.sqrt(3), spec.noise_frames)
    runs = round(spec.dropout * n / spec.dropout_frames)
    for h in present:
        for s0 in rng.integers(1, max(n - spec.dropout_frames - 1, 2), size=runs):
            rec[s0 : s0 + spec.dropout_frames, h] = np.nan
    return rec, rec_poses


def _atomic(path: Path, write) -> None:
    """Calls ``write(binary file)`` on a temporary name, then renames it to ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
    os.replace(tmp, path)
