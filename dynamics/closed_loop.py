"""The closed loop, linearized about its operating point and lifted over one controller period.

Every part of a run that decides stability, as the firmware and executors run it, tick by tick:

- the plant, linearized at home at rest with gravity held (MuJoCo's ``mjd_transitionFD``, centred, on a copy
  without Coulomb friction: frictionloss has no derivative at rest, and only adds dissipation, so leaving
  it out makes the prediction conservative). On the hardware profile this includes the rotors and belts;
- the encoders (joint side, on the rotors when there are any; quantization left out);
- each board's velocity estimate v ← v + α ((q − q_prev)/dt − v), its own state;
- the ring: board b knows board s's (q, v̂) from H·((b − s) mod B) ticks ago;
- the board's law every D ticks, τ = τ_k + A_m (x_known − x_k), held; one tick of actuation delay;
- the controller: the boards' published state x_k at the start of each period T, its law active from k + L.

In deviation variables about the operating point the controller's output is τ_k − τ₀ = A (x_k − x₀), with A
its own Jacobian there, so a board applies (A − A_m) x_k + A_m x_known: interp (A_m = A) is full-state
feedback at the board's rate, whatever T and L, and zoh (A_m = 0) a sample-and-hold delayed by L. The
period map Φ (z at the start of one period to z at the start of the next) is found by stepping the basis
vectors through those ticks; the loop is stable when its spectral radius is below 1. The time term ḃ
multiplies t − t_k, an input of its own: it does not move Φ.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from vhfi.boards.config import TICK_S
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.linearizer import Linearizer
from vhfi.dynamics.plant import Plant
from vhfi.dynamics.plant_model import motor_side_joint_slice
from vhfi.dynamics.run_config import RunConfig

STABLE_RADIUS = 1.0  # |λ| below this: perturbations shrink every period
FD_EPS = 1e-6  # mjd_transitionFD's step


@dataclasses.dataclass(frozen=True)
class LinearPlant:
    """s_{k+1} = A s_k + B u_k, one 25 µs tick; s = (dq, dv) of MuJoCo's dofs; encoders read s[enc]."""

    A: np.ndarray
    B: np.ndarray
    encoder_dofs: np.ndarray  # the dofs the encoders read (joint order)

    @property
    def n_state(self) -> int:
        return self.A.shape[0]


def linear_plant(cfg: RunConfig) -> LinearPlant:
    """The run's plant at home, at rest, its link gravity held by the motors, without Coulomb friction."""
    if cfg.robot_file.floating:
        raise ConfigError(f"the closed-loop model is of a robot on a stand; {cfg.robot_file.name} stands on the ground "
                          "(its contacts and IMU are not modelled): simulate it instead (vhfi experiment stand)")  # fmt: skip
    plant = Plant.of_run(cfg)
    m, d = plant.model, plant.data
    m.dof_frictionloss[:] = 0.0  # this Plant is ours alone
    n = cfg.n_joints
    mujoco.mj_forward(m, d)
    d.ctrl[:] = d.qfrc_bias[:n]  # the links' gravity, at the motors
    nx = 2 * m.nv + m.na
    A, B = np.zeros((nx, nx)), np.zeros((nx, m.nu))
    mujoco.mjd_transitionFD(m, d, FD_EPS, True, A, B, None, None)
    encoders = motor_side_joint_slice(cfg.profile, n)  # the dofs the encoders read: rotors, or links
    return LinearPlant(A, B, np.arange(encoders.start, encoders.stop))


@dataclasses.dataclass(frozen=True)
class LoopTiming:
    """The run's timing, in ticks: controller period T, host-link latency L, board decimation D, hop H."""

    period: int
    latency: int
    decimation: int
    hop: int

    @classmethod
    def of(cls, cfg: RunConfig) -> "LoopTiming":
        timing = cls(cfg.controller_period_ticks, cfg.latency_ticks, cfg.decimation, cfg.hop_ticks)
        if timing.period % timing.decimation:
            raise ConfigError(f"analyze needs the board decimation D = {timing.decimation} to divide the controller "
                              f"period of {timing.period} ticks (the loop is then periodic in T)", field="decimation",
                              value=timing.decimation, expected=f"a divisor of {timing.period}")  # fmt: skip
        return timing


class _Layout:
    """Where each part of the lifted state z sits: named slices of one vector."""

    def __init__(self, sizes: dict[str, int]):
        self.slices, start = {}, 0
        for name, size in sizes.items():
            self.slices[name] = slice(start, start + size)
            start += size
        self.size = start


