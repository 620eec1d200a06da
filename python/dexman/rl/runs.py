"""Training and evaluating a residual policy on a :class:`~dexman.rl.task.TaskData`.

A run directory holds ``config.json``, the task (``reference/``, ``scene/``, ``task.npz``),
``checkpoint.pt`` (written atomically every ``checkpoint_every`` updates and at the stop; it
holds the budget's state and its best policy too), ``log.jsonl`` (one line per update: rewards
per term, losses, success rate, env-steps/s, time shares, ``eval/*`` where the budget
evaluated), ``budget.json`` (why and where training stopped, every evaluation: see
:class:`BudgetConfig`), the same scalars as TensorBoard event files in ``tensorboard/``
(``tensorboard --logdir RUN``) and ``curve.png``, one panel per quantity. Training resumes from
the checkpoint when there is one, exactly: the checkpoint holds the simulator's worlds, the
task's episodes and the random states too, so a run stopped anywhere and resumed ends with the
same policy, log and evaluations as one never stopped (the updates after the checkpoint are
done again; the log keeps each update once and TensorBoard purges the steps done again).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from dexman import sim
from dexman._artifacts import atomic_write
from dexman._config import build
from dexman.errors import InvalidInputError
from dexman.retarget import Reference
from dexman.rl.budget import BudgetConfig, Schedule
from dexman.rl.ppo import PPO, PPOConfig
from dexman.rl.task import TaskConfig, TaskData, TrackingTask

__all__ = ["PRESETS", "BudgetConfig", "TrainConfig", "evaluate", "load_task", "save_task", "train"]


@dataclass(frozen=True)
class TrainConfig:
    """Run settings; RL hyper-parameters in ``ppo``, task settings in ``task``, when to stop
    in ``budget`` (``updates`` is the default budget it stops early in or extends)."""

    num_envs: int = 64
    updates: int = 300
    seed: int = 0
    checkpoint_every: int = 10
    ppo: PPOConfig = field(default_factory=PPOConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)

    def __post_init__(self) -> None:
        if not (isinstance(self.num_envs, int) and 1 <= self.num_envs <= 100_000):
            raise InvalidInputError(f"num_envs: an integer in [1, 100000], got {self.num_envs!r}")
        if not (isinstance(self.updates, int) and self.updates >= 1):
            raise InvalidInputError(f"updates: a positive integer, got {self.updates!r}")
        if not (isinstance(self.checkpoint_every, int) and self.checkpoint_every >= 1):
            raise InvalidInputError(
                f"checkpoint_every: a positive integer, got {self.checkpoint_every!r}"
            )

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """A config from a dict of its settings, each checked against its type
        (:func:`dexman._config.build`)."""
        if isinstance(d, dict):
            d = {k: v for k, v in d.items() if k != "observation_layout"}  # a run's mark
        return build(cls, d)


OBSERVATION_LAYOUT = 2
"""The task's observation layout, kept in each run's ``config.json``: a policy is only resumed
or evaluated on the layout it was trained on. 2: the phase entry is the reference's; 1 (runs
without the mark): it was the episode's, which evaluation ran faster than training."""


def _check_layout(run: Path, saved: dict) -> None:
    got = saved.get("observation_layout", 1)
    if got != OBSERVATION_LAYOUT:
        raise InvalidInputError(
            f"{run}: trained on observation layout {got}, this dexman's is "
            f"{OBSERVATION_LAYOUT}; train the run again"
        )


PRESETS = {
    "default": TrainConfig(),
    "paper": TrainConfig(num_envs=2048, updates=500),
}


def save_task(data: TaskData, run: Path) -> None:
    data.reference.save(run / "reference")
    data.scene.save(run / "scene")

    def npz(p: Path) -> None:
        with open(p, "wb") as f:
            np.savez(f, targets=data.targets, human_keypoints=data.human_keypoints)

    atomic_write(run / "task.npz", npz, ".npz.tmp")


def load_task(run: Path) -> TaskData:
    try:
        with np.load(run / "task.npz") as z:
            targets, kp = z["targets"], z["human_keypoints"]
    except (OSError, KeyError) as exc:
        raise InvalidInputError(f"{run}: not a training run (no task.npz: {exc})") from exc
    return TaskData(Reference.load(run / "reference"), sim.Scene.load(run / "scene"), targets, kp)


