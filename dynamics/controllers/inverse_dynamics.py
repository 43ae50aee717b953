"""The paper's ID controller: right-foot circle tracking, left-leg posture, exact A = ∂τ/∂x."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from vhfi.dynamics.errors import ConfigError, ModelError
from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import JOINT_NAMES, N_JOINTS, N_STATE, Q_HOME_RAD, RIGHT_FOOT_FRAME, pinocchio_model

KD_RULES: dict[str, str] = {
    "paper": "Kd = sqrt(2 Kp), as in the paper (damping ratio 0.707, not critical)",
    "critical": "Kd = 2 sqrt(Kp), true critical damping of a* = -Kp e - Kd ė",
}

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# Each leg's joints are contiguous in JOINT_NAMES; slices keep numpy on views, not copies.
_LEFT = slice(JOINT_NAMES.index("FL_HAA"), JOINT_NAMES.index("FL_KFE") + 1)
_RIGHT = slice(JOINT_NAMES.index("FR_HAA"), JOINT_NAMES.index("FR_KFE") + 1)
if JOINT_NAMES[_LEFT] != ("FL_HAA", "FL_HFE", "FL_KFE") or JOINT_NAMES[_RIGHT] != ("FR_HAA", "FR_HFE", "FR_KFE"):
    raise ModelError(f"inverse dynamics expects each leg's joints contiguous in JOINT_NAMES, got {JOINT_NAMES}")


class SingularFootJacobianError(ConfigError):
    """The right foot's 3x3 Jacobian is (near) singular, so a* is undefined; carries q and the condition."""

    def __init__(self, q_rad: np.ndarray, condition: float, max_condition: float) -> None:
        self.q_rad = np.array(q_rad)
        self.condition = condition
        self.max_condition = max_condition
        super().__init__(
            f"right-foot Jacobian is singular at q = {np.array2string(self.q_rad, precision=4)} rad: "
            f"condition number ~{condition:.3g} exceeds max_jacobian_condition = {max_condition:.3g}; "
            "keep the right knee bent (Q_HOME_RAD bends it by 0.8 rad) or shrink the reference circle"
        )


def kd_from_rule(kp: float, kd_rule: str) -> float:
    """Derivative gain [1/s] from kp [1/s^2]: 'paper' sqrt(2 kp), 'critical' 2 sqrt(kp)."""
    if kd_rule == "paper":
        return math.sqrt(2.0 * kp)
    if kd_rule == "critical":
        return 2.0 * math.sqrt(kp)
    raise ConfigError(f"kd_rule must be one of {', '.join(repr(r) for r in KD_RULES)}, got {kd_rule!r}")


