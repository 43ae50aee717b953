"""A user's controller, written outside vhfi: joint-space PD with gravity compensation, for any fixed-base
robot file (Solo-12's four legs, Bolt's one).

    τ = g(q) + Kp (q*(t) − q) + Kd (q̇*(t) − v)

q*(t) puts each of the robot's task frames (Solo-12: its four feet; Bolt: the right foot) on vhfi's circle
through that frame, solved once by inverse kinematics at start-up on the three joints that move the frame;
the other joints hold the home posture. The controller gives its own Jacobian, exactly:

    ∂τ/∂q = ∂g/∂q − Kp·I,   ∂τ/∂v = −Kd·I

(q* depends on t only). vhfi takes that A as it is (jacobian_source "controller"). Drop `evaluate` and keep
`torque`, and vhfi derives A by finite differences instead.

Run it: see README.md in this folder.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import pinocchio_model

# The run's Kp is the task-space gain of vhfi's ID controller [1/s^2]; this controller maps it to a joint
# stiffness, so that one --kp sweep means "stiffer" for both.
JOINT_KP_PER_TASK_KP = 4e-3  # [N m/rad per 1/s^2]: Kp 1000 -> 4 N m/rad
KD_PER_KP_S = 0.02  # [s] Kd = KD_PER_KP_S * Kp
IK_SAMPLES = 400  # q* over one period of the circle
IK_TOLERANCE_M = 1e-10  # [m]


class JointPD:
    name = "joint_pd"

    def __init__(self, cfg):
        self.rate_hz = cfg.controller_rate_hz
        self.robot = cfg.robot_file  # the run's robot file: its joints, home posture and task frames
        self.n = self.robot.n_joints
        self.model = pinocchio_model(cfg.urdf_path, robot=self.robot)
        self.data = self.model.createData()
        # A parameter of this controller's own: [run.controller_params] or --controller-param k=v.
        self.kp = cfg.param("joint_kp_per_task_kp", JOINT_KP_PER_TASK_KP) * cfg.kp
        self.kd = KD_PER_KP_S * self.kp
        references = CircleReference.for_task_frames(self.robot, cfg.radius_m, cfg.frequency_hz, cfg.plane,
                                                     model=self.model)  # fmt: skip
        self.period_s = 1.0 / cfg.frequency_hz
        self.q_star = self._solve_ik(references)  # (IK_SAMPLES, n), one period

    def _leg(self, frame_id: int) -> list[int]:
        """The joint-vector indices of the joints that move a frame (a leg, on a fixed base)."""
        joint = self.model.frames[frame_id].parentJoint
        return [self.model.joints[j].idx_v for j in self.model.supports[joint] if j > 0]

    def _solve_ik(self, references) -> np.ndarray:
        legs = []
        for frame, reference in zip(self.robot.task_frames, references):
            fid = self.model.getFrameId(frame)
            legs.append((frame, fid, self._leg(fid), reference))
        q = np.array(self.robot.home_rad)
        out = np.empty((IK_SAMPLES, self.n))
        for i in range(IK_SAMPLES):  # each sample warm-started from the previous one
            for frame, fid, leg, reference in legs:
                target = reference.position_m(i * self.period_s / IK_SAMPLES)
                for _ in range(20):  # Newton steps on this leg's joints
                    pin.framesForwardKinematics(self.model, self.data, q)
                    error = target - self.data.oMf[fid].translation
                    if np.linalg.norm(error) < IK_TOLERANCE_M:
                        break
                    J = pin.computeFrameJacobian(self.model, self.data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3, leg]
                    q[leg] += np.linalg.solve(J, error)
                else:
                    raise ValueError(f"joint_pd: no joint angles put {frame} on its circle at sample {i} "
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
        q, v = x[: self.n], x[self.n :]
        q_ref, qd_ref = self._reference(t_s)
        g = pin.computeGeneralizedGravity(self.model, self.data, q)
        return g + self.kp * (q_ref - q) + self.kd * (qd_ref - v)

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        tau = self.torque(t_s, x)
        A = np.zeros((n, 2 * n))
        A[:, :n] = pin.computeGeneralizedGravityDerivatives(self.model, self.data, x[:n])
        A[:, :n] -= self.kp * np.eye(n)
        A[:, n:] = -self.kd * np.eye(n)
        return tau, A