def period_map(plant: LinearPlant, A_ctrl: np.ndarray, A_board: np.ndarray, joint_index: np.ndarray,
               alpha: float, timing: LoopTiming) -> np.ndarray:  # fmt: skip
    """Φ: the lifted state at the start of one controller period to the start of the next.

    A_ctrl: the controller's ∂τ/∂x (n, 2n); A_board: what the boards apply to their known state (the mode's
    A_m); joint_index (B, 2): each board's joints; alpha: the velocity filter's gain.
    """
    n = A_ctrl.shape[0]
    boards = joint_index.shape[0]
    T, L, D, H = timing.period, timing.latency, timing.decimation, timing.hop
    depth = H * (boards - 1)  # the oldest ring-delayed measurement a board uses
    in_flight = L // T  # laws sampled in earlier periods that swap in during this one or later
    layout = _Layout({"s": plant.n_state, "q_prev": n, "v_est": n, "history": 2 * n * depth, "tau_cmd": n,
                      "tau_hold": n, "x_active": 2 * n, "in_flight": 2 * n * in_flight})  # fmt: skip
    sl = layout.slices
    Z = np.eye(layout.size)  # column j: the response to basis vector j
    part = {name: Z[s].copy() for name, s in sl.items()}
    history = part["history"].reshape(depth, 2 * n, -1) if depth else np.zeros((0, 2 * n, layout.size))
    flight = [part["in_flight"][2 * n * m: 2 * n * (m + 1)] for m in range(in_flight)]  # sampled m + 1 periods ago
    pending = {L - (m + 1) * T: flight[m] for m in range(in_flight)}  # swap offset -> its sample
    s, q_prev, v_est, tau_cmd, tau_hold, x_active = (part[k] for k in ("s", "q_prev", "v_est", "tau_cmd", "tau_hold",
                                                                        "x_active"))  # fmt: skip
    dist = (np.arange(boards)[:, None] - np.arange(boards)[None, :]) % boards  # hops from board s to board b
    A_rest = A_ctrl - A_board
    sample = None
    for i in range(T):
        enc = s[plant.encoder_dofs]
        v_est = v_est + alpha * ((enc - q_prev) / TICK_S - v_est)
        q_prev = enc
        meas = np.concatenate([enc, v_est])  # (2n, cols): what every board measures now
        if i in pending:
            x_active = pending.pop(i)
        if i % D == 0:
            tau_cmd = tau_cmd.copy()
            for b, rows in enumerate(joint_index):
                known = np.empty_like(meas)
                for src, src_rows in enumerate(joint_index):
                    delay = H * dist[b, src]
                    seen = meas if delay == 0 else history[delay - 1]
                    cols = np.concatenate([src_rows, n + src_rows])
                    known[cols] = seen[cols]
                tau_cmd[rows] = A_rest[rows] @ x_active + A_board[rows] @ known
        s = plant.A @ s + plant.B @ tau_hold  # the step k -> k+1 applies the torque of tick k - 1
        tau_hold = tau_cmd
        if depth:
            history = np.concatenate([meas[None], history[:-1]])
        if i == 0:
            sample = meas  # the boards' publication at the period's first tick: the controller's x_k
            if L < T:
                pending[L] = sample
    # What is still in flight becomes the next period's in_flight: the sample taken m + 1 periods before it.
    carried = [sample] + flight[:-1] if in_flight else []
    out = {"s": s, "q_prev": q_prev, "v_est": v_est, "history": history.reshape(2 * n * depth, -1), "tau_cmd": tau_cmd,
           "tau_hold": tau_hold, "x_active": x_active,
           "in_flight": np.concatenate(carried) if carried else np.zeros((0, layout.size))}  # fmt: skip
    return np.concatenate([out[name] for name in sl])


def spectral_radius(phi: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(phi))))


@dataclasses.dataclass(frozen=True)
class Prediction:
    """One setting's verdict: the period map's spectral radius, and whether it is below 1."""

    spectral_radius: float

    @property
    def stable(self) -> bool:
        return self.spectral_radius < STABLE_RADIUS


def predict(cfg: RunConfig, plant: LinearPlant | None = None, A_ctrl: np.ndarray | None = None) -> Prediction:
    """Whether cfg's closed loop is stable about home at rest (the plant and the controller's A may be given,
    when several settings share them)."""
    from vhfi.dynamics.controllers.factory import make_controller

    plant = linear_plant(cfg) if plant is None else plant
    if A_ctrl is None:
        A_ctrl = controller_jacobian(make_controller(cfg), cfg)
    fw = cfg.firmware_config()
    A_board = Linearizer(fw.joint_index, cfg.mode, cfg.latency_ticks).feedback_matrix(A_ctrl)
    phi = period_map(plant, A_ctrl, A_board, fw.index_array(), fw.velocity_alpha, LoopTiming.of(cfg))
    radius = spectral_radius(phi)
    if not math.isfinite(radius):
        raise ConfigError(f"the period map of {cfg.mode} at Kp {cfg.kp:g} holds NaN or inf: the controller's A is "
                          "not finite at home")  # fmt: skip
    return Prediction(radius)


def controller_jacobian(controller, cfg: RunConfig) -> np.ndarray:
    """The controller's A at the operating point: home, at rest, t = 0."""
    x_home = np.concatenate([np.array(cfg.robot_file.home_rad, dtype=float), np.zeros(cfg.n_joints)])
    return np.array(controller.evaluate(0.0, x_home)[1], dtype=float)