def _saved_config(run: Path) -> TrainConfig:
    try:
        saved = json.loads((run / "config.json").read_text())
    except (OSError, ValueError) as exc:
        raise InvalidInputError(f"{run}: not a training run (config.json: {exc})") from exc
    _check_layout(run, saved)
    return _saved_config_from(saved)


def _saved_config_from(saved: dict) -> TrainConfig:
    # Runs saved before these settings existed trained without them: read them as they ran.
    task = dict(saved.get("task", {}))
    for key, before in _SETTINGS_BEFORE.items():
        task.setdefault(key, before)
    budget = saved.get("budget", {"eval_every": 0})  # before the budget: a fixed one
    return TrainConfig.from_dict(saved | {"task": task, "budget": budget})


_SETTINGS_BEFORE = {"lookahead": 0, "unseen_hands": "act"}
"""Task settings whose defaults changed, with the value a run saved without them ran with."""


def _atomic_torch_save(obj, path: Path) -> None:
    atomic_write(path, lambda p: torch.save(obj, p), ".pt.tmp")


def _curve(log_path: Path, png: Path) -> None:
    """The learning curves of a run's log: one panel per quantity against env-steps — the
    mean step reward and each of its terms, the training success rate (episodes that started
    at frame 0) and the throughput."""
    import matplotlib

    matplotlib.use("Agg")  # files only: no display is needed or used
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    if len(rows) < 2:
        return
    x = np.array([r["env_steps"] for r in rows], float) / 1e6
    terms = sorted({k for r in rows for k in r if k.startswith("reward/") and k != "reward/total"})
    panels = [("reward/total", "reward per step (total)", 1.0)]
    panels += [(k, f"reward per step ({k.split('/', 1)[1]})", 1.0) for k in terms]
    panels += [("success_rate", "training success (%)", 100.0),
               ("env_steps_per_s", "throughput (env-steps/s)", 1.0)]  # fmt: skip
    cols, n_rows = 3, -(-len(panels) // 3)
    fig, axes = plt.subplots(n_rows, cols, figsize=(12, 3 * n_rows), squeeze=False,
                             constrained_layout=True)  # fmt: skip
    for ax, (key, label, scale) in zip(axes.flat, panels, strict=False):
        y = np.array([np.nan if r.get(key) is None else r[key] for r in rows], float) * scale
        ax.plot(x, y, lw=1.5)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("env-steps (millions)")
        ax.grid(alpha=0.3)
        if key == "success_rate":
            ax.set_ylim(-2, 102)
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    fig.suptitle(f"{log_path.parent.name}: {len(rows)} updates", fontsize=11)
    try:
        atomic_write(png, lambda p: fig.savefig(p, dpi=80, format="png"), ".png.tmp")
    finally:
        plt.close(fig)


def _tensorboard(run: Path, purge_step: int | None = None):
    """A TensorBoard writer of ``run/tensorboard`` (None when TensorBoard is not installed);
    events at and after ``purge_step`` that an earlier session wrote are dropped."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(log_dir=str(run / "tensorboard"), purge_step=purge_step)


def _truncate_log(path: Path, updates: int) -> None:
    """Drops the log's lines after update ``updates`` (the ones a resumed run does again)."""
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)

    def before(line: str) -> bool:
        try:
            return json.loads(line)["update"] <= updates
        except (ValueError, KeyError):  # a line cut short by the stop
            return False

    kept = [x for x in lines if before(x)]
    if len(kept) != len(lines):
        atomic_write(path, lambda p: p.write_text("".join(kept)))


def _evaluate_for_budget(schedule: Schedule, ppo: PPO, data: TaskData, config: TrainConfig):
    """Evaluates the policy on the budget's fixed starts and records it in ``schedule``."""
    # A fresh task each time: its worlds' k-th reset perturbations repeat, so every
    # evaluation starts from the same object poses.
    task = TrackingTask(data, config.budget.eval_rollouts, config.seed + 2000,
                        dataclasses.replace(config.task, hold_steps=0))  # fmt: skip
    m = _episodes(task, ppo.model, deterministic=True)
    row = {"update": ppo.updates} | {k: m[k] for k in ("success_rate", "tracked", "E_t", "E_r")}
    schedule.record(row, ppo.model)
    return row


