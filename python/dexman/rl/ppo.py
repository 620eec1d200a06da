"""A small PPO (Tab. 5): Gaussian actor-critic MLPs, GAE, clipped surrogate, clipped value loss,
bounds loss, observation normalisation, linear learning-rate warm-up.

It talks to an environment through the contract of :mod:`dexman.rl.task` (``num_envs``,
``num_obs``, ``num_actions``, ``reset()``, ``step(actions)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from dexman._threads import torch_threads
from dexman.errors import InvalidInputError


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters; defaults are Tab. 5's."""

    hidden: tuple[int, ...] = (256, 512, 128, 64)
    lr: float = 5e-4
    warmup_updates: int = 10
    gamma: float = 0.99
    lam: float = 0.95
    horizon: int = 32
    minibatch: int = 1024
    epochs: int = 5
    clip: float = 0.2
    entropy: float = 0.0
    critic_coef: float = 4.0
    grad_clip: float = 1.0
    bounds_coef: float = 1e-4
    init_log_std: float = -1.0

    def __post_init__(self) -> None:
        if not (self.horizon > 0 and self.minibatch > 0 and self.epochs > 0 and self.lr > 0):
            raise InvalidInputError(f"horizon, minibatch, epochs, lr: must be positive ({self})")
        if not 0 < self.gamma <= 1 or not 0 <= self.lam <= 1:
            raise InvalidInputError("gamma in (0, 1], lam in [0, 1]")


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(n_in, h), nn.ELU()]
        n_in = h
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


