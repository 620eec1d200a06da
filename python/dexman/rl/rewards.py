"""Reward terms (DexMan §3.4, Tab. 7) as pure batched torch functions returning unscaled terms;
the weights live in :class:`RewardConfig`, the sub-terms' in one table (:attr:`RewardConfig.scales`,
applied by :func:`scaled`, as mujoco_playground keeps its terms and scales), and the task sums
and logs them as ``reward/<term>``.

Shapes: ``N`` environments, ``H`` hands, ``K = 9`` keypoints per hand (``dexman.robot.KEYPOINTS``:
five fingertips, four MCP palm points), ``O`` objects. World (simulator) frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dexman.errors import InvalidInputError

CONTACT_TERMS = ("dexman", "none", "maniptrans", "dexmachina")


@dataclass(frozen=True)
class RewardConfig:
    """Reward weights (Tab. 7) and the ablation switches."""

    contact: str = "dexman"
    """``"dexman"`` (Eq. 1), ``"none"``, ``"maniptrans"`` (keypoints to the nearest object
    surface point) or ``"dexmachina"`` (keypoints to the prior's contact points fixed in the
    world at the reference object pose)."""
    task: bool = True
    """Include the object-following term (Eq. 2)."""
    imitation: bool = True
    w_tip: float = 0.5
    w_palm: float = 2.0
    gamma: float = 1.0
    lambda_c: float = 400.0
    depth_tip: float = 0.0
    depth_palm: float = 0.0
    """Measure the fingertip (``depth_tip``) and palm (``depth_palm``) keypoints this far (m)
    inside the hand, along their inward normals, in the contact terms; 0 measures at the
    keypoint sites. Eq. 1's directional factor ``1 + γ⟨n, d̂⟩`` is largest with a gap between
    keypoint and vertex, so measured at sites on the skin the term is largest for a hand just
    off its vertices, and measured at depth for one touching them (``docs/rl.md``)."""
    w_c1: float = 1.0
    w_c2: float = 1.0
    w_obj_pos: float = 5.0
    w_obj_rot: float = 1.0
    lambda_obj_pos: float = 80.0
    lambda_obj_rot: float = 3.0
    w_o1: float = 0.1
    w_o2: float = 4.0
    w_imit_pos: float = 0.5
    w_imit_rot: float = 0.5
    w_imit_jnt: float = 0.5
    lambda_imit_pos: float = 2.0
    lambda_imit_rot: float = 20.0
    lambda_imit_jnt: float = 20.0
    finger_term: str = "sum"
    """Eq. 3's finger term over the finger joints: ``"sum"`` as the paper writes it
    (``w^jnt Σ_jnt exp(-λ Δ_jnt)``, up to ``w^jnt`` per joint), or ``"mean"`` (up to
    ``w^jnt`` in all)."""
    lift_height: float = 0.01
    """An object is lifted when it is this far above its start height, metres."""
    lifted_with_reference: bool = True
    """The lift bonuses (``w_c2``, ``w_o2``) count only while the reference object is lifted
    too (:func:`lift_indicator`). Read literally (False), the paper's indicator pays for
    holding the object up where the reference sets it down: 2 cm above a target that rests on
    the table, the object term pays ``4.1 (5 e^-1.6 + 1) ≈ 8.2`` per step against 0.6 for the
    object put down exactly, and the contact term doubles."""

    def __post_init__(self) -> None:
        if self.finger_term not in ("sum", "mean"):
            raise InvalidInputError(f"finger_term: sum or mean, got {self.finger_term!r}")
        if self.contact not in CONTACT_TERMS:
            raise InvalidInputError(f"contact: one of {CONTACT_TERMS}, got {self.contact!r}")
        if not isinstance(self.lifted_with_reference, bool):
            raise InvalidInputError(
                f"lifted_with_reference: expected true or false, got {self.lifted_with_reference!r}"
            )
        for k, v in self.__dict__.items():
            if isinstance(v, float) and not (v >= 0 and v < float("inf")):
                raise InvalidInputError(f"{k}: must be finite and >= 0, got {v}")

    @property
    def scales(self) -> dict[str, float]:
        """The weights of the sub-terms, one table: ``"<term>.<sub-term>"`` → weight, for the
        unscaled sub-terms of :func:`object_terms` and :func:`imitation_terms`. (The contact
        term's per-keypoint weights ``w_tip``/``w_palm`` weigh inside its sum over keypoints,
        :meth:`keypoint_weights`, and the lift factors ``w_c1 + w_c2 1_lifted`` and ``w_o1 +
        w_o2 1_lifted`` multiply whole terms; the task applies both.)"""
        return {
            "object.position": self.w_obj_pos,
            "object.rotation": self.w_obj_rot,
            "imitation.wrist_position": self.w_imit_pos,
            "imitation.wrist_rotation": self.w_imit_rot,
            "imitation.fingers": self.w_imit_jnt,
        }

    def keypoint_weights(self, device=None) -> torch.Tensor:
        """``(9,)`` ``w_c^j``: fingertips then palm keypoints."""
        return _per_keypoint(self.w_tip, self.w_palm, device=device)

    def contact_points(self, kp: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        """Where the contact terms measure the keypoints ``kp (N, H, 9, 3)`` with outward
        normals ``normals (N, H, 9, 3)``: ``depth_tip`` / ``depth_palm`` m inside the hand."""
        depth = _per_keypoint(self.depth_tip, self.depth_palm, dtype=kp.dtype, device=kp.device)
        return kp - depth[:, None] * normals


def _per_keypoint(tip: float, palm: float, **kw) -> torch.Tensor:
    """``(9,)``: ``tip`` for the five fingertips, then ``palm`` for the four MCP keypoints."""
    return torch.tensor([tip] * 5 + [palm] * 4, **kw)


def lifted(obj_pos: torch.Tensor, start_z: torch.Tensor, height: float) -> torch.Tensor:
    """``(N, O)`` float indicator: object ``o`` is ``height`` above its start."""
    return (obj_pos[..., 2] > start_z + height).float()


def lift_indicator(
    obj_pos: torch.Tensor,
    start_z: torch.Tensor,
    target_pos: torch.Tensor,
    target_start_z: torch.Tensor,
    cfg: RewardConfig,
) -> torch.Tensor:
    """``(N, O)`` float ``1^o_lifted`` of Eqs. 1–2: the object (``obj_pos (N, O, 3)``, start
    heights ``start_z (N, O)``) is ``cfg.lift_height`` above its start, and, with
    ``cfg.lifted_with_reference``, so is the reference object (``target_pos (N, O, 3)``,
    ``target_start_z (O,)`` or ``(N, O)``)."""
    lift = lifted(obj_pos, start_z, cfg.lift_height)
    if cfg.lifted_with_reference:
        lift = lift * lifted(target_pos, target_start_z, cfg.lift_height)
    return lift


def contact_attraction(
    kp: torch.Tensor,
    normals: torch.Tensor,
    vertices: torch.Tensor,
    prior: torch.Tensor,
    weights: torch.Tensor,
    gamma: float,
    lam: float,
) -> torch.Tensor:
    """Eq. 1 without the lift factor, per object: ``(N, O)``.

    Args:
        kp, normals: ``(N, H, K, 3)`` robot keypoints and outward normals.
        vertices: ``(N, H, K, O, 3)`` the prior's object vertices, world frame (moved with the
            current object pose).
        prior: ``(N, H, K, O)`` bool, the pair is in ``P(t)``.
        weights: ``(K,)`` ``w_c^j``.
    """
    d = vertices - kp[..., None, :]
    dist2 = (d * d).sum(-1)
    dhat = d / dist2.clamp_min(1e-12).sqrt()[..., None]
    align = (normals[..., None, :] * dhat).sum(-1)
    term = weights[None, None, :, None] * (1 + gamma * align) * torch.exp(-lam * dist2)
    return (term * prior).sum(dim=(1, 2))


def nearest_surface(
    kp: torch.Tensor, surface: torch.Tensor, weights: torch.Tensor, lam: float
) -> torch.Tensor:
    """ManipTrans-style proximity ``(N, O)``: each keypoint to the nearest of ``surface
    (N, O, S, 3)`` points (world frame), ``Σ_j w_j exp(−λ d²)``."""
    N, H, K, _ = kp.shape
    flat = kp.reshape(N, 1, H * K, 3)
    d2 = torch.cdist(flat, surface).square().min(dim=-1).values  # (N, O, H*K)
    w = weights.repeat(H)
    return (w * torch.exp(-lam * d2)).sum(-1)


def object_terms(
    pos_err: torch.Tensor, rot_err: torch.Tensor, cfg: RewardConfig
) -> dict[str, torch.Tensor]:
    """Eq. 2's unscaled sub-terms, ``(N, O)`` each, from position (m) and rotation (rad)
    errors: ``position`` ``exp(−λ_pos e_pos)`` and ``rotation`` ``exp(−λ_rot e_rot)``."""
    return {
        "position": torch.exp(-cfg.lambda_obj_pos * pos_err),
        "rotation": torch.exp(-cfg.lambda_obj_rot * rot_err),
    }


def imitation_terms(
    wrist_pos_err: torch.Tensor,
    wrist_rot_err: torch.Tensor,
    joint_err: torch.Tensor,
    cfg: RewardConfig,
) -> dict[str, torch.Tensor]:
    """Eq. 3's unscaled sub-terms, ``(N,)`` each (with the rotation error in the rotation
    term, the paper's typo fixed): ``wrist_position`` and ``wrist_rotation`` averaged over the
    hands, ``fingers`` summed over the finger joints (averaged with ``cfg.finger_term ==
    "mean"``).

    Args:
        wrist_pos_err, wrist_rot_err: ``(N, H)`` metres and radians.
        joint_err: ``(N, J)`` absolute finger-joint errors, radians.
    """
    return {
        "wrist_position": torch.exp(-cfg.lambda_imit_pos * wrist_pos_err).mean(-1),
        "wrist_rotation": torch.exp(-cfg.lambda_imit_rot * wrist_rot_err).mean(-1),
        "fingers": _reduce(torch.exp(-cfg.lambda_imit_jnt * joint_err), cfg.finger_term),
    }


def scaled(term: str, parts: dict[str, torch.Tensor], cfg: RewardConfig) -> torch.Tensor:
    """``Σ_k scales["<term>.<k>"] · parts[k]``: a term from its unscaled sub-terms."""
    scales = cfg.scales
    return sum(scales[f"{term}.{k}"] * v for k, v in parts.items())


def _reduce(x: torch.Tensor, how: str) -> torch.Tensor:
    return x.sum(-1) if how == "sum" else x.mean(-1)


def rotation_error(Ra: torch.Tensor, Rb: torch.Tensor) -> torch.Tensor:
    """Angle (rad) of ``Ra Rbᵀ`` for ``(..., 3, 3)`` rotations."""
    tr = (Ra * Rb).sum(dim=(-1, -2))
    return torch.arccos(((tr - 1) / 2).clamp(-1.0, 1.0))
