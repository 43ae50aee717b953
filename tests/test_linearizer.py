"""The linearizer's identity A·x_k + b = τ_k in every mode, its per-board split, bound, apply tick and copies;
the controller output's format check; the arm policy both executors follow."""

from __future__ import annotations

import numpy as np
import pytest

from vhfi.dynamics.errors import ConfigError, RejectedData
from vhfi.dynamics.linearizer import (
    STAND_MODES,
    REJECTED_GAIN,
    REJECTED_OUTPUT,
    ArmOrder,
    ArmPolicy,
    LinearizationRejected,
    Linearizer,
    RejectionRecord,
    output_problem,
)

N = 6
# Not the identity and not Bolt's: each board's rows come from both halves of the joint order.
BOARD_MAP = ((5, 0), (2, 4), (1, 3))


def controller_output(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x_k, τ_k, A): a dense A, every entry non-zero, gains of the size ID produces."""
    rng = np.random.default_rng(seed)
    x = np.concatenate((rng.uniform(-1.5, 1.5, N), rng.uniform(-5.0, 5.0, N)))  # [rad | rad/s]
    tau = rng.uniform(-2.0, 2.0, N)  # [Nm]
    A = rng.uniform(-50.0, 50.0, (N, 2 * N))
    A[A == 0.0] = 1.0
    return x, tau, A


def assemble(laws) -> tuple[np.ndarray, np.ndarray]:
    """The full (A, b) from the boards' laws, each row put back at its joint."""
    A = np.full((N, 2 * N), np.nan)
    b = np.full(N, np.nan)
    for law in laws:
        rows = list(BOARD_MAP[law.board_id])
        A[rows] = law.A_rows
        b[rows] = law.b_nm
    return A, b


