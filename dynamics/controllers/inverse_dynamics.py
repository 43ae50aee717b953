"""The paper's ID controller, on any fixed-base robot file: each task frame tracks a circle, the other joints
hold the home posture, exact A = ∂τ/∂x. Bolt's case is the paper's: the right foot's circle, the left leg's
posture."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin

from vhfi.dynamics.errors import ConfigError, ModelError
from vhfi.dynamics.fixed_order import matmul
from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import BOLT, RIGHT_FOOT_FRAME, pinocchio_model
from vhfi.dynamics.robot_file import RobotFile

KD_RULES: dict[str, str] = {
    "paper": "Kd = sqrt(2 Kp), as in the paper (damping ratio 0.707, not critical)",
    "critical": "Kd = 2 sqrt(Kp), true critical damping of a* = -Kp e - Kd ė",
}

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
TASK_JOINTS = 3  # a task frame's position (3 coordinates) is solved by the 3 joints that move it


class SingularFootJacobianError(ConfigError):
    """A task frame's 3x3 Jacobian is (near) singular, so a* is undefined; carries q and the condition."""

    def __init__(self, q_rad: np.ndarray, condition: float, max_condition: float, frame: str = RIGHT_FOOT_FRAME) -> None:
        self.q_rad = np.array(q_rad)
        self.condition = condition
        self.max_condition = max_condition
        self.frame = frame
        super().__init__(
            f"{frame} Jacobian is singular at q = {np.array2string(self.q_rad, precision=4)} rad: "
            f"condition number ~{condition:.3g} exceeds max_jacobian_condition = {max_condition:.3g}; "
            "keep the knee bent (the home posture bends it) or shrink the reference circle"
        )


@dataclasses.dataclass(frozen=True)
class TaskLeg:
    """One task frame, the joints that move it (contiguous in x's joint order) and its reference."""

    frame: str
    frame_id: int
    joint_id: int  # the frame's parent joint
    placement: pin.SE3  # the frame in its parent joint
    joints: slice  # into q (and into v, shifted by n)
    reference: CircleReference


def kd_from_rule(kp: float, kd_rule: str) -> float:
    """Derivative gain [1/s] from kp [1/s^2]: 'paper' sqrt(2 kp), 'critical' 2 sqrt(kp)."""
    if kd_rule == "paper":
        return math.sqrt(2.0 * kp)
    if kd_rule == "critical":
        return 2.0 * math.sqrt(kp)
    raise ConfigError(f"kd_rule must be one of {', '.join(repr(r) for r in KD_RULES)}, got {kd_rule!r}")