def train(
    data: TaskData | None,
    run_dir: str | os.PathLike,
    config: TrainConfig | None = None,
    *,
    resume: bool = True,
    log=print,
    progress=None,
) -> dict:
    """Trains (or resumes) a residual policy until its :class:`BudgetConfig` stops it; returns
    the last log line. The stop, the best evaluation and every evaluation go to
    ``budget.json``.

    ``data`` may be ``None`` to resume a run from its own saved task. ``progress(done,
    total)``, when given, is called after every PPO update (``total``: the updates the run
    may reach by then).
    """
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    ckpt = run / "checkpoint.pt"
    state = None
    if resume and ckpt.exists():
        kept = _saved_config(run)
        config = kept if config is None else dataclasses.replace(kept, updates=config.updates)
        data = load_task(run)
        state = torch.load(ckpt, weights_only=False)
    elif data is None:
        raise InvalidInputError(f"{run}: nothing to resume and no task given")
    else:
        config = config or TrainConfig()
        save_task(data, run)
        marked = config.to_dict() | {"observation_layout": OBSERVATION_LAYOUT}
        (run / "config.json").write_text(json.dumps(marked, indent=2))
        (run / "log.jsonl").unlink(missing_ok=True)
        (run / "budget.json").unlink(missing_ok=True)
    task = TrackingTask(data, config.num_envs, config.seed, config.task)
    ppo = PPO(task, config.ppo, config.seed)
    schedule = Schedule(config.budget, config.updates, state.get("budget") if state else None)
    if state is not None:
        ppo.load_state_dict(state)
        if "task" in state:  # the whole state: the run goes on as if never stopped
            ppo.obs = task.load_state_dict(state["task"])
            torch.set_rng_state(state["torch_rng"])
        _truncate_log(run / "log.jsonl", ppo.updates)
        log(f"resumed at update {ppo.updates}")
        if schedule.stop == "budget" and ppo.updates < config.updates:
            schedule.stop = None  # resumed with a larger budget than the one it stopped at
    if schedule.stop is None and ppo.updates >= schedule.cap:
        schedule.stop = "budget"
    if schedule.stop is None and schedule.due(ppo.updates) and not schedule.evaluations:
        _evaluate_for_budget(schedule, ppo, data, config)  # the start: about the replay
    last: dict = {}
    steps = config.ppo.horizon * config.num_envs
    board = _tensorboard(run, (ppo.updates + 1) * steps if state is not None else None)

    def save() -> None:
        whole = {"budget": schedule.state(), "task": task.state_dict(),
                 "torch_rng": torch.get_rng_state()}  # fmt: skip
        _atomic_torch_save(ppo.state_dict() | whole, ckpt)
        _curve(run / "log.jsonl", run / "curve.png")
        atomic_write(run / "budget.json",
                     lambda p: p.write_text(json.dumps(schedule.summary(), indent=2)))  # fmt: skip

    with open(run / "log.jsonl", "a") as fh:
        while schedule.stop is None:
            t0 = time.perf_counter()
            for k in task.timers:
                task.timers[k] = 0.0
            task.set_progress(ppo.updates / config.updates)
            batch, rew, infos = ppo.rollout()
            t1 = time.perf_counter()
            stats = ppo.update(batch)
            t2 = time.perf_counter()
            # Success counts the episodes that started at frame 0, as evaluation does.
            succ = [i["episode_success"][i["episode_from_start"]] for i in infos
                    if "episode_success" in i]  # fmt: skip
            steps = config.ppo.horizon * config.num_envs
            line = {
                "update": ppo.updates,
                "env_steps": ppo.updates * steps,
                "reward/total": float(rew.mean()),
            }
            for key in infos[0]:
                if key.startswith("reward/"):
                    line[key] = float(np.mean([float(i[key].mean()) for i in infos]))
            line["success_rate"] = float(torch.cat(succ).float().mean()) if succ else None
            line["episodes"] = int(sum(len(s) for s in succ))
            line["env_steps_per_s"] = steps / (t2 - t0)
            total = t2 - t0
            line |= {f"time/{k}": v / total for k, v in task.timers.items()}
            line["time/policy"] = (t2 - t1 + (t1 - t0 - sum(task.timers.values()))) / total
            line |= stats
            evaluated = schedule.due(ppo.updates)
            if evaluated:
                t3 = time.perf_counter()
                row = _evaluate_for_budget(schedule, ppo, data, config)
                line |= {f"eval/{k}": v for k, v in row.items() if k != "update"}
                line["eval/seconds"] = time.perf_counter() - t3
            schedule.stop = schedule.decide(ppo.updates, evaluated)
            fh.write(json.dumps(line) + "\n")
            fh.flush()
            if board is not None:
                for key, value in line.items():
                    if key not in ("update", "env_steps") and isinstance(value, int | float):
                        board.add_scalar(key, value, line["env_steps"])
            last = line
            if ppo.updates % config.checkpoint_every == 0 or schedule.stop is not None:
                save()
            if progress is not None:
                progress(ppo.updates, config.updates if ppo.updates < config.updates
                         else schedule.cap)  # fmt: skip
            sr = "-" if line["success_rate"] is None else f"{line['success_rate']:.2f}"
            ev = f", eval {line['eval/success_rate']:.2f}" if evaluated else ""
            log(
                f"update {ppo.updates}/{config.updates}: reward {line['reward/total']:.3f}, "
                f"success {sr}{ev}, {line['env_steps_per_s']:.0f} steps/s"
            )
    if schedule.stop is not None and last:
        log(f"stopped at update {ppo.updates}: {schedule.stop}")
    if board is not None:
        board.close()
    return last


