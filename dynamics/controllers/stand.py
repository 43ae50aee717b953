"""Standing on four feet: whole-body inverse dynamics tracking a base attitude, the feet held in contact.

The state is a floating robot's x = (θ, q, ω, v) (boards/state_layout.py): the IMU's attitude and angular
velocity, and the joints. The base position and linear velocity are not measured; they are estimated the way
a robot without motion capture does, from the legs, assuming that the feet stay where they stood (leg
odometry): the base position makes the feet's positions match their standing ones best (least squares), and
its linear velocity makes their velocities zero (least squares).

Then one solve of the free-floating dynamics M ν̇ + h = Sᵀ τ + J_cᵀ f, with J_c the feet's linear Jacobians:

1. the base's acceleration from PD on the attitude error (body frame, Log(Rᵀ R*)) and on the estimated base
   position (held at its standing one), with the reference's feedforward;
2. the joints' accelerations from the contact constraint J_c ν̇ + J̇_c ν = 0 (the feet do not accelerate);
3. the contact forces f from the six unactuated rows, the least-norm solution of J_c,baseᵀ f = M_b ν̇ + h_b;
   forces outside a friction cone (or pulling) are counted in `result()`, not corrected;
4. τ from the twelve actuated rows.

The attitude PD tracks yaw too, against the IMU's yaw, which drifts with its gyroscope's bias (about
0.2°/s with solo12-ground's estimates): over a run of seconds the base follows that drift a little, held by the
feet. A robot without a yaw reference would track roll and pitch only; this one keeps the full attitude so
that the feed-forward of any reference axis is exact.

The controller gives τ only: A = ∂τ/∂x comes from the controller API's fallback (central differences, θ moved
on SO(3)), which the run's JSON names as its jacobian_source.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from vhfi.boards import so3
from vhfi.dynamics.attitude_reference import AttitudeReference
from vhfi.dynamics.controllers.inverse_dynamics import kd_from_rule
from vhfi.dynamics.errors import ConfigError, ModelError
from vhfi.dynamics.robot_file import RobotFile, find_urdf
from vhfi.boards.state_layout import StateLayout

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
MIN_LEG_DETERMINANT_M3 = 1e-6  # a leg's 3x3 foot Jacobian below this is singular: straight, or folded flat


def floating_model(robot: RobotFile, urdf_path=None, armature_kgm2: float = 0.0):
    """The robot with a free-flyer base as a Pinocchio model, rotors' reflected inertia as armature."""
    try:
        model = pin.buildModelFromUrdf(str(find_urdf(robot, urdf_path)), pin.JointModelFreeFlyer())
    except Exception as exc:  # Pinocchio raises bare RuntimeErrors on parse failures
        raise ModelError(f"could not parse {robot.name}'s URDF: {exc}") from exc
    if tuple(model.names[2:]) != robot.joints:
        raise ModelError(f"the free-flyer model's joints {tuple(model.names[2:])} are not {robot.name}'s {robot.joints}")
    model.armature[6:] = armature_kgm2
    return model


def standing_base_height_m(model, robot: RobotFile) -> float:
    """The base height at which the lowest foot ball, level and at the standing posture, touches the ground."""
    data = model.createData()
    q = pin.neutral(model)
    q[7:] = robot.home_rad
    pin.framesForwardKinematics(model, data, q)
    lowest = min(data.oMf[model.getFrameId(f)].translation[2] for f in robot.ground.contact_frames)
    return robot.ground.foot_radius_m.value - lowest


