"""A user's controller, written outside vhfi: joint-space PD with gravity compensation.

    τ = g(q) + Kp (q*(t) − q) + Kd (q̇*(t) − v)

q*(t) is the right leg's joint trajectory that puts its foot on vhfi's foot circle, solved once by inverse
kinematics at start-up; the left leg holds its home posture. The controller gives its own Jacobian, exactly:

    ∂τ/∂q = ∂g/∂q − Kp·I,   ∂τ/∂v = −Kd·I

(q* depends on t only). vhfi takes that A as it is (jacobian_source "controller"). Drop `evaluate` and keep
`torque`, and vhfi derives A by finite differences instead.

Run it: see README.md in this folder.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import N_JOINTS, Q_HOME_RAD, RIGHT_FOOT_FRAME, pinocchio_model

# The run's Kp is the task-space gain of vhfi's ID controller [1/s^2]; this controller maps it to a joint
# stiffness, so that one --kp sweep means "stiffer" for both.
JOINT_KP_PER_TASK_KP = 4e-3  # [N m/rad per 1/s^2]: Kp 1000 -> 4 N m/rad
KD_PER_KP_S = 0.02  # [s] Kd = KD_PER_KP_S * Kp
IK_SAMPLES = 400  # q* over one period of the circle
IK_TOLERANCE_M = 1e-10  # [m]
RIGHT_LEG = slice(3, 6)  # FR_HAA, FR_HFE, FR_KFE in the joint vector


class JointPD:
    name = "joint_pd"

    def __init__(self, cfg):
        self.rate_hz = cfg.controller_rate_hz
        self.model = pinocchio_model(cfg.urdf_path)
        self.data = self.model.createData()
        # A parameter of this controller's own: [run.controller_params] or --controller-param k=v.
        self.kp = cfg.param("joint_kp_per_task_kp", JOINT_KP_PER_TASK_KP) * cfg.kp
        self.kd = KD_PER_KP_S * self.kp
        reference = CircleReference.through_home_foot(cfg.radius_m, cfg.frequency_hz, cfg.plane, model=self.model)
        self.period_s = 1.0 / cfg.frequency_hz
        self.q_star = self._solve_ik(reference)  # (IK_SAMPLES, N_JOINTS), one period

    def _solve_ik(self, reference: CircleReference) -> np.ndarray:
        fid = self.model.getFrameId(RIGHT_FOOT_FRAME)
        q = Q_HOME_RAD.copy()
        out = np.empty((IK_SAMPLES, N_JOINTS))
        for i in range(IK_SAMPLES):
            target = reference.position_m(i * self.period_s / IK_SAMPLES)
            for _ in range(20):  # Newton steps, warm-started from the previous sample
                pin.framesForwardKinematics(self.model, self.data, q)
                error = target - self.data.oMf[fid].translation
                if np.linalg.norm(error) < IK_TOLERANCE_M:
                    break
                J = pin.computeFrameJacobian(self.model, self.data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3, RIGHT_LEG]
                q[RIGHT_LEG] += np.linalg.solve(J, error)
            else:
                raise ValueError(f"joint_pd: no joint angles put the foot on the circle at sample {i} "
                                 f"(left {np.linalg.norm(error):.2e} m away): is the circle within reach?")
            out[i] = q
        return out

    def _reference(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """q*(t) and q̇*(t), linear between the IK samples."""
        s = (t_s % self.period_s) / self.period_s * IK_SAMPLES
        i = int(s) % IK_SAMPLES
        j = (i + 1) % IK_SAMPLES
        w = s - int(s)
        q = (1.0 - w) * self.q_star[i] + w * self.q_star[j]
        qd = (self.q_star[j] - self.q_star[i]) * IK_SAMPLES / self.period_s
        return q, qd

    def torque(self, t_s: float, x: np.ndarray) -> np.ndarray:
        q, v = x[:N_JOINTS], x[N_JOINTS:]
        q_ref, qd_ref = self._reference(t_s)
        g = pin.computeGeneralizedGravity(self.model, self.data, q)
        return g + self.kp * (q_ref - q) + self.kd * (qd_ref - v)

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tau = self.torque(t_s, x)
        A = np.zeros((N_JOINTS, 2 * N_JOINTS))
        A[:, :N_JOINTS] = pin.computeGeneralizedGravityDerivatives(self.model, self.data, x[:N_JOINTS])
        A[:, :N_JOINTS] -= self.kp * np.eye(N_JOINTS)
        A[:, N_JOINTS:] = -self.kd * np.eye(N_JOINTS)
        return tau, A
