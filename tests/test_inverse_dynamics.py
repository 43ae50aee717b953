"""Inverse-dynamics controller: exact A = ∂τ/∂x, the task-space law, the reference, bad input."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from vhfi.dynamics.controllers.base import TorqueController, finite_difference_jacobian
from vhfi.dynamics.controllers.inverse_dynamics import (
    InverseDynamicsController,
    SingularFootJacobianError,
    kd_from_rule,
)
from vhfi.dynamics.controllers.timing import random_states_near_home
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import JOINT_NAMES, N_JOINTS, Q_HOME_RAD, RIGHT_FOOT_FRAME, pinocchio_model

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
LEFT = [JOINT_NAMES.index(n) for n in ("FL_HAA", "FL_HFE", "FL_KFE")]
RIGHT = [JOINT_NAMES.index(n) for n in ("FR_HAA", "FR_HFE", "FR_KFE")]
KP = 500.0  # [1/s^2]


@pytest.fixture(scope="module")
def model():
    return pinocchio_model()


def _foot_jacobian_and_position(model, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    data = model.createData()
    frame_id = model.getFrameId(RIGHT_FOOT_FRAME)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J = pin.getFrameJacobian(model, data, frame_id, LWA)[:3, RIGHT]
    return J, data.oMf[frame_id].translation.copy()


def _foot_classical_acceleration(model, q, v, a) -> np.ndarray:
    data = model.createData()
    pin.forwardKinematics(model, data, q, v, a)
    return pin.getFrameClassicalAcceleration(model, data, model.getFrameId(RIGHT_FOOT_FRAME), LWA).linear


# -- A = ∂τ/∂x ------------------------------------------------------------------
@pytest.mark.parametrize("kd_rule", ["paper", "critical"])
def test_jacobian_matches_central_differences(kd_rule: str) -> None:
    controller = InverseDynamicsController(KP, kd_rule=kd_rule)
    states = random_states_near_home(24, seed=7)
    times_s = np.linspace(0.0, 1.7, len(states))
    worst = 0.0
    for t_s, x in zip(times_s, states):
        _, A = controller.evaluate(float(t_s), x)
        A_fd = finite_difference_jacobian(controller, float(t_s), x)
        worst = max(worst, np.linalg.norm(A - A_fd) / np.linalg.norm(A_fd))
    assert worst <= 1e-5, f"worst relative error {worst:.3g} for kd_rule={kd_rule!r}"


def test_jacobian_has_off_diagonal_terms() -> None:
    # A diagonal-only A would pass a loose test on the diagonal; interp mode needs the rest.
    controller = InverseDynamicsController(KP)
    _, A = controller.evaluate(0.3, random_states_near_home(1, seed=3)[0])
    off_diagonal = A[:, :N_JOINTS] - np.diag(np.diag(A[:, :N_JOINTS]))
    assert np.abs(off_diagonal).max() > 1e-3 * np.abs(A).max()


def test_legs_are_decoupled_and_left_leg_is_joint_pd(model) -> None:
    controller = InverseDynamicsController(KP, kd_rule="critical")
    x = random_states_near_home(1, seed=11)[0]
    _, A = controller.evaluate(0.2, x)
    q, v = x[:N_JOINTS], x[N_JOINTS:]
    left_x = LEFT + [N_JOINTS + j for j in LEFT]
    right_x = RIGHT + [N_JOINTS + j for j in RIGHT]
    # Fixed base: neither leg's torque depends on the other leg's state.
    np.testing.assert_allclose(A[np.ix_(RIGHT, left_x)], 0.0, atol=1e-12)
    np.testing.assert_allclose(A[np.ix_(LEFT, right_x)], 0.0, atol=1e-12)
    # Left leg: a*_L = Kp (q_posture − q_L) − Kd v_L, so A_L = ∂RNEA_L/∂x_L − M_LL (Kp I, Kd I).
    a_star = controller.a_star(0.2, x)
    data = model.createData()  # the returned arrays are views into it: keep it alive
    dtau_dq, dtau_dv, M = (np.array(m) for m in pin.computeRNEADerivatives(model, data, q, v, a_star))
    M = np.triu(M) + np.triu(M, 1).T  # the C++ fills the upper triangle only
    M_LL = M[np.ix_(LEFT, LEFT)]
    expected = np.hstack((dtau_dq[np.ix_(LEFT, LEFT)] - KP * M_LL, dtau_dv[np.ix_(LEFT, LEFT)] - controller.kd * M_LL))
    np.testing.assert_allclose(A[np.ix_(LEFT, left_x)], expected, rtol=1e-10, atol=1e-12)


def test_left_leg_acceleration_responds_with_minus_kp_and_minus_kd() -> None:
    controller = InverseDynamicsController(KP)
    x = random_states_near_home(1, seed=5)[0]
    a0 = controller.a_star(0.4, x)
    dx = np.zeros_like(x)
    dx[LEFT] = [0.01, -0.02, 0.03]
    dx[[N_JOINTS + j for j in LEFT]] = [0.5, 0.1, -0.4]
    a1 = controller.a_star(0.4, x + dx)
    expected_L = -KP * dx[LEFT] - controller.kd * dx[[N_JOINTS + j for j in LEFT]]
    np.testing.assert_allclose(a1[LEFT] - a0[LEFT], expected_L, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(a1[RIGHT], a0[RIGHT], rtol=0, atol=1e-12)


# -- τ and the task-space law -----------------------------------------------------
def test_torque_is_rnea_of_a_star(model) -> None:
    controller = InverseDynamicsController(KP)
    for t_s, x in zip((0.0, 0.37, 1.2), random_states_near_home(3, seed=2)):
        tau, _ = controller.evaluate(t_s, x)
        a_star = controller.a_star(t_s, x)
        expected = pin.rnea(model, model.createData(), x[:N_JOINTS], x[N_JOINTS:], a_star)
        np.testing.assert_allclose(tau, expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(controller.torque(t_s, x), tau, rtol=1e-12, atol=1e-12)


def test_task_law_holds_off_reference(model) -> None:
    # J a* + J̇v = p̈* + Kp (p* − p) + Kd (ṗ* − J v): checked with an independent pinocchio Data.
    controller = InverseDynamicsController(KP, kd_rule="critical")
    t_s, x = 0.61, random_states_near_home(1, seed=9)[0]
    q, v = x[:N_JOINTS], x[N_JOINTS:]
    J, p_m = _foot_jacobian_and_position(model, q)
    p_star, pd_star, pdd_star = controller.reference.sample(t_s)
    expected = pdd_star + KP * (p_star - p_m) + controller.kd * (pd_star - J @ v[RIGHT])
    achieved = _foot_classical_acceleration(model, q, v, controller.a_star(t_s, x))
    np.testing.assert_allclose(achieved, expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("plane", ["xz", "yz", "xy"])
def test_on_reference_the_foot_accelerates_like_the_reference(model, plane: str) -> None:
    reference = CircleReference.through_home_foot(plane=plane)
    controller = InverseDynamicsController(KP, reference=reference)
    J, p_m = _foot_jacobian_and_position(model, Q_HOME_RAD)
    p_star, pd_star, pdd_star = reference.sample(0.0)
    np.testing.assert_allclose(p_m, p_star, atol=1e-12)
    v = np.zeros(N_JOINTS)
    v[RIGHT] = np.linalg.solve(J, pd_star)
    x = np.concatenate((Q_HOME_RAD, v))
    a_star = controller.a_star(0.0, x)
    np.testing.assert_allclose(_foot_classical_acceleration(model, Q_HOME_RAD, v, a_star), pdd_star, atol=1e-9)
    np.testing.assert_allclose(a_star[LEFT], 0.0, atol=1e-12)  # left leg at rest in its posture


def test_outputs_are_fresh_arrays() -> None:
    # evaluate() reuses one pinocchio Data; results handed out must not alias it.
    controller = InverseDynamicsController(KP)
    x0, x1 = random_states_near_home(2, seed=4)
    tau0, A0 = controller.evaluate(0.0, x0)
    tau0_copy, A0_copy = tau0.copy(), A0.copy()
    controller.evaluate(0.5, x1)
    controller.torque(0.5, x1)
    np.testing.assert_array_equal(tau0, tau0_copy)
    np.testing.assert_array_equal(A0, A0_copy)


def test_is_a_torque_controller() -> None:
    controller = InverseDynamicsController(KP, rate_hz=250.0)
    assert isinstance(controller, TorqueController)
    assert controller.rate_hz == 250.0
    tau, A = controller.evaluate(0.0, np.concatenate((Q_HOME_RAD, np.zeros(N_JOINTS))))
    assert tau.shape == (6,) and A.shape == (6, 12)


def test_straight_right_knee_raises_singular_jacobian() -> None:
    controller = InverseDynamicsController(KP)
    q = Q_HOME_RAD.copy()
    q[JOINT_NAMES.index("FR_KFE")] = 0.0
    with pytest.raises(SingularFootJacobianError, match="max_jacobian_condition") as info:
        controller.evaluate(0.0, np.concatenate((q, np.zeros(N_JOINTS))))
    assert isinstance(info.value, ConfigError)
    assert info.value.condition > 1e4


# -- gains ------------------------------------------------------------------------
def test_kd_rules() -> None:
    assert InverseDynamicsController(200.0).kd == pytest.approx(math.sqrt(400.0))
    assert InverseDynamicsController(200.0, kd_rule="paper").kd == pytest.approx(20.0)
    critical = InverseDynamicsController(200.0, kd_rule="critical").kd
    assert critical == pytest.approx(2.0 * math.sqrt(200.0))
    # Damping ratio of the task error e'' + Kd e' + Kp e = 0: zeta = Kd / (2 sqrt(Kp)), whatever Kp.
    for kp in (50.0, 1000.0):
        assert kd_from_rule(kp, "critical") / (2.0 * math.sqrt(kp)) == pytest.approx(1.0)
        assert kd_from_rule(kp, "paper") / (2.0 * math.sqrt(kp)) == pytest.approx(math.sqrt(0.5))  # underdamped


# -- reference --------------------------------------------------------------------
def test_reference_derivatives_are_consistent() -> None:
    reference = CircleReference(radius_m=0.05, frequency_hz=1.3, plane="yz", center_m=(0.1, -0.2, 0.3))
    dt_s = 1e-6
    for t_s in (0.0, 0.21, 0.9):
        p, pd, pdd = reference.sample(t_s)
        p_plus, pd_plus, _ = reference.sample(t_s + dt_s)
        p_minus, pd_minus, _ = reference.sample(t_s - dt_s)
        np.testing.assert_allclose((p_plus - p_minus) / (2 * dt_s), pd, atol=1e-7)
        np.testing.assert_allclose((pd_plus - pd_minus) / (2 * dt_s), pdd, atol=1e-6)
        assert np.linalg.norm(p - reference.center_m) == pytest.approx(0.05)
        assert p[0] == pytest.approx(0.1)  # stays in its plane
    assert CircleReference(frequency_hz=0.0).velocity_m_s(3.0) == pytest.approx(np.zeros(3))


# -- bad input --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("make", "parameter"),
    [
        (lambda: InverseDynamicsController(float("nan")), "kp"),
        (lambda: InverseDynamicsController(-1.0), "kp"),
        (lambda: InverseDynamicsController(KP, kd_rule="foo"), "kd_rule"),
        (lambda: InverseDynamicsController(KP, rate_hz=0.0), "rate_hz"),
        (lambda: InverseDynamicsController(KP, q_posture=np.zeros(5)), "q_posture"),
        (lambda: CircleReference(plane="ab"), "plane"),
        (lambda: CircleReference(radius_m=0.0), "radius_m"),
        (lambda: CircleReference(radius_m=float("inf")), "radius_m"),
        (lambda: CircleReference(frequency_hz=-1.0), "frequency_hz"),
        (lambda: CircleReference(center_m=(0.0, 0.0)), "center_m"),
        (lambda: InverseDynamicsController(KP).evaluate(0.0, np.zeros(11)), "x"),
        (lambda: InverseDynamicsController(KP).evaluate(0.0, np.full(12, np.nan)), "x"),
    ],
)
def test_bad_input_raises_config_error_naming_the_parameter(make, parameter: str) -> None:
    with pytest.raises(ConfigError, match=rf"^{parameter} must"):
        make()


def test_bad_choice_messages_list_the_valid_choices() -> None:
    with pytest.raises(ConfigError, match="'paper', 'critical'"):
        InverseDynamicsController(KP, kd_rule="foo")
    with pytest.raises(ConfigError, match="'xz', 'yz', 'xy'"):
        CircleReference(plane="ab")
