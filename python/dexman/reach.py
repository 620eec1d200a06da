"""The reach of the robot's arms: which wrist targets they reach, where to place a demo so that
they reach the most of it, and the refusal of a demo that stays out of reach.

Frames: every pose and point is in the robot's world frame (z up), metres and radians.

Two tests of a wrist target, one cheap and one exact:

* The kinematic bound (:func:`arms`): a wrist site is never farther from its shoulder (a point
  on the axis of the arm's first joint) than the arm's length, the sum of the distances
  between the successive joint axes down to the wrist site, all read from the robot's
  description. A target beyond it misses by at least the excess.
* The robot's own IK (:meth:`dexman.robot.Robot.ik`, both position and orientation): the
  residual position error is the distance by which the wrist misses its target.

A frame *matters* (:func:`matters`) for a hand when that hand is near the object or the object
moves; a demo whose used wrist stays out of reach over frames that matter for longer than
:attr:`ReachConfig.max_span` is refused with an :class:`~dexman.errors.OutOfReachError` that
names the span. :class:`DemoReach` holds one demo's wrist targets and searches the rigid
motion (a translation in x, y and a yaw about the vertical) of the whole demo that reaches the
most of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dexman import _rotations, geom
from dexman import retarget as retarget_mod
from dexman import robot as robot_mod
from dexman.errors import InvalidInputError, OutOfReachError

__all__ = [
    "Arm",
    "DemoReach",
    "Reach",
    "ReachConfig",
    "arms",
    "beyond",
    "matters",
    "out_of_reach_spans",
    "reach",
    "refuse",
    "trunk_footprint",
    "yaw_shift",
]

IDLE_WEIGHT = 0.1
"""Weight in the placement score of a frame that does not matter, against 1 for one that does."""


@dataclass(frozen=True)
class ReachConfig:
    """Settings of the reach test, the placement for reach and the refusal (scene stage)."""

    place: bool = True
    """Move the whole demo (object and hands) to where the robot reaches the most of it."""
    shift: float = 0.5
    """Metres: the placement's translation searches ``[-shift, shift]`` in x and in y."""
    yaw: float = math.pi / 4
    """Radians: the placement's yaw about the vertical searches ``[-yaw, yaw]``."""
    grid: int = 5
    """Points per axis of the coarse search grid (odd, so the demo as it is is one)."""
    levels: int = 3
    """Rounds of the search, each on a grid twice as fine around the best so far."""
    frames: int = 40
    """Frames the search scores each candidate on (spread over the frames that matter)."""
    tolerance: float = 0.03
    """Metres: a wrist within this distance of its target reaches it."""
    max_span: float | None = 0.25
    """Seconds: the longest a used wrist may stay out of reach over frames that matter
    (``None``: never refuse)."""
    near: float = 0.10
    """Metres: a hand this close to the object's surface makes the frame matter."""
    margin: float = 0.03
    """Metres: a moved object's footprint stays this far inside the table's edges and
    outside the robot's trunk."""

    def __post_init__(self) -> None:
        def number(name: str, lo: float, hi: float = math.inf) -> None:
            v = getattr(self, name)
            ok = isinstance(v, int | float) and not isinstance(v, bool) and lo <= v <= hi
            if not ok:
                raise InvalidInputError(f"reach.{name}: a number in [{lo}, {hi}], got {v!r}")

        if not isinstance(self.place, bool):
            raise InvalidInputError(f"reach.place: true or false, got {self.place!r}")
        number("shift", 0.0, 10.0)
        number("yaw", 0.0, math.pi)
        number("margin", 0.0, 10.0)
        for name in ("tolerance", "near"):
            number(name, 1e-6, 10.0)
        if self.max_span is not None:
            number("max_span", 0.0)
        for name, lo in (("grid", 1), ("levels", 1), ("frames", 1)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= lo):
                raise InvalidInputError(f"reach.{name}: an integer ≥ {lo}, got {v!r}")
        if self.grid % 2 == 0:
            raise InvalidInputError(f"reach.grid: odd (the demo as it is on it), got {self.grid}")


# ---------------------------------------------------------------------------- the arms


