"""Residual reinforcement learning with contact priors (DexMan §3.4): the tracking task over
:class:`dexman.sim.VecEnv`, the reward terms, a small PPO, and training/evaluation runs."""

from dexman.rl.ppo import PPO, PPOConfig
from dexman.rl.rewards import RewardConfig
from dexman.rl.runs import TrainConfig, evaluate, train
from dexman.rl.task import TaskConfig, TaskData, TrackingTask

__all__ = [
    "PPO",
    "PPOConfig",
    "RewardConfig",
    "TaskConfig",
    "TaskData",
    "TrackingTask",
    "TrainConfig",
    "evaluate",
    "train",
]
