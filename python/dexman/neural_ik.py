"""Neural finger IK (DexMan §3.3): a 5-layer MLP per hand from the five fingertip positions in
the wrist frame to the hand's finger joints, trained by supervised learning on forward
kinematics samples of the robot hand within its joint limits.

Coupled joints: J1 and J2 of the index, middle, ring and little fingers share one tendon on the
real Shadow hand; samples draw them equal and the network predicts one value for both, so the
hand has 18 independent finger values (22 joints).

A fingertip in the wrist frame moves with its own finger's joints only, so the network's
weights are block-diagonal, one block per finger (:func:`_net`): five small problems (3
coordinates to 3-5 values) instead of one of 15 to 18, which reach the same fingertip error
with a tenth of the samples and training. ``per_finger=False`` gives the dense network.

Training is deterministic for a seed on a given machine and thread count, and is cached:
:meth:`NeuralIK.load_or_train` keeps
the weights under ``$DEXMAN_CACHE_DIR`` (default ``~/.cache/dexman``) keyed by the robot
description, the hand and the configuration, so it runs once per machine.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dexman._cache import cache_dir
from dexman._threads import torch_threads
from dexman.errors import InvalidInputError
from dexman.robot import KEYPOINTS, Robot

__all__ = ["NeuralIK", "NeuralIKConfig", "cache_dir"]

TIPS = slice(0, 5)  # the fingertips among robot.KEYPOINTS
assert KEYPOINTS[TIPS] == ("thumb_tip", "index_tip", "middle_tip", "ring_tip", "little_tip")


@dataclass(frozen=True)
class NeuralIKConfig:
    """Network and training settings (the paper fixes the depth: five linear layers)."""

    hidden: tuple[int, ...] = (256, 256, 256, 256)
    """Hidden widths (of the whole network; each finger's block gets a quarter)."""
    samples: int = 100_000
    """FK samples drawn uniformly within the joint limits (10% held out)."""
    epochs: int = 10
    batch_size: int = 1024
    lr: float = 3e-3
    seed: int = 0
    threads: int = 2
    """torch threads while training (fixed, so that training is reproducible)."""
    per_finger: bool = True
    """Block-diagonal weights, one block per finger (see :func:`_net`)."""

    def __post_init__(self) -> None:
        if len(self.hidden) != 4 or any(int(h) <= 0 for h in self.hidden):
            raise InvalidInputError(
                f"hidden: expected 4 positive layer widths (5 linear layers), got {self.hidden}"
            )
        for name in ("samples", "epochs", "batch_size", "threads"):
            if int(getattr(self, name)) <= 0:
                raise InvalidInputError(f"{name}: must be positive, got {getattr(self, name)}")
        if self.samples < 1000:
            raise InvalidInputError(f"samples: at least 1000 are needed, got {self.samples}")
        if not self.lr > 0:
            raise InvalidInputError(f"lr: must be positive, got {self.lr}")


@dataclass
class _Layout:
    """How the network's outputs map onto the hand's finger joints."""

    joints: np.ndarray  # (22,) indices into q
    free: np.ndarray  # (F,) positions within `joints` that the network predicts
    tied: list[tuple[int, int]] = field(default_factory=list)  # (J1 position, J2 position)

    @classmethod
    def of(cls, robot: Robot, side: str) -> _Layout:
        joints = robot.finger_joints(side)
        names = [robot.joint_names[j] for j in joints]
        pos = {n: i for i, n in enumerate(names)}
        tied = []
        for i, n in enumerate(names):
            # <p>_FFJ1 follows <p>_FFJ2 (and so on); the thumb's joints are all free.
            if n.endswith("J1") and n[:-1] + "2" in pos and n[-4:-2] in ("FF", "MF", "RF", "LF"):
                tied.append((i, pos[n[:-1] + "2"]))
        follower = {i for i, _ in tied}
        free = np.array([i for i in range(len(names)) if i not in follower], dtype=np.int64)
        return cls(joints, free, tied)

    def expand(self, free_values: np.ndarray) -> np.ndarray:
        """(N, F) network outputs → (N, 22) joint values."""
        out = np.empty((len(free_values), len(self.joints)))
        out[:, self.free] = free_values
        for j1, j2 in self.tied:
            out[:, j1] = out[:, j2]
        return out


class NeuralIK:
    """The trained network of one hand (``side`` ``"left"`` or ``"right"``).

    Call it with fingertip positions ``(N, 5, 3)`` in the robot's wrist frame (metres, thumb to
    little finger) to get the hand's finger joints ``(N, 22)`` in ``robot.finger_joints(side)``
    order, clipped to the limits.
    """

    def __init__(self, robot: Robot, side: str, net, stats: dict, config: NeuralIKConfig,
                 report: dict) -> None:  # fmt: skip
        self.robot = robot
        self.side = side
        self.net = net
        self.stats = stats
        self.config = config
        self.report = report
        """Held-out fingertip error after FK: ``tip_error_mm_mean``, ``tip_error_mm_p95``,
        plus ``train_seconds``."""
        self.layout = _Layout.of(robot, side)
        self.joints = self.layout.joints
        self._limits = robot.limits[self.joints]

    # ------------------------------------------------------------------ data

    @staticmethod
    def tips_in_wrist(robot: Robot, side: str, q: np.ndarray) -> np.ndarray:
        """Fingertip positions ``(N, 5, 3)`` of the ``side`` hand in its wrist frame."""
        h = robot.hands.index(side)
        tips = robot.keypoints(q).positions[:, h, TIPS]
        W = robot.wrist_poses(q)[:, h]
        return np.einsum("nji,nkj->nki", W[:, :3, :3], tips - W[:, None, :3, 3])

    @staticmethod
    def _samples(robot: Robot, side: str, n: int, rng: np.random.Generator):
        layout = _Layout.of(robot, side)
        lim = robot.limits[layout.joints]
        free = rng.uniform(lim[layout.free, 0], lim[layout.free, 1], size=(n, len(layout.free)))
        fingers = layout.expand(free)
        q = np.tile(robot.neutral(), (n, 1))
        q[:, layout.joints] = fingers
        return NeuralIK.tips_in_wrist(robot, side, q), free, q

    # ------------------------------------------------------------------ training

    @classmethod
    def train(cls, robot: Robot, side: str, config: NeuralIKConfig | None = None,
              log=None) -> NeuralIK:  # fmt: skip
        """Trains the network of one hand from scratch (see the module docstring)."""
        import torch

        config = config or NeuralIKConfig()
        robot._hand(side)  # validates the side
        t0 = time.perf_counter()
        with torch_threads(config.threads):
            torch.manual_seed(config.seed)
            rng = np.random.default_rng(config.seed)
            x, y, _ = cls._samples(robot, side, config.samples, rng)
            x = x.reshape(len(x), -1)
            n_val = config.samples // 10
            stats = {
                "x_mean": x[n_val:].mean(0),
                "x_std": x[n_val:].std(0) + 1e-6,
                "y_mean": y[n_val:].mean(0),
                "y_std": y[n_val:].std(0) + 1e-6,
            }
            xt = torch.tensor((x - stats["x_mean"]) / stats["x_std"], dtype=torch.float32)
            yt = torch.tensor((y - stats["y_mean"]) / stats["y_std"], dtype=torch.float32)
            net = _net(robot, side, config)
            opt = torch.optim.Adam(net.parameters(), lr=config.lr)
            steps = config.epochs * ((len(xt) - n_val + config.batch_size - 1) // config.batch_size)
            sched = torch.optim.lr_scheduler.OneCycleLR(opt, config.lr, total_steps=steps)
            gen = torch.Generator().manual_seed(config.seed)
            train_x, train_y = xt[n_val:], yt[n_val:]
            for epoch in range(config.epochs):
                perm = torch.randperm(len(train_x), generator=gen)
                total = 0.0
                for b in range(0, len(perm), config.batch_size):
                    idx = perm[b : b + config.batch_size]
                    loss = torch.nn.functional.mse_loss(net(train_x[idx]), train_y[idx])
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    sched.step()
                    total += loss.item() * len(idx)
                if log is not None:
                    log(f"neural IK {side} epoch {epoch + 1}/{config.epochs} "
                        f"loss {total / len(train_x):.4f}")  # fmt: skip
            net.eval()
        model = cls(robot, side, net, stats, config, {})
        err = model.tip_error(x[:n_val].reshape(-1, 5, 3))
        model.report = {
            "tip_error_mm_mean": float(err.mean() * 1e3),
            "tip_error_mm_p95": float(np.percentile(err, 95) * 1e3),
            "train_seconds": time.perf_counter() - t0,
            "held_out_samples": n_val,
        }
        return model

    # ------------------------------------------------------------------ use

    def __call__(self, tips: np.ndarray) -> np.ndarray:
        import torch

        t = np.asarray(tips, dtype=np.float64)
        if t.ndim != 3 or t.shape[1:] != (5, 3):
            raise InvalidInputError(f"tips: expected shape (N, 5, 3), got {np.shape(tips)}")
        if not np.isfinite(t).all():
            raise InvalidInputError("tips: contains NaN or inf")
        x = (t.reshape(len(t), -1) - self.stats["x_mean"]) / self.stats["x_std"]
        with torch.no_grad():
            y = self.net(torch.tensor(x, dtype=torch.float32)).double().numpy()
        free = y * self.stats["y_std"] + self.stats["y_mean"]
        return np.clip(self.layout.expand(free), self._limits[:, 0], self._limits[:, 1])

    def tip_error(self, tips: np.ndarray) -> np.ndarray:
        """Distance ``(N, 5)`` (metres) between ``tips`` (wrist frame) and the fingertips the
        predicted joints reach by FK."""
        q = np.tile(self.robot.neutral(), (len(tips), 1))
        q[:, self.joints] = self(tips)
        return np.linalg.norm(self.tips_in_wrist(self.robot, self.side, q) - tips, axis=-1)

    # ------------------------------------------------------------------ persistence

    def save(self, path: str | os.PathLike) -> None:
        """Writes the weights and metadata to ``path`` (a torch file), atomically."""
        import torch

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        torch.save(
            {
                "state_dict": self.net.state_dict(),
                "stats": {k: v.tolist() for k, v in self.stats.items()},
                "config": asdict(self.config),
                "report": self.report,
                "side": self.side,
                "joint_names": [self.robot.joint_names[j] for j in self.joints],
            },
            tmp,
        )
        os.replace(tmp, path)

    @classmethod
    def load(cls, robot: Robot, path: str | os.PathLike) -> NeuralIK:
        import torch

        blob = torch.load(Path(path), map_location="cpu", weights_only=True)
        saved = {"per_finger": False, **blob["config"]}  # saved before per_finger existed
        config = NeuralIKConfig(**{**saved, "hidden": tuple(saved["hidden"])})
        side = blob["side"]
        names = [robot.joint_names[j] for j in robot.finger_joints(side)]
        if names != blob["joint_names"]:
            raise InvalidInputError(f"{path}: trained for other finger joints than this robot's")
        stats = {k: np.asarray(v) for k, v in blob["stats"].items()}
        net = _net(robot, side, config)
        net.load_state_dict(blob["state_dict"])
        net.eval()
        return cls(robot, side, net, stats, config, blob["report"])

    @classmethod
    def load_or_train(cls, robot: Robot, side: str, config: NeuralIKConfig | None = None,
                      log=None) -> NeuralIK:  # fmt: skip
        """The cached network for this robot description, hand and config, trained (and
        cached) if there is none yet."""
        config = config or NeuralIKConfig()
        desc = Path(robot.mjcf_path).read_bytes() if robot.mjcf_path else robot.name.encode()
        key = hashlib.sha256(
            desc + side.encode() + json.dumps(asdict(config), sort_keys=True).encode()
        ).hexdigest()[:16]
        path = cache_dir() / "neural_ik" / f"{robot.name}-{side}-{key}.pt"
        if path.is_file():
            try:
                return cls.load(robot, path)
            except Exception as exc:  # a truncated or stale cache entry: train again
                if log is not None:
                    log(f"neural IK cache {path} unreadable ({exc}); retraining")
        model = cls.train(robot, side, config, log=log)
        model.save(path)
        return model


FINGERS = ("TH", "FF", "MF", "RF", "LF")
"""The Shadow hand's fingers, in the fingertips' order (thumb to little finger)."""


def _finger_blocks(robot: Robot, side: str) -> list[list[int]] | None:
    """Per fingertip (thumb to little), the network outputs (free finger values) that move
    it; None when the joint names do not say (a hand other than the Shadow hand's)."""
    layout = _Layout.of(robot, side)
    names = [robot.joint_names[layout.joints[i]] for i in layout.free]
    blocks = [[k for k, n in enumerate(names) if f"_{f}J" in n] for f in FINGERS]
    if sorted(k for b in blocks for k in b) != list(range(len(names))) or not all(blocks):
        return None
    return blocks


def _net(robot: Robot, side: str, config: NeuralIKConfig):
    """The network: five linear layers from the 15 fingertip coordinates to the hand's free
    finger values. With ``config.per_finger`` (and a hand whose joints say which finger they
    move) its weights are block-diagonal, one block per finger: a fingertip in the wrist frame
    depends only on its own finger's joints, so each block maps 3 coordinates to that finger's
    values, with ``hidden / 4`` units."""
    n_out = len(_Layout.of(robot, side).free)
    blocks = _finger_blocks(robot, side) if config.per_finger else None
    if blocks is None:
        return _mlp(15, config.hidden, n_out)
    return _block_mlp(blocks, tuple(max(8, h // 4) for h in config.hidden))


def _mlp(n_in: int, hidden: tuple[int, ...], n_out: int):
    import torch

    layers: list = []
    width = n_in
    for h in hidden:
        layers += [torch.nn.Linear(width, h), torch.nn.ELU()]
        width = h
    layers.append(torch.nn.Linear(width, n_out))
    return torch.nn.Sequential(*layers)


@functools.cache
def _block_mlp_class():
    import torch

    class BlockMLP(torch.nn.Module):
        """Five linear layers with block-diagonal weights, as one batched matrix product per
        layer: fingertip ``f`` (inputs ``3f..3f+2``) to the outputs ``blocks[f]``."""

        def __init__(self, blocks: list[list[int]], hidden: tuple[int, ...]) -> None:
            super().__init__()
            F, k = len(blocks), max(len(b) for b in blocks)
            widths = [3, *hidden, k]
            self.weights = torch.nn.ParameterList()
            self.biases = torch.nn.ParameterList()
            for n_in, n_out in itertools.pairwise(widths):
                bound = 1.0 / np.sqrt(n_in)  # as torch.nn.Linear initialises
                self.weights.append(
                    torch.nn.Parameter(torch.empty(F, n_in, n_out).uniform_(-bound, bound))
                )
                self.biases.append(
                    torch.nn.Parameter(torch.empty(F, 1, n_out).uniform_(-bound, bound))
                )
            # Output k of the network is slot (f, j) of the padded last layer.
            slot = np.zeros(sum(len(b) for b in blocks), dtype=np.int64)
            for f, b in enumerate(blocks):
                for j, out in enumerate(b):
                    slot[out] = f * k + j
            self.register_buffer("slot", torch.tensor(slot), persistent=False)

        def forward(self, x):
            h = x.reshape(len(x), -1, 3).transpose(0, 1)  # (F, N, 3)
            last = len(self.weights) - 1
            for i, (W, b) in enumerate(zip(self.weights, self.biases, strict=True)):
                h = torch.baddbmm(b, h, W)
                if i < last:
                    h = torch.nn.functional.elu(h)
            return h.transpose(0, 1).reshape(len(x), -1)[:, self.slot]

    return BlockMLP


def _block_mlp(blocks, hidden):
    """A :class:`BlockMLP` (its class is made on first use: torch is imported lazily)."""
    return _block_mlp_class()(blocks, hidden)