@dataclass(frozen=True)
class Arm:
    """An arm's reach from its description: the wrist site is never farther than ``length``
    from ``shoulder``."""

    side: str
    shoulder: np.ndarray
    """``(3,)`` metres, world frame: on the axis of the arm's first joint (it does not move
    with the arm)."""
    length: float
    """Metres: the distances between successive joint axes down to the wrist site, summed
    (a prismatic joint adds its travel)."""


_PROBE = 0.1
"""The joint step (radians or metres) by which :func:`arms` finds what a joint moves."""


def _moved_bodies(r: robot_mod.Robot, q0: np.ndarray, P0: np.ndarray, j: int):
    """The bodies joint ``j`` moves (indices), and every body's pose ``(B, 4, 4)`` after it
    moved by :data:`_PROBE` from ``q0``."""
    q = q0.copy()
    q[j] += _PROBE if q[j] + _PROBE <= r.limits[j, 1] else -_PROBE
    P = r.fk(q)
    return np.flatnonzero(np.abs(P - P0).max(axis=(1, 2)) > 1e-9), P


def arms(robot: robot_mod.Robot) -> tuple[Arm, ...]:
    """Each hand's :class:`Arm`, in ``robot.hands`` order, at the robot's neutral pose."""
    q0 = robot.neutral()
    P0 = robot.fk(q0)
    wrists = robot.wrist_poses(q0)[:, :3, 3]
    out = []
    for h, side in enumerate(robot.hands):
        chain = []
        for j in robot.arm_joints(side):
            moved, P = _moved_bodies(robot, q0, P0, int(j))
            if not len(moved):
                continue
            # The joint's own body: the first it moves (bodies come in tree order, parents
            # first), all of them by the same world motion D.
            root = moved.min()
            D = P[root] @ np.linalg.inv(P0[root])
            b = P0[root][:3, 3]
            R, moved_b = D[:3, :3], D[:3, :3] @ b + D[:3, 3]
            travel = 0.0
            if np.linalg.norm(R - np.eye(3)) < 1e-9:  # prismatic: its travel adds to the length
                lo, hi = robot.limits[j]
                per_unit = np.linalg.norm(moved_b - b) / _PROBE
                travel, point = per_unit * max(hi - q0[j], q0[j] - lo), b
            else:
                # The axis point nearest the body's origin: (R - I) y = -(D b - b), least norm.
                y = np.linalg.lstsq(R - np.eye(3), -(moved_b - b), rcond=1e-9)[0]
                point = b + y
            chain.append((len(moved), point, travel))
        if not chain:
            raise InvalidInputError(f"robot: the {side} wrist moves with no joint")
        chain.sort(key=lambda c: -c[0])  # proximal joints move more bodies
        pts = np.array([c[1] for c in chain] + [wrists[h]])
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        out.append(Arm(side, pts[0], length + float(sum(c[2] for c in chain))))
    return tuple(out)


