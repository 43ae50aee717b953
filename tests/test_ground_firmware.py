"""A floating robot's ring, called directly: the IMU member, the law in its attitude's chart, a stale IMU."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from vhfi.boards import so3
from vhfi.boards.bank import BoardBank
from vhfi.boards.config import IMU_STALE_JOINT_ONLY, FirmwareConfig
from vhfi.boards.state import F_MODE, F_REASON, REASON_STALE_IMU, SAFE
from vhfi.boards.state_layout import StateLayout
from vhfi.dynamics.controllers.base import finite_difference_jacobian
from vhfi.dynamics.linearizer import Linearizer
from vhfi.schema.errors import ConfigError

JOINT_INDEX = ((0, 1), (2, 3))  # a small floating robot: 4 joints on 2 boards, and the IMU
LAYOUT = StateLayout(4, floating=True)
NO_TIMEOUT = 10_000_000


def bank(**changes) -> BoardBank:
    cfg = FirmwareConfig(joint_index=JOINT_INDEX, n_joints=4, imu=True, law_timeout_ticks=NO_TIMEOUT,
                         **{"peer_stale_ticks": NO_TIMEOUT, "imu_stale_ticks": 200, **changes})  # fmt: skip
    return BoardBank(cfg)


def run(b: BoardBank, ticks: range, enc: np.ndarray | None = None) -> np.ndarray:
    tau = np.zeros(4)
    enc = np.zeros(4) if enc is None else enc
    for k in ticks:
        b.tick(k, enc, tau)
    return tau


def imu_part(b: BoardBank, member: int) -> np.ndarray:
    """θ and ω as ring member `member` knows them."""
    return b.mem.known_x[member, LAYOUT.imu_columns()]


def test_rotations_round_trip_and_the_relative_vector_is_the_chart_at_the_law():
    rng = np.random.default_rng(1)
    for _ in range(20):
        r = rng.uniform(-1.0, 1.0, 3)
        delta = rng.uniform(-0.2, 0.2, 3)
        assert np.allclose(so3.log(so3.exp(r)), r, atol=1e-12)
        q_k = so3.exp(r)
        assert np.allclose(so3.relative_rotation(q_k, so3.retract(r, delta)), delta, atol=1e-12)  # θ = Log(R_kᵀ R) undoes R = R_k Exp(θ)
        assert np.allclose(so3.matrix(q_k), pin.exp3(r), atol=1e-12)  # the same rotation as Pinocchio's
        quat = pin.Quaternion(pin.exp3(r))
        assert np.allclose(np.abs(q_k @ [quat.w, quat.x, quat.y, quat.z]), 1.0)  # w first, same sign convention
        # J_r⁻¹: the body-chart step in the rotation vector, against finite differences of the retraction.
        J = np.column_stack([(so3.retract(r, 1e-7 * e) - so3.retract(r, -1e-7 * e)) / 2e-7 for e in np.eye(3)])
        assert np.allclose(so3.right_jacobian_inverse(r), J, atol=1e-6)
    assert np.allclose(so3.log([-1.0, 0.0, 0.0, 0.0]), 0.0)  # −q is q: the short way round


def test_the_imu_member_puts_its_sample_on_the_ring_and_every_board_learns_it():
    b = bank()
    quat = so3.exp([0.1, -0.05, 0.02])
    b.deliver_imu_sample(quat, [0.3, -0.2, 0.1], stamp_tick=0, arrival_tick=5)
    run(b, range(0, 5))
    assert b.imu_counts()["imu_samples_accepted"] == 0  # not arrived yet
    run(b, range(5, 20))
    expected = np.r_[so3.log(quat), 0.3, -0.2, 0.1]
    for member in (0, 1, 2):  # both boards and the IMU itself
        assert np.allclose(imu_part(b, member), expected)
    assert b.mem.known_tick[0, 2] == 0  # stamped with when it was measured, not when it arrived


@pytest.mark.parametrize("bad", ["nan", "not a unit quaternion", "out of order", "stale on arrival",
                                 "stamped in the future"])
def test_a_bad_imu_sample_is_refused_counted_and_never_used(bad):
    b = bank()
    good = so3.exp([0.1, 0.0, 0.0])
    b.deliver_imu_sample(good, [0.1, 0.0, 0.0], 40, 41)
    run(b, range(0, 60))
    before = imu_part(b, 2).copy()
    quat, gyro, stamp, arrival = so3.exp([0.3, 0.0, 0.0]), np.array([0.5, 0.0, 0.0]), 80, 81
    if bad == "nan":
        gyro[1] = np.nan
    elif bad == "not a unit quaternion":
        quat = 1.1 * quat
    elif bad == "out of order":
        stamp = 40  # not newer than the sample taken
    elif bad == "stamped in the future":
        stamp = 1_000_000  # would look fresh for ever, and shut out every later sample
    else:
        stamp, arrival = 100, 320  # newer than the last, but 220 ticks old when it arrives: past the 200-tick bound
    b.deliver_imu_sample(quat, gyro, stamp, arrival)
    run(b, range(60, 400))
    counts = b.imu_counts()
    key = {"nan": "imu_rejected_invalid", "not a unit quaternion": "imu_rejected_invalid",
           "out of order": "imu_rejected_out_of_order", "stale on arrival": "imu_rejected_stale",
           "stamped in the future": "imu_rejected_invalid"}[bad]  # fmt: skip
    assert counts[key] == 1 and sum(v for k, v in counts.items() if k.startswith("imu_rejected")) == 1
    assert np.array_equal(imu_part(b, 2), before)  # nothing of it reached the ring


def test_a_board_that_never_heard_the_imu_does_not_trust_its_zeros():
    b = bank()  # no sample at all
    A, b_nm = law(c0=10.0)
    b.request_arm(0, at_tick=0)
    b.install_law(0, A, b_nm, 2, 1, 0, base_quat=so3.exp([0.3, 0.0, 0.0]), b_no_imu_nm=b_nm)
    run(b, range(0, 10))
    assert b.status(0).safe_reason == "stale_imu"  # not θ = Log(q_k⁻¹) taken for a measurement


def law(b_nm=(0.5, -0.5), **cols) -> tuple[np.ndarray, np.ndarray]:
    """Board 0's rows: A zero but for the given columns (name -> row-0 value), b."""
    A = np.zeros((2, LAYOUT.n_state))
    for col, value in cols.items():
        A[0, int(col[1:])] = value
    return A, np.array(b_nm)