def _episodes(task: TrackingTask, policy, deterministic: bool, record: bool = False):
    """Runs every environment once from frame 0; returns the metrics and, with ``record``,
    one dict of per-frame arrays per environment (see :func:`rollouts`)."""
    obs = task.reset()
    N, T = task.num_envs, task.max_episode_length
    length = np.zeros(N, np.int64)
    success = np.zeros(N, bool)
    pos = np.zeros(N)
    rot = np.zeros(N)
    steps: list[dict] = []
    for _ in range(T):
        before = task.state
        t = task.t.copy()
        if policy is None:
            act = torch.zeros(N, task.num_actions)
        else:
            act = policy.act(obs, deterministic=deterministic)
        obs, rew, done, info = task.step(act)
        if record:
            row = {
                "observation.state": before.q,
                "observation.velocity": before.qd,
                "observation.object_pose": before.object_poses,
                "observation.wrist_pose": before.wrist_poses,
                "observation.keypoints": before.keypoints,
                "action": task.last_targets,
                "next.reward": rew.numpy(),
                "frame": t,
            }
            row |= {
                k.replace("/", "."): v.numpy() for k, v in info.items() if k.startswith("reward/")
            }
            steps.append(row)
        ids = np.flatnonzero(done.numpy())
        fresh = ids[length[ids] == 0]
        if len(fresh):
            order = {int(e): k for k, e in enumerate(ids)}
            for e in fresh:
                k = order[int(e)]
                length[e] = int(info["episode_length"][k])
                success[e] = bool(info["episode_success"][k])
                pos[e] = float(info["episode_pos_error"][k])
                rot[e] = float(info["episode_rot_error"][k])
        if (length > 0).all():
            break
    ok = success
    metrics = {
        "success_rate": float(ok.mean()),
        "tracked": float(length.mean() / T),
        "E_r": float(rot[ok].mean()) if ok.any() else None,
        "E_t": float(pos[ok].mean()) if ok.any() else None,
        "rollouts": int(N),
    }
    if not record:
        return metrics
    episodes = []
    for e in range(N):
        L = int(length[e])
        ep = {k: np.stack([s[k][e] for s in steps[:L]]) for k in steps[0]}
        ep["next.done"] = np.arange(L) == L - 1
        ep["meta"] = {"success": bool(success[e]), "E_t": float(pos[e]), "E_r": float(rot[e])}
        episodes.append(ep)
    return metrics, episodes