@pytest.mark.parametrize("mode", STAND_MODES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_law_reproduces_tau_at_the_expansion_state(mode, seed):
    x, tau, A_full = controller_output(seed)
    laws = Linearizer(BOARD_MAP, mode, 40).build(x, tau, A_full, 1200)
    for law in laws:
        rows = list(BOARD_MAP[law.board_id])
        tau_law = law.A_rows @ x + law.b_nm
        # To floating point: a few ulps of the largest term of the sum.
        scale = np.abs(law.A_rows) @ np.abs(x) + np.abs(tau[rows])
        np.testing.assert_array_less(np.abs(tau_law - tau[rows]), 8 * np.finfo(float).eps * scale)


def test_interp_keeps_A_whole_and_b_is_tau_minus_A_x():
    x, tau, A_full = controller_output()
    A, b = assemble(Linearizer(BOARD_MAP, "interp", 40).build(x, tau, A_full, 0))
    np.testing.assert_array_equal(A, A_full)
    np.testing.assert_allclose(b, tau - A_full @ x, rtol=0, atol=1e-12)


def test_zoh_sends_A_zero_and_b_tau():
    x, tau, A_full = controller_output()
    A, b = assemble(Linearizer(BOARD_MAP, "zoh", 40).build(x, tau, A_full, 0))
    np.testing.assert_array_equal(A, np.zeros((N, 2 * N)))
    np.testing.assert_array_equal(b, tau)


def test_diag_keeps_exactly_each_joints_own_terms():
    x, tau, A_full = controller_output()
    A, b = assemble(Linearizer(BOARD_MAP, "diag", 40).build(x, tau, A_full, 0))
    for j in range(N):
        for s in range(2 * N):
            own = s in (j, N + j)  # ∂τ_j/∂q_j and ∂τ_j/∂v_j
            assert A[j, s] == (A_full[j, s] if own else 0.0), (j, s)
    np.testing.assert_allclose(b, tau - A @ x, rtol=0, atol=1e-12)


@pytest.mark.parametrize("mode", STAND_MODES)
def test_each_board_gets_exactly_the_rows_of_its_joints(mode):
    x, tau, A_full = controller_output(3)
    lin = Linearizer(BOARD_MAP, mode, 40)
    laws = lin.build(x, tau, A_full, 0)
    assert [law.board_id for law in laws] == [0, 1, 2]
    A_mode = lin.feedback_matrix(A_full)
    for law, rows in zip(laws, BOARD_MAP):
        assert law.A_rows.shape == (2, 2 * N) and law.b_nm.shape == (2,)
        assert law.mode == mode
        np.testing.assert_array_equal(law.A_rows, A_mode[list(rows)])
        np.testing.assert_allclose(law.b_nm, tau[list(rows)] - A_mode[list(rows)] @ x, rtol=0, atol=1e-12)
    # The other rows are other joints': a board given the wrong joints' rows would differ.
    assert not np.allclose(laws[0].b_nm, (tau - A_mode @ x)[[0, 5]])


@pytest.mark.parametrize("latency_ticks", [1, 40, 123])
@pytest.mark.parametrize("state_tick", [0, 80, 39_960])
def test_apply_tick_is_state_tick_plus_latency(latency_ticks, state_tick):
    laws = Linearizer(BOARD_MAP, "interp", latency_ticks).build(*controller_output(), state_tick)
    assert {(law.state_tick, law.apply_tick) for law in laws} == {(state_tick, state_tick + latency_ticks)}


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_max_gain_bound(sign):
    x, tau, A = controller_output()
    lin = Linearizer(BOARD_MAP, "interp", 40, max_gain=1e3)
    A[2, 7] = sign * 1e3  # exactly at the bound: accepted
    assert len(lin.build(x, tau, A, 0)) == 3
    A[2, 7] = sign * np.nextafter(1e3, 0.0)
    assert len(lin.build(x, tau, A, 0)) == 3
    A[2, 7] = sign * np.nextafter(1e3, np.inf)  # one ulp over
    with pytest.raises(LinearizationRejected, match=r"linearization at tick 7 rejected: \|A\| reaches 1e\+03, "
                                                    r"above the sanity bound 1e\+03"):  # fmt: skip
        lin.build(x, tau, A, 7)
    assert lin.rejected == 1


def test_bound_applies_to_the_controllers_A_whatever_the_mode():
    # A zoh or diag law would not carry the huge off-diagonal term, but the controller that produced it is broken.
    x, tau, A = controller_output()
    A[0, 1] = 2.5e6
    for mode in STAND_MODES:
        with pytest.raises(LinearizationRejected, match="above the sanity bound 1e\\+06"):
            Linearizer(BOARD_MAP, mode, 40).build(x, tau, A, 0)


@pytest.mark.parametrize("max_gain", [0.0, -1.0, float("nan"), float("inf"), "1e6", True])
def test_bad_max_gain_is_a_config_error(max_gain):
    with pytest.raises(ConfigError, match="max_gain must be a finite number > 0"):
        Linearizer(BOARD_MAP, "interp", 40, max_gain=max_gain)


def laws_or_rejection(lin: Linearizer, x, tau, A, state_tick: int):
    """As the in-process executor goes: the output's format check (the wire's, in the fleet), then build."""
    problem = output_problem(x, tau, A, lin.n_joints)
    if problem is not None:
        raise lin.reject(state_tick, problem)
    return lin.build(x, tau, A, state_tick)


def test_rejections_are_counted_with_first_and_last_reason():
    x, tau, A = controller_output()
    lin = Linearizer(BOARD_MAP, "interp", 40)
    assert lin.rejections == RejectionRecord()
    bad = [(np.full(12, np.nan), tau, A, "NaN or inf"), (x, tau, np.ones((6, 11)), r"expected x \(12,\)"),
           (x, tau, A * 1e5, "above the sanity bound"), (x, [[1.0], [1.0, 2.0]], A, "not numeric arrays")]  # fmt: skip
    for tick, (x_bad, tau_bad, A_bad, reason) in enumerate(bad):
        with pytest.raises(LinearizationRejected, match=reason):
            laws_or_rejection(lin, x_bad, tau_bad, A_bad, 80 * tick)
        laws_or_rejection(lin, x, tau, A, 80 * tick + 40)  # a good one between does not reset the record
    rec = lin.rejections
    assert rec.count == lin.rejected == 4
    assert rec.first_reason == "linearization at tick 0 rejected: controller output holds NaN or inf"
    assert rec.last_reason.startswith("linearization at tick 240 rejected: controller output is not numeric arrays")
    assert (rec.first_tick, rec.last_tick) == (0, 240)
    assert RejectionRecord.from_dict(rec.as_dict()) == rec
    assert RejectionRecord.from_dict({}) == RejectionRecord()


@pytest.mark.parametrize(
    ("x", "tau", "A", "problem"),
    [
        (np.zeros(12), np.zeros(6), np.full((6, 12), np.inf), "controller output holds NaN or inf"),
        (np.zeros(11), np.zeros(6), np.zeros((6, 12)), "expected x (12,), tau (6,), A (6, 12); got (11,), (6,), (6, 12)"),
        (np.zeros(12), np.zeros(6), np.zeros((6, 12)), None),
    ],
)
def test_output_problem_is_the_format_the_wire_carries(x, tau, A, problem):
    assert output_problem(x, tau, A, 6) == problem


def test_a_rejection_is_runtime_data_with_its_fields_as_attributes():
    x, tau, A = controller_output()
    lin = Linearizer(BOARD_MAP, "interp", 40, max_gain=10.0)
    with pytest.raises(LinearizationRejected) as info:
        lin.build(x, tau, A, 400)
    exc = info.value
    assert isinstance(exc, RejectedData) and not isinstance(exc, ConfigError)
    assert (exc.reason, exc.state_tick, exc.bound) == (REJECTED_GAIN, 400, 10.0)
    assert exc.value == np.max(np.abs(A))
    assert exc.problem == f"|A| reaches {exc.value:.3g}, above the sanity bound 10"
    assert str(exc) == f"linearization at tick 400 rejected: {exc.problem}" == lin.rejections.last_reason
    refused = lin.reject(480, "controller output holds NaN or inf")  # refused before the wire
    assert (refused.reason, refused.state_tick, refused.value, refused.bound) == (REJECTED_OUTPUT, 480, None, None)


def test_withheld_laws_are_zero_rows_for_each_board_at_the_apply_tick():
    lin = Linearizer(BOARD_MAP, "diag", 40)
    laws = lin.withheld_laws(800)
    assert [law.board_id for law in laws] == [0, 1, 2]
    for law in laws:
        assert (law.mode, law.state_tick, law.apply_tick) == ("withheld", 800, 840)
        np.testing.assert_array_equal(law.A_rows, np.zeros((2, 12)))
        np.testing.assert_array_equal(law.b_nm, np.zeros(2))


# -- the arm policy ---------------------------------------------------------------------------------------
def test_first_laws_arm_every_board_for_their_apply_tick_once():
    lin, policy = Linearizer(BOARD_MAP, "interp", 40), ArmPolicy(3)
    assert policy.disarm_orders() == []  # nothing armed: nothing to disarm
    first = policy.orders_for(lin.build(*controller_output(), 80))
    assert first == [ArmOrder(0, 120), ArmOrder(1, 120), ArmOrder(2, 120)]
    assert policy.orders_for(lin.build(*controller_output(), 160)) == []
    assert policy.disarm_orders() == [ArmOrder(b, 0, arm=False) for b in range(3)]
    assert policy.rearms == 0


def test_only_a_law_timeout_is_re_armed_and_at_most_once_per_holdoff():
    lin, policy = Linearizer(BOARD_MAP, "interp", 40), ArmPolicy(3, rearm_holdoff_s=0.1)
    laws = lin.build(*controller_output(), 0)
    policy.orders_for(laws, now_s=0.0)
    policy.note_board(0, True, "law_timeout")
    policy.note_board(1, True, "stale_peer")  # the operator's: a hardware matter
    policy.note_board(2, True, "limit")
    assert policy.orders_for(laws, now_s=1.0) == [ArmOrder(0, 40, rearm_reason="law_timeout")]
    policy.note_board(0, True, "law_timeout")  # latched again at once
    assert policy.orders_for(laws, now_s=1.05) == []  # within the holdoff: not yet
    assert policy.orders_for(laws, now_s=1.2) == [ArmOrder(0, 40, rearm_reason="law_timeout")]
    policy.note_board(0, True, "law_timeout")
    policy.note_board(0, False, "")  # recovered before the next laws: nothing to repair
    assert policy.orders_for(laws, now_s=2.0) == []
    assert policy.rearms == 2


def test_laws_are_read_only_copies():
    x, tau, A = controller_output()
    x0, tau0, A0 = x.copy(), tau.copy(), A.copy()
    laws = Linearizer(BOARD_MAP, "interp", 40).build(x, tau, A, 0)
    before = [(law.A_rows.copy(), law.b_nm.copy()) for law in laws]
    x += 1.0
    tau *= -3.0
    A[:] = 7.0
    for law, (A_rows, b_nm) in zip(laws, before):
        np.testing.assert_array_equal(law.A_rows, A_rows)
        np.testing.assert_array_equal(law.b_nm, b_nm)
        with pytest.raises(ValueError, match="read-only"):
            law.A_rows[0, 0] = 0.0
        with pytest.raises(ValueError, match="read-only"):
            law.b_nm[0] = 0.0
    np.testing.assert_array_equal(assemble(laws)[0], A0)  # and they were built from the inputs as given
    np.testing.assert_allclose(assemble(laws)[1], tau0 - A0 @ x0, rtol=0, atol=1e-12)