def test_a_board_reads_the_attitude_in_its_laws_own_chart():
    b = bank()
    r_k = np.array([0.4, -0.3, 0.2])  # a law linearized at a large attitude: additive θ would be wrong here
    delta = np.array([0.02, 0.01, -0.03])
    b.deliver_imu_sample(so3.exp(so3.retract(r_k, delta)), np.zeros(3), 0, 0)
    A, b_nm = law(c0=10.0, c1=-20.0, c2=5.0)
    for board in (0, 1):  # armed once the ring has carried the sample to both boards (a few hops)
        b.request_arm(board, at_tick=10)
        b.install_law(board, A, b_nm, 10, 1, 0, base_quat=so3.exp(r_k), b_no_imu_nm=b_nm)
    tau = run(b, range(0, 20))
    assert tau[0] == pytest.approx(0.5 + 10 * delta[0] - 20 * delta[1] + 5 * delta[2], abs=1e-12)


def test_a_law_without_its_attitude_is_refused_on_a_floating_ring():
    b = bank()
    A, b_nm = law()
    assert not b.install_law(0, A, b_nm, 2, 1, 0)
    assert b.status(0).rejected == {"shape": 1}
    assert not b.install_law(0, A, b_nm, 2, 2, 0, base_quat=[1.0, 0.1, 0.0, 0.0], b_no_imu_nm=b_nm)  # not unit


@pytest.mark.parametrize("action", ["safe", IMU_STALE_JOINT_ONLY])
def test_a_stale_imu_latches_safe_or_falls_back_to_the_joint_only_law(action):
    b = bank(imu_stale_action=action)
    b.deliver_imu_sample(so3.exp([0.05, 0.0, 0.0]), [1.0, 0.0, 0.0], 0, 0)  # the ring: θ_x 0.05, ω_x 1
    # Columns: θ_x is 0, joint 0's q is 3, ω_x is 7 (n_position = 3 + 4). The law's point: θ_x 0.02, ω_x 0.5.
    A, b_nm = law(b_nm=(0.5, 0.0), c0=10.0, c3=2.0, c7=0.3)
    b_no_imu = b_nm + np.array([0.3 * 0.5, 0.0])
    for board in (0, 1):
        b.request_arm(board, at_tick=10)
        b.install_law(board, A, b_nm, 10, 1, 0, base_quat=so3.exp([0.02, 0.0, 0.0]), b_no_imu_nm=b_no_imu)
    enc = np.array([0.1, 0.0, 0.0, 0.0])
    fresh = run(b, range(0, 150), enc)
    assert fresh[0] == pytest.approx(0.5 + 10.0 * 0.03 + 2.0 * 0.1 + 0.3 * 1.0, abs=1e-9)
    tau = run(b, range(150, 260), enc)  # no sample since tick 0: stale past 200 ticks
    st = b.mem.status
    if action == "safe":
        assert st[0, F_MODE] == SAFE and st[0, F_REASON] == REASON_STALE_IMU
        assert b.status(0).safe_reason == "stale_imu"
    else:
        assert st[0, F_MODE] != SAFE
        assert b.status(0).imu_fallback_evaluations > 0
        assert tau[0] == pytest.approx(b_no_imu[0] + 2.0 * 0.1, abs=1e-9)  # θ and ω frozen at the law's point