class InverseDynamicsController:
    """τ = RNEA(q, v, a*): the right foot tracks p*(t) in task space, the left leg holds q_posture.

    One instance owns one pinocchio Data and work buffers: call it from one thread.
    """

    name = "inverse_dynamics"

    def __init__(
        self,
        kp: float,  # [1/s^2]
        kd_rule: str = "paper",
        reference: CircleReference | None = None,
        q_posture: np.ndarray = Q_HOME_RAD,  # [rad], JOINT_NAMES order; only the left leg's entries are used
        rate_hz: float = 500.0,
        *,
        max_jacobian_condition: float = 1e4,
        model=None,
    ) -> None:
        if not _is_finite_positive(kp):
            raise ConfigError(f"kp must be a finite number > 0 [1/s^2], got {kp!r}")
        if not _is_finite_positive(rate_hz):
            raise ConfigError(f"rate_hz must be a finite number > 0 [Hz], got {rate_hz!r}")
        if not _is_finite_positive(max_jacobian_condition):
            raise ConfigError(f"max_jacobian_condition must be a finite number > 0, got {max_jacobian_condition!r}")
        self._kp = float(kp)
        self._kd = kd_from_rule(self._kp, kd_rule)
        self._kd_rule = kd_rule
        self._rate_hz = float(rate_hz)
        self._max_condition = float(max_jacobian_condition)
        q_posture = np.array(q_posture, dtype=float)
        if q_posture.shape != (N_JOINTS,) or not np.all(np.isfinite(q_posture)):
            raise ConfigError(
                f"q_posture must be {N_JOINTS} finite angles [rad] in order {JOINT_NAMES}, got {q_posture!r}"
            )
        q_posture.setflags(write=False)
        self._q_posture = q_posture

        self._model = model if model is not None else pinocchio_model()
        self._data = self._model.createData()  # the only Data; every pass below reuses it
        if self._model.nv != N_JOINTS:
            raise ConfigError(f"model must have nv = {N_JOINTS} (fixed-base Bolt), got nv = {self._model.nv}")
        if not self._model.existFrame(RIGHT_FOOT_FRAME):
            raise ModelError(f"model has no frame {RIGHT_FOOT_FRAME!r}; the ID controller tracks that foot")
        if reference is None:
            reference = CircleReference.through_home_foot(model=self._model)
        if not isinstance(reference, CircleReference):
            raise ConfigError(f"reference must be a CircleReference or None, got {type(reference).__name__}")
        self._reference = reference
        frame_id = self._model.getFrameId(RIGHT_FOOT_FRAME)
        self._frame_id = frame_id
        self._joint_id = self._model.frames[frame_id].parentJoint
        self._placement = self._model.frames[frame_id].placement

        self._check_legs_decoupled()

        # Work buffers and constants, allocated once: evaluate() runs at rate_hz.
        self._a_probe = np.zeros(N_JOINTS)
        self._a_star = np.zeros(N_JOINTS)
        self._ref_gains = np.array([self._kp, self._kd, 1.0])  # rows of sample(): p*, ṗ*, p̈*
        K = np.hstack((self._kp * np.eye(N_JOINTS), self._kd * np.eye(N_JOINTS)))  # a* = −K x + ...
        self._K_left = K[_LEFT].copy()
        self._K_right = K[_RIGHT].copy()
        self._a_bias_left = self._kp * q_posture[_LEFT]
        self._minus_da_star_dx = K.copy()  # right rows are rewritten every evaluate()
        self._tril = np.tril_indices(N_JOINTS, -1)
        self._mirror_mass_matrix = self._rnea_derivatives_leave_lower_triangle_empty()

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
        return self._reference

    @property
    def q_posture(self) -> np.ndarray:
        """Posture held by the left leg [rad] (read-only)."""
        return self._q_posture

    @property
    def model(self):
        """The Pinocchio model the controller uses (do not mutate)."""
        return self._model

    def __repr__(self) -> str:
        return (
            f"InverseDynamicsController(kp={self._kp:g} [1/s^2], kd={self._kd:g} [1/s] ({self._kd_rule!r} rule), "
            f"rate_hz={self._rate_hz:g}, reference={self._reference!r})"
        )

    # -- controller --------------------------------------------------------------
    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(τ (6,) [Nm], A = ∂τ/∂x (6, 12)) at time t_s and state x = (q [rad], v [rad/s])."""
        x = self._checked_state(x)
        q, v = x[:N_JOINTS], x[N_JOINTS:]
        J_inv = self._solve_a_star(t_s, x)
        model, data, a_star = self._model, self._data, self._a_star

        # Implicit function: F(q, v, a) = a_foot(q, v, a) + Kp p(q) + Kd ṗ(q, v) − (p̈* + Kp p* + Kd ṗ*)
        # vanishes at a = a*, and ∂F/∂a_R = J, so ∂a*_R/∂x = −J⁻¹ ∂F/∂x. The Kp J and Kd J parts of
        # ∂F/∂x give −J⁻¹ (Kp J, Kd J) = −(Kp I, Kd I): the same PD block K as the left leg's, so
        # ∂a*/∂x = −(K + [0; J⁻¹ D]) with D = (∂a_foot/∂q + Kd ∂ṗ/∂q, ∂a_foot/∂v).
        pin.computeForwardKinematicsDerivatives(model, data, q, v, a_star)
        dp_dot_dq, da_foot_dq, da_foot_dv, _ = pin.getPointClassicAccelerationDerivatives(
            model, data, self._joint_id, self._placement, _LWA
        )
        da_foot_dq += self._kd * dp_dot_dq  # fresh arrays from the binding: safe to modify
        minus_da_star_dx = self._minus_da_star_dx  # left rows hold K_L from __init__
        np.matmul(J_inv, np.concatenate((da_foot_dq, da_foot_dv), axis=1), out=minus_da_star_dx[_RIGHT])
        minus_da_star_dx[_RIGHT] += self._K_right

        dtau_dq, dtau_dv, M = pin.computeRNEADerivatives(model, data, q, v, a_star)
        tau = data.tau.copy()
        if self._mirror_mass_matrix:
            M[self._tril] = M.T[self._tril]
        # ∂τ/∂x = ∂RNEA/∂(q, v) + M ∂a*/∂x
        A = np.concatenate((dtau_dq, dtau_dv), axis=1)
        A -= M @ minus_da_star_dx
        return tau, A

    def torque(self, t_s: float, x: np.ndarray) -> np.ndarray:
        """τ alone [Nm]: one kinematics pass and one RNEA, for finite differences and plotting."""
        x = self._checked_state(x)
        self._solve_a_star(t_s, x)
        return pin.rnea(self._model, self._data, x[:N_JOINTS], x[N_JOINTS:], self._a_star).copy()

    def a_star(self, t_s: float, x: np.ndarray) -> np.ndarray:
        """Commanded joint acceleration a* [rad/s^2] (a new array)."""
        self._solve_a_star(t_s, self._checked_state(x))
        return self._a_star.copy()

    # -- internals ---------------------------------------------------------------
    def _checked_state(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=float)  # pinocchio wants contiguous q and v views
        if x.shape != (N_STATE,):
            raise ConfigError(
                f"x must have shape ({N_STATE},) = (q [rad], v [rad/s]) in order {JOINT_NAMES}, got {x.shape}"
            )
        # One dot product instead of isfinite().all(): NaN/inf (or absurd > 1e150) make it non-finite.
        if not math.isfinite(x @ x):
            raise ConfigError(f"x must be finite, got {x!r}")
        return x

    def _solve_a_star(self, t_s: float, x: np.ndarray) -> np.ndarray:
        """Fill self._a_star and return J⁻¹, the inverse of the right leg's 3x3 foot Jacobian."""
        model, data, frame_id = self._model, self._data, self._frame_id
        q, v = x[:N_JOINTS], x[N_JOINTS:]
        # With joint acceleration Kd v the foot's classical acceleration is Kd J v + J̇v: the
        # damping and drift terms of the task law from one kinematics pass.
        np.multiply(v, self._kd, out=self._a_probe)
        pin.forwardKinematics(model, data, q, v, self._a_probe)
        pin.computeJointJacobians(model, data)
        J = pin.getFrameJacobian(model, data, frame_id, _LWA)[:3, _RIGHT]
        J_inv = self._checked_inverse(J, q)
        p_m = pin.updateFramePlacement(model, data, frame_id).translation
        kd_Jv_plus_drift = pin.getFrameClassicalAcceleration(model, data, frame_id, _LWA).linear
        # J a*_R = p̈* + Kp (p* − p) + Kd (ṗ* − J v) − J̇v   (the paper's task-space law)
        rhs = self._ref_gains @ self._reference.sample(t_s)
        rhs -= self._kp * p_m
        rhs -= kd_Jv_plus_drift
        a_star = self._a_star
        a_star[_RIGHT] = J_inv @ rhs
        # a*_L = Kp (q_posture_L − q_L) − Kd v_L
        np.subtract(self._a_bias_left, self._K_left @ x, out=a_star[_LEFT])
        return J_inv

    def _rnea_derivatives_leave_lower_triangle_empty(self) -> bool:
        """Pinocchio's C++ fills only M's upper triangle; some bindings mirror it. Probe once."""
        data = self._model.createData()
        data.M[:] = 0.0
        q = np.array(self._q_posture) + 0.1
        _, _, M = pin.computeRNEADerivatives(self._model, data, q, np.ones(N_JOINTS), np.ones(N_JOINTS))
        upper = np.triu_indices(N_JOINTS, 1)
        return not np.array_equal(M[upper], M.T[upper])

    def _check_legs_decoupled(self) -> None:
        """evaluate() relies on the right foot not moving with the left leg's joints (fixed base)."""
        supports = {self._model.names[j] for j in self._model.supports[self._joint_id]}
        shared = sorted(supports & set(JOINT_NAMES[_LEFT]))
        if shared:
            raise ModelError(f"{RIGHT_FOOT_FRAME} moves with left-leg joints {shared}; expected a fixed-base Bolt")

    def _checked_inverse(self, J: np.ndarray, q: np.ndarray) -> np.ndarray:
        J_inv, condition = _inverse_3x3(J)
        if not condition <= self._max_condition:
            raise SingularFootJacobianError(q, condition, self._max_condition)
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