def _policy_task(run: Path, rollouts: int, seed: int, pos_noise: float, yaw_noise: float):
    config = _saved_config(run)
    data = load_task(run)
    tc = dataclasses.replace(
        config.task, object_pos_noise=pos_noise, object_yaw_noise=yaw_noise, hold_steps=0
    )
    task = TrackingTask(data, rollouts, seed + 1000, tc)
    ppo = PPO(task, config.ppo, seed)
    ckpt = run / "checkpoint.pt"
    if not ckpt.exists():
        raise InvalidInputError(f"{run}: no checkpoint.pt to evaluate")
    state = torch.load(ckpt, weights_only=False)
    ppo.load_state_dict(state)
    budget = state.get("budget") or {}
    policy_update = ppo.updates
    if config.budget.keep == "best" and budget.get("best_model") is not None:
        ppo.model.load_state_dict(budget["best_model"])
        policy_update = budget["best"]["update"]
    training = {"updates": ppo.updates, "policy_update": policy_update,
                "stop": budget.get("stop"), "best": budget.get("best"),
                "evaluations": len(budget.get("evaluations", []))}  # fmt: skip
    return data, tc, task, ppo, training


def evaluate(
    run_dir: str | os.PathLike,
    rollouts: int = 10,
    *,
    seed: int = 0,
    pos_noise: float = 0.005,
    yaw_noise: float = 0.05,
    stochastic: bool = False,
    record: bool = False,
):
    """``rollouts`` independent rollouts from frame 0 of the trained policy, each with its own
    perturbation of the object's start (``pos_noise`` m, ``yaw_noise`` rad), and of the
    retargeted motion replayed with no policy. The policy acts with its mean action, or with
    ``stochastic`` by sampling from its action distribution; the metrics of the other mode are
    reported too, prefixed ``stochastic_`` or ``deterministic_``. Success as §4.2; ``E_r``
    (rad) and ``E_t`` (m) are mean errors over the successful rollouts; ``tracked`` the mean
    share of the frames before a rollout ended. The policy is the one the run's budget kept
    (:attr:`~dexman.rl.budget.BudgetConfig.keep`); ``training`` says which: ``updates`` trained,
    ``policy_update`` (the kept policy's), ``stop`` (the reason, None for a run without a
    budget), ``best`` (its evaluation) and the number of ``evaluations``.

    With ``record``, returns ``(metrics, episodes)``: one episode per policy rollout of the
    chosen mode, per-frame arrays ``(L, ...)`` with ``L`` the steps until it ended (``T - 1``
    for a full one), frame ``t`` holding the state *before* step ``t`` and the action applied
    at it — ``observation.state`` / ``observation.velocity`` (L, dof) rad, rad/s;
    ``observation.object_pose`` (L, O, 4, 4), ``observation.wrist_pose`` (L, H, 4, 4) and
    ``observation.keypoints`` (L, H, 9, 3) in the simulator frame (m); ``action`` (L, dof) PD
    joint targets; ``next.reward`` and each ``reward.<term>`` (L,) earned by the step;
    ``next.done`` (L,); ``frame`` (L,) the reference frame index — plus ``"meta"``:
    ``success``, ``E_t`` (m), ``E_r`` (rad) of that rollout.
    """
    run = Path(run_dir)
    data, tc, task, ppo, training = _policy_task(run, rollouts, seed, pos_noise, yaw_noise)
    torch.manual_seed(seed)
    out = _episodes(task, ppo.model, deterministic=not stochastic, record=record)
    policy, episodes = out if record else (out, None)
    other = "deterministic" if stochastic else "stochastic"
    alt_task = TrackingTask(data, rollouts, seed + 1000, tc)
    torch.manual_seed(seed)
    alt = _episodes(alt_task, ppo.model, deterministic=stochastic)
    base = _episodes(TrackingTask(data, rollouts, seed + 1000, tc), None, deterministic=True)
    metrics = (
        policy
        | {"mode": "stochastic" if stochastic else "deterministic"}
        | {f"{other}_{k}": v for k, v in alt.items() if k != "rollouts"}
        | {f"baseline_{k}": v for k, v in base.items() if k != "rollouts"}
        | {"updates": ppo.updates, "training": training}
    )
    return (metrics, episodes) if record else metrics