def test_the_linearizer_expands_a_floating_law_about_its_own_attitude():
    rng = np.random.default_rng(2)
    lin = Linearizer(JOINT_INDEX, "interp", 40, floating=True)
    x_k = rng.uniform(-0.5, 0.5, LAYOUT.n_state)
    tau_k, A = rng.uniform(-1, 1, 4), rng.uniform(-3, 3, (4, LAYOUT.n_state))
    laws = lin.build(x_k, tau_k, A, 0)
    rows = np.concatenate([lw.A_rows for lw in laws]), np.concatenate([lw.b_nm for lw in laws])
    order = np.concatenate([np.asarray(r) for r in JOINT_INDEX])
    A_back, b_back = np.empty_like(A), np.empty(4)
    A_back[order], b_back[order] = rows
    assert np.allclose(A_back @ LAYOUT.in_law_chart(x_k) + b_back, tau_k)  # τ(x_k) = τ_k with θ_k = 0
    assert np.allclose(laws[0].base_quat, so3.exp(x_k[LAYOUT.theta]))
    b_no_imu = np.empty(4)
    b_no_imu[order] = np.concatenate([lw.b_no_imu_nm for lw in laws])
    assert np.allclose(b_no_imu, b_back + A[:, LAYOUT.omega] @ x_k[LAYOUT.omega])
    no_imu = Linearizer(JOINT_INDEX, "interp-no-imu", 40, floating=True).build(x_k, tau_k, A, 0)
    assert not np.any(np.concatenate([lw.A_rows for lw in no_imu])[:, LAYOUT.imu_columns()])
    diag = np.concatenate([lw.A_rows for lw in Linearizer(JOINT_INDEX, "diag", 40, floating=True).build(x_k, tau_k, A, 0)])
    assert np.count_nonzero(diag) == 8 and not np.any(diag[:, LAYOUT.imu_columns()])
    with pytest.raises(ConfigError, match="only a floating robot"):
        Linearizer(JOINT_INDEX, "interp-no-imu", 40)


class _AttitudeLaw:
    """τ_0 = the x component of Log(R_0ᵀ R): its exact ∂τ/∂θ about R_0 is (1, 0, 0)."""

    name, rate_hz = "attitude", 500.0
    state_layout = StateLayout(1, floating=True)

    def __init__(self, r0):
        self.q0_inverse = so3.exp(r0) * np.array([1.0, -1.0, -1.0, -1.0])

    def torque(self, t_s, x):
        return so3.log(so3.compose(self.q0_inverse, so3.exp(x[:3])))[:1]


def test_finite_differences_move_the_attitude_on_so3():
    r0 = np.array([0.9, -0.6, 0.4])  # far from the identity: an additive step in r would mix the axes
    x = np.zeros(8)
    x[:3] = r0
    A = finite_difference_jacobian(_AttitudeLaw(r0), 0.0, x)
    assert np.allclose(A[0, :3], [1.0, 0.0, 0.0], atol=1e-6)


class _NoLayoutLaw:
    """A user's torque-only controller that does not say its state is a floating robot's."""

    name, rate_hz = "no_layout", 500.0

    def __init__(self, r0):
        self.inner = _AttitudeLaw(r0)

    def torque(self, t_s, x):
        return self.inner.torque(t_s, x)


def test_a_user_controller_gets_the_runs_layout_and_torch_moves_its_theta_columns_into_the_body_chart():
    import torch

    from vhfi.dynamics.controllers.jacobian import with_jacobian

    r0 = np.array([0.9, -0.6, 0.4])
    x = np.zeros(8)
    x[:3] = r0
    _, A = with_jacobian(_NoLayoutLaw(r0), _AttitudeLaw.state_layout).evaluate(0.0, x)
    assert np.allclose(A[0, :3], [1.0, 0.0, 0.0], atol=1e-6)  # the run's layout, not (q, v) of 4 "joints"

    class Linear(torch.nn.Module):  # τ = c · r, additive in x's rotation vector: ∂τ/∂θ (body) = c J_r⁻¹(r)
        name, rate_hz = "linear", 500.0

        def forward(self, t_s, x):
            return x[:1] * 2.0 + x[1:2] * 0.5

    _, A_torch = with_jacobian(Linear(), _AttitudeLaw.state_layout).evaluate(0.0, x)
    fd = finite_difference_jacobian(type("L", (), {"name": "l", "rate_hz": 500.0, "state_layout": _AttitudeLaw.state_layout,
                                                   "torque": lambda self, t, xx: xx[:1] * 2.0 + xx[1:2] * 0.5})(), 0.0, x)
    assert np.allclose(A_torch, fd, atol=1e-6)
    assert not np.allclose(A_torch[0, :3], [2.0, 0.5, 0.0], atol=1e-3)  # the additive derivative would be wrong