class StandingController:
    """τ(x; t) for a floating robot standing on its contact frames, tracking an AttitudeReference."""

    name = "stand"

    def __init__(self, robot: RobotFile, kp: float, kd_rule: str = "paper", reference: AttitudeReference | None = None,
                 rate_hz: float = 500.0, model=None, friction_coefficient: float | None = None):  # fmt: skip
        if not robot.floating:
            raise ConfigError(f"controller 'stand' stands a floating robot on the ground; robot {robot.name!r} is on a "
                              "stand (use a robot file with [ground], e.g. solo12-ground)")  # fmt: skip
        if not (np.isfinite(kp) and kp > 0):
            raise ConfigError(f"kp must be a finite number > 0 [1/s^2], got {kp!r}")
        self.robot = robot
        self.rate_hz = float(rate_hz)
        self.kp, self.kd = float(kp), kd_from_rule(float(kp), kd_rule)
        self.reference = reference or AttitudeReference()
        self.state_layout = StateLayout(robot.n_joints, floating=True)
        self._model = model if model is not None else floating_model(robot)
        self._data = self._model.createData()
        self._feet = [self._model.getFrameId(f) for f in robot.ground.contact_frames]
        self._mu = robot.ground.friction_coefficient.value if friction_coefficient is None else friction_coefficient
        n = robot.n_joints
        self._q = pin.neutral(self._model)
        self._nu = np.zeros(self._model.nv)
        # The standing feet (world), and the base position the controller holds, from the standing posture.
        self._q[2] = standing_base_height_m(self._model, robot)
        self._q[7:] = robot.home_rad
        pin.framesForwardKinematics(self._model, self._data, self._q)
        self._feet_standing_m = np.array([self._data.oMf[f].translation for f in self._feet])
        self._base_standing_m = self._q[:3].copy()
        self._J_c = np.zeros((3 * len(self._feet), self._model.nv))
        self._nu_dot = np.zeros(self._model.nv)
        self._zero_nv = np.zeros(self._model.nv)
        legs = self._legs()
        self._leg_columns = np.array([[cols] * 3 for cols in legs])  # (legs, 3, 3) column index of J_c
        self._leg_rows = np.array([[[3 * i + r] * 3 for r in range(3)] for i in range(len(legs))])
        self._n = n
        self._cone_violations = 0
        self._evaluations = 0

    def torque(self, t_s: float, x: np.ndarray) -> np.ndarray:
        layout, model, data = self.state_layout, self._model, self._data
        x = np.asarray(x, dtype=float)
        if x.shape != (layout.n_state,):
            raise ConfigError(f"x must have shape ({layout.n_state},) = (θ, q, ω, v), got {x.shape}")
        quat = so3.exp(x[layout.theta])
        R = so3.matrix(quat)
        omega, v_joints = x[layout.omega], x[layout.v]
        q, nu = self._q, self._nu
        q[:3] = 0.0
        q[3:7] = (quat[1], quat[2], quat[3], quat[0])  # Pinocchio's quaternion is (x, y, z, w)
        q[7:] = x[layout.q]
        nu[:] = 0.0
        nu[3:6] = omega
        nu[6:] = v_joints

        # Leg odometry: where the base is, and how fast it moves, if the feet have not moved.
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        feet_from_base = np.array([data.oMf[f].translation for f in self._feet])
        p_base = np.mean(self._feet_standing_m - feet_from_base, axis=0)
        for i, f in enumerate(self._feet):
            self._J_c[3 * i:3 * i + 3] = pin.getFrameJacobian(model, data, f, _LWA)[:3]
        J_c = self._J_c
        # Each foot's Jacobian in the base's linear velocity is R: the least-squares base velocity is the mean.
        foot_v_without_base = (J_c[:, 3:] @ nu[3:]).reshape(-1, 3)
        v_lin_local = -R.T @ foot_v_without_base.mean(axis=0)
        nu[:3] = v_lin_local
        q[:3] = p_base

        # 1. The base's acceleration: attitude PD in the body frame, position PD in the world.
        ref = self.reference.sample(t_s)
        R_rel = R.T @ so3.matrix(ref.quat_wxyz)
        e_att = so3.log(_quat_of(R_rel))
        alpha = self.kp * e_att + self.kd * (R_rel @ ref.omega_rad_s - omega) + R_rel @ ref.alpha_rad_s2
        a_world = self.kp * (self._base_standing_m - p_base) - self.kd * (R @ v_lin_local)
        a_base = np.empty(6)  # spatial, base frame: the classical acceleration less ω × v
        a_base[:3] = R.T @ a_world - _cross(omega, v_lin_local)
        a_base[3:] = alpha

        # 2. The joints' accelerations: the feet do not accelerate (J_c ν̇ = −J̇_c ν), leg by leg.
        pin.forwardKinematics(model, data, q, nu, self._zero_nv)
        drift = np.concatenate([pin.getFrameClassicalAcceleration(model, data, f, _LWA).linear for f in self._feet])
        rhs = -drift - J_c[:, :6] @ a_base
        nu_dot = self._nu_dot
        nu_dot[:6] = a_base
        J_legs = J_c[self._leg_rows, self._leg_columns]  # (legs, 3, 3): each foot moves with its own leg only
        if np.any(np.abs(np.linalg.det(J_legs)) < MIN_LEG_DETERMINANT_M3):
            raise ModelError(f"a foot Jacobian is singular at q = {np.array2string(x[layout.q], precision=3)}: a "
                             "straight or folded leg")  # fmt: skip
        nu_dot[self._leg_columns[:, 0, :]] = np.linalg.solve(J_legs, rhs.reshape(-1, 3, 1))[..., 0]

        # 3. Contact forces from the unactuated rows (least norm); 4. τ from the actuated ones.
        tau_full = pin.rnea(model, data, q, nu, nu_dot)  # M ν̇ + h
        J_base = J_c[:, :6]
        forces = J_base @ np.linalg.solve(J_base.T @ J_base, tau_full[:6])
        self._count_cone(forces)
        return tau_full[6:] - J_c[:, 6:].T @ forces

    def _legs(self) -> list[np.ndarray]:
        """Each contact frame's three joint columns in ν: the leg that moves it (the feet's Jacobian is then
        block-diagonal in the joints)."""
        model, legs = self._model, []
        for frame in self._feet:
            joint = model.frames[frame].parentJoint
            cols = sorted(model.joints[j].idx_v for j in model.supports[joint] if j > 1)  # j = 1: the free base
            if len(cols) != 3:
                raise ModelError(f"{model.frames[frame].name} is moved by {len(cols)} joints; 'stand' needs 3 per foot")
            legs.append(np.array(cols))
        return legs

    def _count_cone(self, forces: np.ndarray) -> None:
        f = forces.reshape(-1, 3)
        outside = (f[:, 2] <= 0) | (np.hypot(f[:, 0], f[:, 1]) > self._mu * f[:, 2])
        self._evaluations += 1
        self._cone_violations += int(np.any(outside))

    def result(self) -> dict:
        """How many τ it evaluated (the Jacobian's finite-difference probes included: 61 per linearization) and
        in how many the contact forces left a friction cone or pulled on the ground."""
        return {"stand_torque_evaluations": self._evaluations, "stand_cone_violations": self._cone_violations}


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _quat_of(R: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of a rotation matrix."""
    quat = pin.Quaternion(R)
    return np.array([quat.w, quat.x, quat.y, quat.z])