class RunningNorm(nn.Module):
    """Running mean and variance of observations (parallel-update formula)."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(n))
        self.register_buffer("var", torch.ones(n))
        self.register_buffer("count", torch.tensor(1e-4))

    def update(self, x: torch.Tensor) -> None:
        m, v, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        total = self.count + n
        delta = m - self.mean
        self.mean += delta * n / total
        self.var = (self.var * self.count + v * n + delta**2 * self.count * n / total) / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / (self.var.sqrt() + 1e-8)).clamp(-5.0, 5.0)


class ActorCritic(nn.Module):
    """Separate actor and critic MLPs on normalised observations; a state-independent log-std.
    The critic predicts returns normalised by their running statistics (``value_norm``), so
    the value clipping acts on a unit scale whatever the size of the rewards."""

    def __init__(self, num_obs: int, num_actions: int, cfg: PPOConfig) -> None:
        super().__init__()
        self.norm = RunningNorm(num_obs)
        self.value_norm = RunningNorm(1)
        self.actor = mlp(num_obs, cfg.hidden, num_actions)
        self.critic = mlp(num_obs, cfg.hidden, 1)
        self.log_std = nn.Parameter(torch.full((num_actions,), cfg.init_log_std))
        with torch.no_grad():
            self.actor[-1].weight.mul_(0.01)
            self.actor[-1].bias.zero_()

    def dist(self, obs: torch.Tensor, normalised: bool = False):
        """The action distribution and its mean at ``obs`` (``normalised``: already through
        :attr:`norm`, so that one normalisation serves the actor and the critic)."""
        x = obs if normalised else self.norm(obs)
        mu = self.actor(x)
        return torch.distributions.Normal(mu, self.log_std.exp().expand_as(mu)), mu

    def value(self, obs: torch.Tensor, normalised: bool = False) -> torch.Tensor:
        """Normalised value."""
        return self.critic(obs if normalised else self.norm(obs)).squeeze(-1)

    def value_denorm(self, obs: torch.Tensor, normalised: bool = False) -> torch.Tensor:
        """Value in reward units."""
        vn = self.value_norm
        return self.value(obs, normalised) * (vn.var.sqrt() + 1e-8) + vn.mean

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        d, mu = self.dist(obs)
        return mu if deterministic else d.sample()


class PPO:
    """Collects ``horizon`` steps from the environment and updates the policy on them."""

    def __init__(self, env, cfg: PPOConfig | None = None, seed: int = 0) -> None:
        self.env, self.cfg = env, cfg or PPOConfig()
        torch.manual_seed(seed)
        self.model = ActorCritic(env.num_obs, env.num_actions, self.cfg)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.cfg.lr)
        self.updates = 0
        self.obs = env.reset()

    def _lr(self) -> float:
        w = self.cfg.warmup_updates
        return self.cfg.lr * min(1.0, (self.updates + 1) / w) if w > 0 else self.cfg.lr

    def rollout(self):
        """``horizon`` steps of every environment; returns the flattened batch, the rewards
        ``(horizon, N)`` and the steps' infos.

        Torch runs on one thread meanwhile: the inference on ``num_envs`` rows gains little
        from a second, and after each parallel region torch's OpenMP worker spins on the
        other core, the core the simulator's worker needs for the step that follows."""
        with torch_threads(1):
            return self._rollout()

    def _rollout(self):
        c, env = self.cfg, self.env
        N = env.num_envs
        obs = torch.zeros(c.horizon, N, env.num_obs)
        act = torch.zeros(c.horizon, N, env.num_actions)
        logp = torch.zeros(c.horizon, N)
        rew = torch.zeros(c.horizon, N)
        done = torch.zeros(c.horizon, N)
        val = torch.zeros(c.horizon + 1, N)
        infos = []
        self.model.norm.update(self.obs)
        for k in range(c.horizon):
            with torch.no_grad():
                x = self.model.norm(self.obs)
                d, _ = self.model.dist(x, normalised=True)
                a = d.sample()
                obs[k], act[k], logp[k] = self.obs, a, d.log_prob(a).sum(-1)
                val[k] = self.model.value_denorm(x, normalised=True)
            self.obs, r, dn, info = env.step(a)
            rew[k], done[k] = r, dn.float()
            infos.append(info)
            if k % 8 == 7:
                self.model.norm.update(self.obs)
        with torch.no_grad():
            val[-1] = self.model.value_denorm(self.obs)
        adv = torch.zeros(c.horizon, N)
        last = torch.zeros(N)
        for k in reversed(range(c.horizon)):
            nonterm = 1.0 - done[k]
            delta = rew[k] + c.gamma * val[k + 1] * nonterm - val[k]
            last = delta + c.gamma * c.lam * nonterm * last
            adv[k] = last
        ret = adv + val[:-1]
        vn = self.model.value_norm
        vn.update(ret.reshape(-1, 1))
        scale = vn.var.sqrt() + 1e-8
        ret_n, val_n = (ret - vn.mean) / scale, (val[:-1] - vn.mean) / scale
        return (
            (
                obs.flatten(0, 1),
                act.flatten(0, 1),
                logp.flatten(0, 1),
                adv.flatten(0, 1),
                ret_n.flatten(0, 1),
                val_n.flatten(0, 1),
            ),
            rew,
            infos,
        )

    def update(self, batch) -> dict[str, float]:
        c = self.cfg
        obs, act, old_logp, adv, ret, old_val = batch
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        for g in self.opt.param_groups:
            g["lr"] = self._lr()
        # The normalisation is fixed during the update: once for the batch, not per pass.
        with torch.no_grad():
            obs = self.model.norm(obs)
        n = len(obs)
        mb = min(c.minibatch, n)
        stats = {"loss/policy": 0.0, "loss/value": 0.0, "loss/bounds": 0.0, "kl": 0.0}
        count = 0
        for _ in range(c.epochs):
            perm = torch.randperm(n)
            for i in range(0, n - mb + 1, mb):
                idx = perm[i : i + mb]
                x = obs[idx]
                d, mu = self.model.dist(x, normalised=True)
                logp = d.log_prob(act[idx]).sum(-1)
                ratio = (logp - old_logp[idx]).exp()
                a = adv[idx]
                pl = -torch.min(ratio * a, ratio.clamp(1 - c.clip, 1 + c.clip) * a).mean()
                v = self.model.value(x, normalised=True)
                v_clip = old_val[idx] + (v - old_val[idx]).clamp(-c.clip, c.clip)
                vl = torch.max((v - ret[idx]) ** 2, (v_clip - ret[idx]) ** 2).mean()
                bl = ((mu - 1.1).clamp_min(0) ** 2 + (mu + 1.1).clamp_max(0) ** 2).sum(-1).mean()
                ent = d.entropy().sum(-1).mean()
                loss = pl + c.critic_coef * vl + c.bounds_coef * bl - c.entropy * ent
                self.opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.model.parameters(), c.grad_clip)
                self.opt.step()
                with torch.no_grad():
                    stats["kl"] += float((old_logp[idx] - logp).mean())
                stats["loss/policy"] += pl.item()
                stats["loss/value"] += vl.item()
                stats["loss/bounds"] += bl.item()
                count += 1
        self.updates += 1
        return {k: v / max(count, 1) for k, v in stats.items()} | {"lr": self._lr()}

    def state_dict(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "opt": self.opt.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.opt.load_state_dict(state["opt"])
        self.updates = int(state["updates"])