def trunk_footprint(robot: robot_mod.Robot) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` each ``(2,)`` metres: the x-y box around the primitives of the bodies no
    joint moves (the pelvis and torso of the G1), at the neutral pose."""
    q0 = robot.neutral()
    P0 = robot.fk(q0)
    moved = set()
    for j in range(robot.dof):
        moved |= set(_moved_bodies(robot, q0, P0, j)[0].tolist())
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for g in robot.geoms():
        if g.body in moved:
            continue
        T = P0[g.body] @ g.pose
        if g.kind == "box":
            ext = np.abs(T[:2, :3]) @ g.size
        elif g.kind == "sphere":
            ext = np.full(2, g.size[0])
        else:  # capsule / cylinder along the geom's z
            ext = g.size[0] + np.abs(T[:2, 2]) * g.size[1]
        lo, hi = np.minimum(lo, T[:2, 3] - ext), np.maximum(hi, T[:2, 3] + ext)
    return lo, hi


def beyond(positions, arms_: tuple[Arm, ...]) -> np.ndarray:
    """``(..., H)`` metres by which wrist positions ``(..., H, 3)`` lie beyond their arms'
    reach (0 within it): a lower bound on how far the wrist misses."""
    p = np.asarray(positions, np.float64)
    shoulder = np.array([a.shoulder for a in arms_])
    length = np.array([a.length for a in arms_])
    return np.maximum(np.linalg.norm(p - shoulder, axis=-1) - length, 0.0)


# ---------------------------------------------------------------------------- the test


@dataclass
class Reach:
    """Which wrist targets the arms reach; frames ``T``, hands ``H`` in the robot's order."""

    miss: np.ndarray
    """``(T, H)`` metres: how far the wrist stays from its target (0 for an unused hand)."""
    reached: np.ndarray
    """``(T, H)`` bool: ``miss <= tolerance`` (always for an unused hand)."""
    used: np.ndarray
    """``(H,)`` bool: the hands the test applies to."""
    q: np.ndarray | None = None
    """``(T, dof)`` the IK's joints (None for positions, tested by the bound alone)."""


def reach(
    targets,
    robot: str | robot_mod.Robot = robot_mod.DEFAULT_ROBOT,
    *,
    used=None,
    tolerance: float = 0.03,
    trajectory: bool = True,
    q_init=None,
    max_iterations: int = 200,
    restarts: int = 8,
) -> Reach:
    """Which of ``targets`` the robot's wrists reach, and by how much the others miss.

    Args:
        targets: ``(T, H, 4, 4)`` wrist poses (world frame, hands in ``robot.hands`` order),
            tested by the robot's IK (position and orientation; the miss is the residual
            position error, at least the kinematic bound); or ``(T, H, 3)`` wrist positions,
            tested by the kinematic bound of :func:`arms` alone (a necessary condition).
        used: ``(H,)`` bool, the hands to test (default all); the others are reached.
        tolerance: metres.
        trajectory: the targets are consecutive frames: the first is solved with restarts,
            each next one from the last (as retargeting does), and a frame that still misses
            is solved again on its own with ``restarts``. Otherwise every frame is solved on
            its own from ``q_init`` (``(dof,)`` or ``(T, dof)``, default neutral) with
            ``max_iterations`` and ``restarts``.
    """
    r = robot if isinstance(robot, robot_mod.Robot) else robot_mod.load(robot)
    t = np.asarray(targets, dtype=np.float64)
    H = len(r.hands)
    if t.ndim not in (3, 4) or t.shape[1] != H or t.shape[2:] not in ((3,), (4, 4)) or not len(t):
        raise InvalidInputError(f"targets: (T, {H}, 4, 4) or (T, {H}, 3), got {t.shape}")
    used = np.ones(H, bool) if used is None else np.asarray(used, bool)
    if used.shape != (H,):
        raise InvalidInputError(f"used: ({H},) bool, got shape {used.shape}")
    if not np.isfinite(t[:, used]).all():
        raise InvalidInputError("targets: NaN or inf in a used hand's targets")
    if not (isinstance(tolerance, int | float) and tolerance > 0):
        raise InvalidInputError(f"tolerance: metres > 0, got {tolerance!r}")
    miss = beyond(t if t.ndim == 3 else t[..., :3, 3], arms(r)) * used
    q = None
    if t.ndim == 4:
        t = t.copy()
        t[:, ~used] = r.wrist_poses(r.neutral())[~used]
        if trajectory:
            first = r.ik(t[:1], q_init)
            res = r.ik(t, first.q[0], trajectory=True, restarts=0)
            q, err = res.q, res.pos_error
            # Another elbow branch may reach what the warm start did not; not worth trying
            # where the bound already says that nothing reaches.
            bad = np.flatnonzero(((err > tolerance) & used & (miss <= tolerance)).any(axis=1))
            if len(bad):
                again = r.ik(t[bad], q[bad], restarts=restarts, max_iterations=max_iterations)
                better = again.pos_error.max(axis=1) < err[bad].max(axis=1)
                q[bad[better]], err[bad[better]] = again.q[better], again.pos_error[better]
        else:
            res = r.ik(t, q_init, max_iterations=max_iterations, restarts=restarts)
            q, err = res.q, res.pos_error
        miss = np.maximum(miss, np.where(used, err, 0.0))
    return Reach(miss, (miss <= tolerance) | ~used, used, q)


# ---------------------------------------------------------------------------- what matters


def matters(
    hands, object_poses, vertices, faces, fps: float, *, near: float = 0.10,
    moved: float = 0.01, turned: float = 0.1, window: float = 0.2,
) -> np.ndarray:  # fmt: skip
    """``(T, H)`` bool: the frames that matter for each hand, those where it is within
    ``near`` metres of the object's surface or the object moves (by more than ``moved``
    metres or ``turned`` radians between ``window`` seconds before and after the frame, so
    that a tracker's jitter does not count). A hand's NaN frames are never near.

    Args:
        hands: ``(T, H, 21, 3)`` hand keypoints, world frame, NaN where not detected.
        object_poses: ``(T, 4, 4)`` object-to-world poses.
        vertices, faces: the object's mesh in its frame.
    """
    hands = np.asarray(hands, np.float64)
    P = np.asarray(object_poses, np.float64)
    n, H = hands.shape[:2]
    inv = np.linalg.inv(P)
    local = np.einsum("tij,thkj->thki", inv[:, :3, :3], hands) + inv[:, None, None, :3, 3]
    ok = np.isfinite(local).all(axis=(2, 3))
    close = np.zeros((n, H), bool)
    if ok.any():
        d = geom.closest_points_on_mesh(local[ok].reshape(-1, 3), vertices, faces).distance
        close[ok] = d.reshape(-1, hands.shape[2]).min(axis=1) <= near
    w = max(1, round(window * fps))
    a, b = np.clip(np.arange(n) - w, 0, n - 1), np.clip(np.arange(n) + w, 0, n - 1)
    shift = np.linalg.norm(P[b, :3, 3] - P[a, :3, 3], axis=-1)
    rel = np.einsum("tji,tjk->tik", P[a, :3, :3], P[b, :3, :3])
    angle = _rotations.angle(rel)
    moving = (shift > moved) | (angle > turned)
    return close | moving[:, None]


def out_of_reach_spans(miss, out) -> list[tuple[int, int, int, float]]:
    """``(hand, first frame, last frame, largest miss)`` of each run of consecutive frames
    where ``out (T, H)`` holds (frames inclusive; ``miss (T, H)`` metres)."""
    miss, out_ = np.asarray(miss), np.asarray(out, bool)
    out = []
    for h in range(miss.shape[1]):
        on = np.r_[False, out_[:, h], False].astype(np.int8)
        starts, stops = np.flatnonzero(np.diff(on) == 1), np.flatnonzero(np.diff(on) == -1)
        for s, e in zip(starts, stops, strict=True):
            out.append((h, int(s), int(e - 1), float(miss[s:e, h].max())))
    return out


def refuse(miss, relevant, fps: float, sides, config: ReachConfig, where: str = "",
           note: str = "", times=None) -> None:  # fmt: skip
    """Raises :class:`~dexman.errors.OutOfReachError` when a wrist misses by more than
    ``config.tolerance`` over frames where ``relevant (T, H)`` holds for longer than
    ``config.max_span`` seconds; the message names each such wrist's longest span ("the right
    wrist is 0.31 m out of reach from 2.10 s to 3.40 s": the largest miss in the span, and
    the times of its first and last frames from the start of the track). ``where`` starts
    the message (the demo's path) and ``note`` ends it (how the demo was placed); with
    ``times (T,)``, the seconds of the original recording at each frame of a track cut from
    it, the span is also named in those."""
    if config.max_span is None:
        return
    miss = np.asarray(miss)
    out = (miss > config.tolerance) & np.asarray(relevant, bool)
    long = [s for s in out_of_reach_spans(miss, out) if (s[2] - s[1] + 1) / fps > config.max_span]
    if not long:
        return
    phrases = []
    for h in sorted({s[0] for s in long}):
        _, a, b, m = max((s for s in long if s[0] == h), key=lambda s: (s[2] - s[1], s[3]))
        source = "" if times is None else f" ({times[a]:.2f}–{times[b]:.2f} s of the recording)"
        phrases.append(f"the {sides[h]} wrist is {m:.2f} m out of reach "
                       f"from {a / fps:.2f} s to {b / fps:.2f} s{source}")  # fmt: skip
    more = f"; {len(long)} such spans in all" if len(long) > len(phrases) else ""
    raise OutOfReachError(
        f"{where}{'; '.join(phrases)} (longer than reach.max_span = {config.max_span:g} s of "
        f"a wrist more than reach.tolerance = {config.tolerance:g} m from its target while "
        f"the hand is near the object or the object moves{more}{note})"
    )


# ---------------------------------------------------------------------------- placement


def yaw_shift(pivot, dx: float, dy: float, yaw: float) -> np.ndarray:
    """``(4, 4)``: a turn by ``yaw`` radians about the vertical through ``pivot (3,)``, then a
    shift by ``(dx, dy)`` metres."""
    c, s = math.cos(yaw), math.sin(yaw)
    M = np.eye(4)
    M[:2, :2] = [[c, -s], [s, c]]
    p = np.asarray(pivot, np.float64)
    M[:3, 3] = p - M[:3, :3] @ p + [dx, dy, 0.0]
    return M


class DemoReach:
    """One demo's wrist targets and the frames that matter, to test its reach and place it.

    Args:
        hands: ``(T, 2, 21, 3)`` human keypoints, world frame, NaN where not detected.
        object_poses, vertices, faces, fps: the object's motion and mesh (for :func:`matters`).
        robot: the robot to reach with (both hands).
    """

    def __init__(self, hands, object_poses, vertices, faces, fps: float,
                 robot: str | robot_mod.Robot, config: ReachConfig) -> None:  # fmt: skip
        self.robot = robot if isinstance(robot, robot_mod.Robot) else robot_mod.load(robot)
        self.config, self.fps = config, float(fps)
        self.targets, _, detected = retarget_mod.wrist_targets(hands, self.robot)
        self.used = detected.any(axis=0)
        near = matters(hands, object_poses, vertices, faces, fps, near=config.near)
        self.matters = near & self.used
        self.weights = np.where(self.matters, 1.0, IDLE_WEIGHT) * self.used

    def reach(self, M=None) -> Reach:
        """The full test (:func:`reach`, trajectory mode) of the demo moved by ``M (4, 4)``."""
        t = self.targets if M is None else np.asarray(M) @ self.targets
        return reach(t, self.robot, used=self.used, tolerance=self.config.tolerance)

    def score(self, reached) -> float:
        """The weighted fraction of the used hands' frames reached (frames that matter weigh
        1, the others :data:`IDLE_WEIGHT`)."""
        total = self.weights.sum()
        return float((self.weights * reached).sum() / total) if total > 0 else 1.0

    def refuse(self, result: Reach, where: str = "", note: str = "", times=None) -> None:
        """:func:`refuse` over the frames that matter."""
        refuse(result.miss, self.matters, self.fps, self.robot.hands, self.config, where, note,
               times)  # fmt: skip

    def search(self, pivot, footprint, allowed, q_ref=None) -> tuple[float, float, float]:
        """``(dx, dy, yaw)`` of :func:`yaw_shift` about ``pivot`` that reaches the most of
        the demo on a coarse-to-fine grid (:class:`ReachConfig`), among the motions that
        keep ``allowed(footprint moved)`` true (``footprint (N, 2)``, x-y points relative to
        the pivot). Each candidate is scored by :meth:`score` on up to ``config.frames``
        frames, solved on their own from ``q_ref (T, dof)`` (default neutral); ties go to the
        smaller motion. Deterministic."""
        cfg, r = self.config, self.robot
        idx, mult = self._sample()
        w = self.weights[idx] * mult[:, None]
        T = self.targets[idx]
        q0 = np.tile(r.neutral(), (len(idx), 1)) if q_ref is None else q_ref[idx]
        bound_arms = arms(r)
        step = np.array([cfg.shift, cfg.shift, cfg.yaw]) / max((cfg.grid - 1) // 2, 1)
        best, best_key, seen = (0.0, 0.0, 0.0), None, set()
        centre, count = np.zeros(3), cfg.grid
        for _ in range(cfg.levels):
            cands = [c for c in _grid(centre, step, count, cfg) if c not in seen]
            seen.update(cands)
            cands = [c for c in cands if c == (0.0, 0.0, 0.0) or
                     allowed(_turn(footprint, c[2]) + np.asarray(pivot)[:2] + c[:2])]  # fmt: skip
            for c, key in zip(cands, self._keys(cands, pivot, T, w, q0, bound_arms), strict=True):
                if best_key is None or key > best_key:
                    best, best_key = c, key
            centre, step, count = np.array(best), step / 2, 3
        return best

    def _sample(self) -> tuple[np.ndarray, np.ndarray]:
        """Frames to score on (most from those that matter) and each one's multiplicity."""
        n, k = len(self.targets), self.config.frames
        if n <= k:
            return np.arange(n), np.ones(n)
        m = self.matters.any(axis=1)
        groups = [np.flatnonzero(m), np.flatnonzero(~m)]
        k_other = min(len(groups[1]), max(k - len(groups[0]), k // 4))
        idx, mult = [], []
        for g, kk in zip(groups, (k - k_other, k_other), strict=True):
            kk = min(kk, len(g))
            if kk:
                idx.append(g[np.round(np.linspace(0, len(g) - 1, kk)).astype(int)])
                mult.append(np.full(kk, len(g) / kk))
        return np.concatenate(idx), np.concatenate(mult)

    def _keys(self, cands, pivot, T, w, q0, bound_arms) -> list[tuple]:
        """Per candidate ``(score, -mean excess miss, -motion)``: larger is better."""
        if not cands:
            return []
        r, cfg = self.robot, self.config
        M = np.stack([yaw_shift(pivot, *c) for c in cands])  # (K, 4, 4)
        t = np.einsum("kij,nhjl->knhil", M, T)  # (K, N, H, 4, 4)
        K, N, H = t.shape[:3]
        bound = beyond(t[..., :3, 3], bound_arms)
        # A target beyond the bound misses for sure: no IK for it (the neutral wrist instead).
        far = (bound > cfg.tolerance) | ~self.used
        t[far] = r.wrist_poses(r.neutral())[np.nonzero(far)[2]]
        res = r.ik(t.reshape(K * N, H, 4, 4), np.tile(q0, (K, 1)), max_iterations=30, restarts=0)
        miss = np.maximum(bound, res.pos_error.reshape(K, N, H)) * self.used
        ok = miss <= cfg.tolerance
        score = (ok * w).sum(axis=(1, 2)) / max(w.sum(), 1e-12)
        excess = (np.maximum(miss - cfg.tolerance, 0) * w).sum(axis=(1, 2)) / max(w.sum(), 1e-12)
        scale = np.array([max(cfg.shift, 1e-9), max(cfg.shift, 1e-9), max(cfg.yaw, 1e-9)])
        motion = [float(np.abs(np.asarray(c) / scale).sum()) for c in cands]
        return [(round(float(s), 9), -round(float(e), 6), -m)
                for s, e, m in zip(score, excess, motion, strict=True)]  # fmt: skip


def _grid(centre: np.ndarray, step: np.ndarray, count: int, cfg: ReachConfig) -> list[tuple]:
    """``count`` points per axis of ``(dx, dy, yaw)`` around ``centre``, ``step`` apart,
    inside the search ranges, each rounded so that the same point compares equal."""
    half = (count - 1) // 2
    axes = [c + s * np.arange(-half, half + 1) if s > 0 else np.array([c])
            for c, s in zip(centre, step, strict=True)]  # fmt: skip
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    lim = np.array([cfg.shift, cfg.shift, cfg.yaw]) + 1e-9
    return [tuple(float(v) + 0.0 for v in np.round(p, 9)) for p in pts if (np.abs(p) <= lim).all()]


def _turn(xy: np.ndarray, yaw: float) -> np.ndarray:
    """Points ``(N, 2)`` turned by ``yaw`` radians about the origin."""
    c, s = math.cos(yaw), math.sin(yaw)
    return xy @ np.array([[c, s], [-s, c]])
