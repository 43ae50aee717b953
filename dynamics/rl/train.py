"""`vhfi train rl`: PPO on CircleEnv, with progress, checkpoints, a learning curve, and a saved policy.

Deterministic for a seed: one torch thread, seeded generators for sampling and shuffling, seeded resets,
and physics that does not depend on thread timing (each environment's steps run on one thread).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import numpy as np
import torch

from vhfi.dynamics.controllers.policy import save_policy
from vhfi.dynamics.rl.env import EPISODE_S, PHYSICS_DT_S, POLICY_HZ, TAU_SCALE_NM, CircleEnv
from vhfi.dynamics.rl.ppo import ActorCritic, Batch, PpoConfig, gae, update

CHECKPOINTS = 5


@dataclasses.dataclass
class TrainResult:
    curve: list[dict]
    wall_s: float
    out: pathlib.Path


def train(out: pathlib.Path, steps: int, seed: int, cfg: PpoConfig = PpoConfig(), progress=None) -> TrainResult:
    """progress(done_steps, total_steps, mean_return, mean_pos_err_mm) after every update."""
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    env = CircleEnv(cfg.n_envs, seed)
    model = ActorCritic(cfg).float()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    samples_per_update = cfg.n_envs * cfg.horizon
    n_updates = max(1, steps // samples_per_update)
    obs = env.observations()
    ep_return = np.zeros(cfg.n_envs)
    finished_returns: list[float] = []
    curve: list[dict] = []
    out = pathlib.Path(out)
    t0 = time.perf_counter()
    meta = {"seed": seed, "ppo": dataclasses.asdict(cfg), "policy_hz": POLICY_HZ, "physics_dt_s": PHYSICS_DT_S,
            "episode_s": EPISODE_S, "plant_profile": "nominal", "tau_scale_nm": TAU_SCALE_NM}  # fmt: skip
    for u in range(n_updates):
        T, N = cfg.horizon, cfg.n_envs
        b_obs = np.zeros((T, N, obs.shape[1]), dtype=np.float32)
        b_act = np.zeros((T, N, 6), dtype=np.float32)
        b_logp = np.zeros((T, N), dtype=np.float32)
        b_val = np.zeros((T, N))
        b_rew = np.zeros((T, N))
        b_done = np.zeros((T, N))
        pos_err = []
        for t in range(T):
            o = torch.as_tensor(obs, dtype=torch.float32)
            with torch.no_grad():
                dist = model.dist(o)
                a = dist.mean + dist.stddev * torch.randn(dist.mean.shape, generator=gen)
                b_logp[t] = dist.log_prob(a).sum(-1).numpy()
                b_val[t] = model.critic(o).squeeze(-1).numpy()
            b_obs[t] = obs
            b_act[t] = a.numpy()
            obs, rew, done, err = env.step(a.numpy().astype(float))
            b_rew[t], b_done[t] = rew, done
            pos_err.append(err)
            ep_return += rew
            for i in np.flatnonzero(done):
                finished_returns.append(float(ep_return[i]))
                ep_return[i] = 0.0
        with torch.no_grad():
            last_value = model.critic(torch.as_tensor(obs, dtype=torch.float32)).squeeze(-1).numpy()
        adv, ret = gae(b_rew, b_val, b_done, last_value, cfg.gamma, cfg.lam)
        batch = Batch(torch.as_tensor(b_obs.reshape(T * N, -1)), torch.as_tensor(b_act.reshape(T * N, -1)),
                      torch.as_tensor(b_logp.reshape(-1)), torch.as_tensor(adv.reshape(-1), dtype=torch.float32),
                      torch.as_tensor(ret.reshape(-1), dtype=torch.float32))  # fmt: skip
        stats = update(model, opt, batch, cfg, gen)
        recent = finished_returns[-2 * N:]
        point = {"steps": (u + 1) * samples_per_update, "wall_s": time.perf_counter() - t0,
                 "episode_return": float(np.mean(recent)) if recent else None,
                 "pos_err_mm": 1e3 * float(np.mean(pos_err)), "std": model.log_std.exp().mean().item(), **stats}  # fmt: skip
        curve.append(point)
        if progress is not None:
            progress(point["steps"], n_updates * samples_per_update, point["episode_return"], point["pos_err_mm"])
        if (u + 1) % max(1, n_updates // CHECKPOINTS) == 0 and u + 1 < n_updates:
            save_policy(out / "checkpoints" / f"step{point['steps']}", model.deployed_weights(), {**meta, **point})
    wall = time.perf_counter() - t0
    save_policy(out, model.deployed_weights(), {**meta, "steps": n_updates * samples_per_update, "train_wall_s": wall,
                                                "final": curve[-1]})  # fmt: skip
    (out / "learning_curve.json").write_text(json.dumps(curve, indent=1))
    _plot_curve(curve, out / "learning_curve.png")
    return TrainResult(curve, wall, out)


def _plot_curve(curve: list[dict], path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [p["steps"] for p in curve]
    fig, (ax_r, ax_e) = plt.subplots(1, 2, figsize=(10, 3.6))
    ax_r.plot(steps, [p["episode_return"] if p["episode_return"] is not None else np.nan for p in curve])
    ax_r.set_xlabel("environment steps")
    ax_r.set_ylabel("episode return (2 s)")
    ax_e.plot(steps, [p["pos_err_mm"] for p in curve], color="tab:orange")
    ax_e.set_xlabel("environment steps")
    ax_e.set_ylabel("mean foot position error [mm]")
    ax_e.set_yscale("log")
    for ax in (ax_r, ax_e):
        ax.grid(True, alpha=0.3)
    fig.suptitle("PPO on the nominal plant")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