class InverseDynamicsController:
    """τ = RNEA(q, v, a*): each task frame tracks its p*(t) in task space, the other joints hold q_posture.

    One instance owns one pinocchio Data and work buffers: call it from one thread.
    """

    name = "inverse_dynamics"

    def __init__(
        self,
        kp: float,  # [1/s^2]
        kd_rule: str = "paper",
        reference: CircleReference | None = None,
        q_posture: np.ndarray | None = None,  # [rad], joint order; only the posture joints' entries are used
        rate_hz: float = 500.0,
        *,
        max_jacobian_condition: float = 1e4,
        model=None,
        robot: RobotFile | None = None,  # Bolt when None
        references: tuple[CircleReference, ...] | None = None,  # one per task frame; reference= for one frame
    ) -> None:
        if not _is_finite_positive(kp):
            raise ConfigError(f"kp must be a finite number > 0 [1/s^2], got {kp!r}")
        if not _is_finite_positive(rate_hz):
            raise ConfigError(f"rate_hz must be a finite number > 0 [Hz], got {rate_hz!r}")
        if not _is_finite_positive(max_jacobian_condition):
            raise ConfigError(f"max_jacobian_condition must be a finite number > 0, got {max_jacobian_condition!r}")
        self._robot = robot = BOLT if robot is None else robot
        n = self._n = robot.n_joints
        self._kp = float(kp)
        self._kd = kd_from_rule(self._kp, kd_rule)
        self._kd_rule = kd_rule
        self._rate_hz = float(rate_hz)
        self._max_condition = float(max_jacobian_condition)
        q_posture = np.array(robot.home_rad if q_posture is None else q_posture, dtype=float)
        if q_posture.shape != (n,) or not np.all(np.isfinite(q_posture)):
            raise ConfigError(
                f"q_posture must be {n} finite angles [rad] in order {robot.joints}, got {q_posture!r}"
            )
        q_posture.setflags(write=False)
        self._q_posture = q_posture

        self._model = model if model is not None else pinocchio_model(robot=robot)
        self._data = self._model.createData()  # the only Data; every pass below reuses it
        if self._model.nv != n:
            raise ConfigError(f"model must have nv = {n} (fixed-base {robot.name}), got nv = {self._model.nv}")
        self._legs = self._task_legs(self._references(reference, references))
        self._J_invs: list[np.ndarray] = [np.eye(TASK_JOINTS)] * len(self._legs)
        in_legs = {j for leg in self._legs for j in range(leg.joints.start, leg.joints.stop)}
        self._posture = np.array([j for j in range(n) if j not in in_legs], dtype=np.int64)

        # Work buffers and constants, allocated once: evaluate() runs at rate_hz.
        self._a_probe = np.zeros(n)
        self._a_star = np.zeros(n)
        self._ref_gains = np.array([self._kp, self._kd, 1.0])  # rows of sample(): p*, ṗ*, p̈*
        K = np.hstack((self._kp * np.eye(n), self._kd * np.eye(n)))  # a* = −K x + ...
        self._K_posture = K[self._posture].copy()
        self._K_legs = [K[leg.joints].copy() for leg in self._legs]
        self._a_bias_posture = self._kp * q_posture[self._posture]
        self._minus_da_star_dx = K.copy()  # task rows are rewritten every evaluate()
        self._tril = np.tril_indices(n, -1)
        self._mirror_mass_matrix = self._rnea_derivatives_leave_lower_triangle_empty()

    def _references(self, reference, references) -> tuple[CircleReference, ...]:
        frames = self._robot.task_frames
        if reference is not None and references is not None:
            raise ConfigError("give reference (one task frame) or references (one per task frame), not both")
        if references is None:
            if reference is None:
                references = tuple(CircleReference.through_home_frame(f, self._robot, model=self._model) for f in frames)
            else:
                references = (reference,)
        references = tuple(references)
        if len(references) != len(frames):
            raise ConfigError(f"robot {self._robot.name} has {len(frames)} task frames {frames}; got "
                              f"{len(references)} references")  # fmt: skip
        for r in references:
            if not isinstance(r, CircleReference):
                raise ConfigError(f"reference must be a CircleReference or None, got {type(r).__name__}")
        return references

    def _task_legs(self, references: tuple[CircleReference, ...]) -> tuple[TaskLeg, ...]:
        """Each task frame with the joints that move it; evaluate() relies on them being 3, contiguous, and
        moving no other task frame (a fixed base)."""
        model, legs, taken = self._model, [], set()
        for frame, reference in zip(self._robot.task_frames, references):
            if not model.existFrame(frame):
                raise ModelError(f"model has no frame {frame!r}; the ID controller tracks that frame")
            frame_id = model.getFrameId(frame)
            joint_id = model.frames[frame_id].parentJoint
            columns = sorted(model.joints[j].idx_v for j in model.supports[joint_id] if j > 0)
            if len(columns) != TASK_JOINTS or columns != list(range(columns[0], columns[0] + TASK_JOINTS)):
                names = [model.names[j] for j in model.supports[joint_id] if j > 0]
                raise ModelError(f"{frame} is moved by joints {names}; the ID controller needs {TASK_JOINTS} "
                                 "joints, contiguous in the robot file's joint order")  # fmt: skip
            shared = sorted(taken & set(columns))
            if shared:
                raise ModelError(f"{frame} moves with joints {[model.names[j + 1] for j in shared]} of another task "
                                 "frame; expected a fixed base with one leg per task frame")  # fmt: skip
            taken |= set(columns)
            legs.append(TaskLeg(frame, frame_id, joint_id, model.frames[frame_id].placement,
                                slice(columns[0], columns[0] + TASK_JOINTS), reference))  # fmt: skip
        return tuple(legs)

    # -- read-only configuration -------------------------------------------------
    @property
    def kp(self) -> float:
        """Proportional gain [1/s^2]."""
        return self._kp

    @property
    def kd(self) -> float:
        """Derivative gain [1/s], from kd_rule."""
        return self._kd

    @property
    def kd_rule(self) -> str:
        return self._kd_rule

    @property
    def rate_hz(self) -> float:
        return self._rate_hz

    @property
    def reference(self) -> CircleReference:
        """The first task frame's reference (Bolt's right foot)."""
        return self._legs[0].reference

    @property
    def references(self) -> tuple[CircleReference, ...]:
        """One per task frame, in the robot file's order."""
        return tuple(leg.reference for leg in self._legs)

    @property
    def robot(self) -> RobotFile:
        return self._robot

    @property
    def q_posture(self) -> np.ndarray:
        """Posture held by the joints outside the task legs [rad] (read-only)."""
        return self._q_posture

    @property
    def model(self):
        """The Pinocchio model the controller uses (do not mutate)."""
        return self._model

    def __repr__(self) -> str:
        return (
            f"InverseDynamicsController(kp={self._kp:g} [1/s^2], kd={self._kd:g} [1/s] ({self._kd_rule!r} rule), "
            f"rate_hz={self._rate_hz:g}, references={self.references!r})"
        )

    # -- controller --------------------------------------------------------------
    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(τ (n,) [Nm], A = ∂τ/∂x (n, 2n)) at time t_s and state x = (q [rad], v [rad/s])."""
        x = self._checked_state(x)
        n = self._n
        q, v = x[:n], x[n:]
        self._solve_a_star(t_s, x)
        model, data, a_star = self._model, self._data, self._a_star

        # Implicit function, per task frame: F(q, v, a) = a_foot(q, v, a) + Kp p(q) + Kd ṗ(q, v) − (p̈* + Kp p* +
        # Kd ṗ*) vanishes at a = a*, and ∂F/∂a_leg = J, so ∂a*_leg/∂x = −J⁻¹ ∂F/∂x. The Kp J and Kd J parts of
        # ∂F/∂x give −J⁻¹ (Kp J, Kd J) = −(Kp I, Kd I): the same PD block K as the posture joints', so
        # ∂a*/∂x = −(K + [J⁻¹ D; 0]) with D = (∂a_foot/∂q + Kd ∂ṗ/∂q, ∂a_foot/∂v).
        pin.computeForwardKinematicsDerivatives(model, data, q, v, a_star)
        minus_da_star_dx = self._minus_da_star_dx  # posture rows hold K from __init__
        for leg, J_inv, K_leg in zip(self._legs, self._J_invs, self._K_legs):
            dp_dot_dq, da_foot_dq, da_foot_dv, _ = pin.getPointClassicAccelerationDerivatives(
                model, data, leg.joint_id, leg.placement, _LWA
            )
            da_foot_dq += self._kd * dp_dot_dq  # fresh arrays from the binding: safe to modify
            matmul(J_inv, np.concatenate((da_foot_dq, da_foot_dv), axis=1), out=minus_da_star_dx[leg.joints])
            minus_da_star_dx[leg.joints] += K_leg

        dtau_dq, dtau_dv, M = pin.computeRNEADerivatives(model, data, q, v, a_star)
        tau = data.tau.copy()
        if self._mirror_mass_matrix:
            M[self._tril] = M.T[self._tril]
        # ∂τ/∂x = ∂RNEA/∂(q, v) + M ∂a*/∂x
        A = np.concatenate((dtau_dq, dtau_dv), axis=1)
        A -= matmul(M, minus_da_star_dx)
        return tau, A

    def torque_rate(self, t_s: float, x: np.ndarray) -> np.ndarray:
        """∂τ/∂t at fixed x [Nm/s]: how τ moves with the reference alone, for a law's time term.

        τ = RNEA(q, v, a*) depends on t only through a*, so ∂τ/∂t = M(q) ∂a*/∂t. On each task leg
        J a*_leg = p̈* + Kp (p* − p) + Kd (ṗ* − J v) − J̇v, so ∂a*_leg/∂t = J⁻¹ (p⃛* + Kd p̈* + Kp ṗ*); the
        posture joints' a* does not depend on t.
        """
        x = self._checked_state(x)
        self._solve_a_star(t_s, x)  # fills self._J_invs at this q
        da_star_dt = np.zeros(self._n)
        for leg, J_inv in zip(self._legs, self._J_invs):
            rows = leg.reference.sample(t_s)  # p*, ṗ*, p̈*
            rhs = leg.reference.jerk_m_s3(t_s) + self._kd * rows[2] + self._kp * rows[1]
            matmul(J_inv, rhs, out=da_star_dt[leg.joints])
        M = pin.crba(self._model, self._data, x[: self._n])
        M[self._tril] = M.T[self._tril]  # crba fills the upper triangle
        return matmul(M, da_star_dt)

    def torque(self, t_s: float, x: np.ndarray) -> np.ndarray:
        """τ alone [Nm]: one kinematics pass and one RNEA, for finite differences and plotting."""
        x = self._checked_state(x)
        self._solve_a_star(t_s, x)
        n = self._n
        return pin.rnea(self._model, self._data, x[:n], x[n:], self._a_star).copy()

    def a_star(self, t_s: float, x: np.ndarray) -> np.ndarray:
        """Commanded joint acceleration a* [rad/s^2] (a new array)."""
        self._solve_a_star(t_s, self._checked_state(x))
        return self._a_star.copy()

    # -- internals ---------------------------------------------------------------
    def _checked_state(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=float)  # pinocchio wants contiguous q and v views
        if x.shape != (2 * self._n,):
            raise ConfigError(
                f"x must have shape ({2 * self._n},) = (q [rad], v [rad/s]) in order {self._robot.joints}, got {x.shape}"
            )
        # One dot product instead of isfinite().all(): NaN/inf (or absurd > 1e150) make it non-finite.
        if not math.isfinite(x @ x):
            raise ConfigError(f"x must be finite, got {x!r}")
        return x

    def _solve_a_star(self, t_s: float, x: np.ndarray) -> None:
        """Fill self._a_star, and self._J_invs with the inverse of each task frame's 3x3 Jacobian."""
        model, data = self._model, self._data
        q, v = x[: self._n], x[self._n :]
        # With joint acceleration Kd v a frame's classical acceleration is Kd J v + J̇v: the
        # damping and drift terms of the task law from one kinematics pass.
        np.multiply(v, self._kd, out=self._a_probe)
        pin.forwardKinematics(model, data, q, v, self._a_probe)
        pin.computeJointJacobians(model, data)
        a_star = self._a_star
        for i, leg in enumerate(self._legs):
            J = pin.getFrameJacobian(model, data, leg.frame_id, _LWA)[:3, leg.joints]
            J_inv = self._checked_inverse(J, q, leg.frame)
            p_m = pin.updateFramePlacement(model, data, leg.frame_id).translation
            kd_Jv_plus_drift = pin.getFrameClassicalAcceleration(model, data, leg.frame_id, _LWA).linear
            # J a*_leg = p̈* + Kp (p* − p) + Kd (ṗ* − J v) − J̇v   (the paper's task-space law)
            rhs = matmul(leg.reference.sample(t_s).T, self._ref_gains)
            rhs -= self._kp * p_m
            rhs -= kd_Jv_plus_drift
            matmul(J_inv, rhs, out=a_star[leg.joints])
            self._J_invs[i] = J_inv
        # a*_posture = Kp (q_posture − q) − Kd v
        if self._posture.size:
            a_star[self._posture] = self._a_bias_posture - matmul(self._K_posture, x)

    def _rnea_derivatives_leave_lower_triangle_empty(self) -> bool:
        """Pinocchio's C++ fills only M's upper triangle; some bindings mirror it. Probe once."""
        n = self._n
        data = self._model.createData()
        data.M[:] = 0.0
        q = np.array(self._q_posture) + 0.1
        _, _, M = pin.computeRNEADerivatives(self._model, data, q, np.ones(n), np.ones(n))
        upper = np.triu_indices(n, 1)
        return not np.array_equal(M[upper], M.T[upper])

    def _checked_inverse(self, J: np.ndarray, q: np.ndarray, frame: str) -> np.ndarray:
        J_inv, condition = _inverse_3x3(J)
        if not condition <= self._max_condition:
            raise SingularFootJacobianError(q, condition, self._max_condition, frame)
        return J_inv


