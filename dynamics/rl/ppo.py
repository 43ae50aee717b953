"""PPO (clipped surrogate, GAE), in torch, sized for this task: a few hundred lines we can read and test.

Written here rather than taken from a library: Stable-Baselines3 would bring gymnasium and its own
vectorized-env and logging layers, for a 17-input, 6-output task whose environment is already vectorized
(env.py). What matters for the project is that the actor is exactly the deployed MLP (tanh hidden layers,
linear output), so its weights go straight into PolicyController and its exact Jacobian.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch import nn

from vhfi.dynamics.controllers.policy import N_OBS, MlpWeights
from vhfi.dynamics.robot import N_JOINTS
from vhfi.dynamics.rl.env import TAU_SCALE_NM


@dataclasses.dataclass(frozen=True)
class PpoConfig:
    n_envs: int = 32
    horizon: int = 64  # steps per env per update: 2048 samples
    hidden: tuple[int, ...] = (64, 64)
    gamma: float = 0.99
    lam: float = 0.95
    clip: float = 0.2
    epochs: int = 5
    minibatch: int = 512
    lr: float = 3e-4
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    init_log_std: float = -1.0


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    def __init__(self, cfg: PpoConfig):
        super().__init__()
        self.actor = mlp([N_OBS, *cfg.hidden, N_JOINTS])
        self.critic = mlp([N_OBS, *cfg.hidden, 1])
        self.log_std = nn.Parameter(torch.full((N_JOINTS,), cfg.init_log_std))
        with torch.no_grad():  # start near zero torque: the robot hangs, it does not flail
            self.actor[-1].weight.mul_(0.01)
            self.actor[-1].bias.zero_()

    def dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.actor(obs), self.log_std.exp())

    def deployed_weights(self) -> MlpWeights:
        """The actor's mean as float64 weights; the action a maps to τ = TAU_SCALE_NM·a."""
        linears = [m for m in self.actor if isinstance(m, nn.Linear)]
        return MlpWeights(tuple(m.weight.detach().double().numpy().copy() for m in linears),
                          tuple(m.bias.detach().double().numpy().copy() for m in linears), TAU_SCALE_NM)  # fmt: skip


@dataclasses.dataclass
class Batch:
    obs: torch.Tensor
    act: torch.Tensor
    logp: torch.Tensor
    adv: torch.Tensor
    ret: torch.Tensor


def gae(rewards: np.ndarray, values: np.ndarray, dones: np.ndarray, last_value: np.ndarray, gamma: float,
        lam: float) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Advantages and returns, (T, N) arrays; an episode end (time limit or failure) cuts the bootstrap."""
    T = rewards.shape[0]
    adv = np.zeros_like(rewards)
    running = np.zeros(rewards.shape[1])
    for t in reversed(range(T)):
        next_value = last_value if t == T - 1 else values[t + 1]
        live = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_value * live - values[t]
        running = delta + gamma * lam * live * running
        adv[t] = running
    return adv, adv + values


def update(model: ActorCritic, opt: torch.optim.Optimizer, batch: Batch, cfg: PpoConfig, gen: torch.Generator) -> dict:
    n = batch.obs.shape[0]
    adv = (batch.adv - batch.adv.mean()) / (batch.adv.std() + 1e-8)
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "clipped": 0.0}
    count = 0
    for _ in range(cfg.epochs):
        order = torch.randperm(n, generator=gen)
        for start in range(0, n, cfg.minibatch):
            idx = order[start:start + cfg.minibatch]
            dist = model.dist(batch.obs[idx])
            logp = dist.log_prob(batch.act[idx]).sum(-1)
            ratio = (logp - batch.logp[idx]).exp()
            surr = torch.min(ratio * adv[idx], ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv[idx])
            policy_loss = -surr.mean()
            value_loss = (model.critic(batch.obs[idx]).squeeze(-1) - batch.ret[idx]).pow(2).mean()
            loss = policy_loss + cfg.value_coef * value_loss
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            opt.step()
            stats["policy_loss"] += policy_loss.item()
            stats["value_loss"] += value_loss.item()
            stats["clipped"] += float(((ratio - 1).abs() > cfg.clip).float().mean())
            count += 1
    return {k: v / max(count, 1) for k, v in stats.items()}
