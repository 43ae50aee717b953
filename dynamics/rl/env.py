"""The training environment: Bolt on its stand, nominal plant, foot-circle tracking with direct torques.

- The nominal profile: rigid bodies, no rotors or belts, no friction or encoder quantization; the model the
  controllers see, as a GPU simulator without actuator dynamics would be.
- The policy acts at 200 Hz; its torque is held for the 5 physics steps of 1 ms in between.
- Observation: policy.observation(x, t, reference), the same function the deployed controller uses.
- Reward per step, with e_p, e_v the right-foot position and velocity errors, Δq_L the left leg's offset from
  home, and a the action in [-1, 1] (τ = a·tau_scale):
      exp(−(e_p/2 cm)²) + 0.5·exp(−(e_p/10 cm)²) + 0.3·exp(−(e_v/0.3 m/s)²) + 0.3·exp(−(|Δq_L|/0.2 rad)²)
      − 0.02·|a|² − 0.05·|a − a_prev|²
  The wide 10 cm term gives a gradient from the start, when the legs still swing under gravity; the narrow one
  rewards precision. The left leg has no target but should hold still.
- Episodes last 2 s (two turns of the circle) from the home posture with small random offsets.
"""

from __future__ import annotations

import functools

import mujoco
import numba
import numpy as np

from vhfi.dynamics.controllers.policy import observation
from vhfi.dynamics.plant import load_mj_step
from vhfi.dynamics.plant_model import PlantProfile, build_model, home_qpos
from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import N_JOINTS, Q_HOME_RAD, RIGHT_FOOT_FRAME, pinocchio_model

POLICY_HZ = 200.0
PHYSICS_DT_S = 1e-3
TAU_SCALE_NM = 1.0  # a = ±1 is ±1 N m at the joint; the boards' limit is 2.7 N m
EPISODE_S = 2.0
POS_SIGMA_M, POS_WIDE_SIGMA_M, VEL_SIGMA_M_S, LEFT_SIGMA_RAD = 0.02, 0.10, 0.3, 0.2
W_WIDE, W_VEL, W_LEFT, W_EFFORT, W_SMOOTH = 0.5, 0.3, 0.3, 0.02, 0.05
Q_NOISE_RAD, V_NOISE_RAD_S = 0.03, 0.1


@functools.cache
def _physics():
    mj_step = load_mj_step()

    @numba.njit(parallel=True, nogil=True)
    def step_all(m_addr, d_addrs, n_sub):
        # Separate mjData per environment, one shared mjModel: safe to step side by side on both cores.
        for i in numba.prange(d_addrs.shape[0]):
            for _ in range(n_sub):
                mj_step(m_addr, d_addrs[i])

    return step_all


class CircleEnv:
    """n_envs copies stepped together; step() resets finished ones and returns the next observations."""

    def __init__(self, n_envs: int, seed: int, radius_m: float = 0.04, frequency_hz: float = 1.0, plane: str = "xz"):
        import pinocchio as pin

        self._pin = pin
        self.n = n_envs
        self.profile = PlantProfile("nominal")
        self.model = build_model(self.profile, timestep_s=PHYSICS_DT_S)
        self.datas = [mujoco.MjData(self.model) for _ in range(n_envs)]
        self.d_addrs = np.array([d._address for d in self.datas], dtype=np.int64)
        self.n_sub = int(round(1.0 / (POLICY_HZ * PHYSICS_DT_S)))
        self.pin_model = pinocchio_model()
        self.pin_data = self.pin_model.createData()
        self.fid = self.pin_model.getFrameId(RIGHT_FOOT_FRAME)
        self.reference = CircleReference.through_home_foot(radius_m, frequency_hz, plane, model=self.pin_model)
        self.rng = np.random.default_rng(seed)
        self.t_s = np.zeros(n_envs)
        self.a_prev = np.zeros((n_envs, N_JOINTS))
        self.step_physics = _physics()
        for i in range(n_envs):
            self._reset(i)

    def _reset(self, i: int) -> None:
        d = self.datas[i]
        mujoco.mj_resetData(self.model, d)
        q = Q_HOME_RAD + self.rng.uniform(-Q_NOISE_RAD, Q_NOISE_RAD, N_JOINTS)
        d.qpos[:] = home_qpos(self.profile, q)
        d.qvel[:N_JOINTS] = self.rng.uniform(-V_NOISE_RAD_S, V_NOISE_RAD_S, N_JOINTS)
        self.t_s[i] = 0.0
        self.a_prev[i] = 0.0

    def x(self, i: int) -> np.ndarray:
        d = self.datas[i]
        return np.concatenate([d.qpos[:N_JOINTS], d.qvel[:N_JOINTS]])

    def observations(self) -> np.ndarray:
        return np.stack([observation(self.x(i), self.t_s[i], self.reference) for i in range(self.n)])

    def foot_errors(self, i: int) -> tuple[float, float]:
        pin = self._pin
        x = self.x(i)
        pin.forwardKinematics(self.pin_model, self.pin_data, x[:N_JOINTS], x[N_JOINTS:])
        pin.updateFramePlacement(self.pin_model, self.pin_data, self.fid)
        p = self.pin_data.oMf[self.fid].translation
        pdot = pin.getFrameVelocity(self.pin_model, self.pin_data, self.fid, pin.LOCAL_WORLD_ALIGNED).linear
        ref = self.reference.sample(self.t_s[i])
        return float(np.linalg.norm(p - ref[0])), float(np.linalg.norm(pdot - ref[1]))

    def step(self, actions: np.ndarray):
        """(obs, reward, done, info) with info = position errors [m]; done envs are reset in obs."""
        a = np.clip(actions, -1.0, 1.0)
        for i, d in enumerate(self.datas):
            d.ctrl[:] = TAU_SCALE_NM * a[i]
        self.step_physics(self.model._address, self.d_addrs, self.n_sub)
        self.t_s += 1.0 / POLICY_HZ
        reward = np.zeros(self.n)
        done = np.zeros(self.n, dtype=bool)
        pos_err = np.zeros(self.n)
        for i in range(self.n):
            e_p, e_v = self.foot_errors(i)
            pos_err[i] = e_p
            dq_left = self.datas[i].qpos[:3] - Q_HOME_RAD[:3]
            da = a[i] - self.a_prev[i]
            reward[i] = (np.exp(-(e_p / POS_SIGMA_M) ** 2) + W_WIDE * np.exp(-(e_p / POS_WIDE_SIGMA_M) ** 2)
                         + W_VEL * np.exp(-(e_v / VEL_SIGMA_M_S) ** 2)
                         + W_LEFT * np.exp(-float(dq_left @ dq_left) / LEFT_SIGMA_RAD ** 2)
                         - W_EFFORT * float(a[i] @ a[i]) - W_SMOOTH * float(da @ da))  # fmt: skip
            self.a_prev[i] = a[i]
            diverged = not np.all(np.isfinite(self.datas[i].qvel)) or np.abs(self.datas[i].qvel).max() > 50.0
            if diverged:
                reward[i] -= 10.0
            if diverged or self.t_s[i] >= EPISODE_S - 1e-9:
                done[i] = True
                self._reset(i)
        return self.observations(), reward, done, pos_err