def _inverse_3x3(J: np.ndarray) -> tuple[np.ndarray, float]:
    """(J⁻¹, ‖J‖_F ‖J⁻¹‖_F) by the adjugate; plain floats beat np.linalg.inv twofold at 3x3."""
    (a, b, c), (d, e, f), (g, h, i) = J.tolist()
    c00, c01, c02 = e * i - f * h, c * h - b * i, b * f - c * e
    c10, c11, c12 = f * g - d * i, a * i - c * g, c * d - a * f
    c20, c21, c22 = d * h - e * g, b * g - a * h, a * e - b * d
    det = a * c00 + b * c10 + c * c20
    if det == 0.0:
        return np.full((3, 3), math.nan), math.inf
    s = 1.0 / det
    norm2_J = a * a + b * b + c * c + d * d + e * e + f * f + g * g + h * h + i * i
    norm2_adj = (
        c00 * c00 + c01 * c01 + c02 * c02 + c10 * c10 + c11 * c11 + c12 * c12 + c20 * c20 + c21 * c21 + c22 * c22
    )
    # The Frobenius product bounds cond_2 from above within a factor 3, without an SVD.
    condition = math.sqrt(norm2_J * norm2_adj) * abs(s)
    J_inv = np.array(((c00 * s, c01 * s, c02 * s), (c10 * s, c11 * s, c12 * s), (c20 * s, c21 * s, c22 * s)))
    return J_inv, condition


def _is_finite_positive(value: object) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return False
    return math.isfinite(value) and value > 0
