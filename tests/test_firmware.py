"""Firmware emulation against DESIGN.md: velocity, ring delay, τ = A·x + b, swap, limit, watchdog, publishing.

Every test drives a BoardBank directly with synthetic encoder angles; no plant.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable

import numpy as np
import pytest

from vhfi.boards.bank import BoardBank
from vhfi.boards.config import FirmwareConfig, FirmwareConfigError
from vhfi.boards.ring import hop_distance, ring_delay_ticks, ring_stale_ticks
from vhfi.boards.state import F_PEND_VALID

BOLT_JOINT_INDEX = ((0, 3), (1, 2), (4, 5))
N_JOINTS = 6
N_STATE = 2 * N_JOINTS
N_BOARDS = 3
NO_TIMEOUT = 10_000_000  # [ticks] keeps the law watchdog out of tests about something else

EncoderFn = Callable[[int], np.ndarray]


# -- helpers ------------------------------------------------------------------
def make_cfg(**overrides) -> FirmwareConfig:
    return FirmwareConfig(joint_index=BOLT_JOINT_INDEX, **overrides)


def q_idx(joint: int) -> int:
    """Index of joint's angle in x = (q, v)."""
    return joint


def v_idx(joint: int) -> int:
    """Index of joint's velocity in x = (q, v)."""
    return N_JOINTS + joint


def still(k: int) -> np.ndarray:
    return np.zeros(N_JOINTS)


def ramp(slope_rad_s, start_tick: int = 0, dt_s: float = 1 / 40_000) -> EncoderFn:
    """Every joint j moves at slope_rad_s[j] from start_tick on (held before)."""
    slope = np.broadcast_to(np.asarray(slope_rad_s, dtype=np.float64), (N_JOINTS,)).copy()
    return lambda k: slope * (max(k - start_tick, 0) * dt_s)


def run(bank: BoardBank, ticks: range, enc_of: EncoderFn = still) -> np.ndarray:
    """Tick ``bank`` through ``ticks``; row i is the per-joint torque [Nm] written at ticks[i]."""
    tau_nm = np.zeros(N_JOINTS)
    out = np.empty((len(ticks), N_JOINTS))
    for i, k in enumerate(ticks):
        bank.tick(k, np.ascontiguousarray(enc_of(k), dtype=np.float64), tau_nm)
        out[i] = tau_nm
    return out


def board_cols(b: int) -> list[int]:
    return list(BOLT_JOINT_INDEX[b])


def law(b_nm=(0.0, 0.0), entries: dict[tuple[int, int], float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A_rows (2, 2n) with A[row, state] = weight for each entry, and b [Nm]."""
    A = np.zeros((2, N_STATE))
    for (row, s), w in (entries or {}).items():
        A[row, s] = w
    return A, np.array(b_nm, dtype=np.float64)


def arm_all(bank: BoardBank, b_nm=(0.0, 0.0), apply_tick: int = 0, seq: int = 0) -> None:
    """Request arming and stage a constant law b_nm on every board."""
    for b in range(N_BOARDS):
        bank.request_arm(b)
        assert bank.install_law(b, *law(b_nm), apply_tick=apply_tick, seq=seq)


def modes(bank: BoardBank) -> list[str]:
    return [bank.status(b).mode for b in range(N_BOARDS)]


# -- velocity estimate ----------------------------------------------------------
def test_diff_velocity_of_dyadic_ramp_is_exact():
    cfg = make_cfg(velocity_filter="diff", publish_every_ticks=1)
    bank = BoardBank(cfg)
    step_rad = np.array([1, -2, 3, -4, 5, -6]) * 2.0**-12  # exact in binary: every difference is exact
    slope_rad_s = step_rad / cfg.dt_s
    for k in range(60):
        run(bank, range(k, k + 1), lambda k: step_rad * k)
        for b in range(N_BOARDS):
            tick, q, v = bank.published(b)
            assert tick == k
            assert np.array_equal(q, step_rad[board_cols(b)] * k)
            # The first sample has no predecessor; from the second on, v is the slope exactly.
            expected = np.zeros(2) if k == 0 else slope_rad_s[board_cols(b)]
            assert np.array_equal(v, expected), (k, b, v, expected)
    assert slope_rad_s[0] == pytest.approx(40_000 * 2.0**-12, rel=1e-15)


@pytest.mark.parametrize("slope", [1.7, -0.35, 12.5])
def test_diff_velocity_of_any_ramp_is_the_slope(slope):
    cfg = make_cfg(velocity_filter="diff", publish_every_ticks=1)
    bank = BoardBank(cfg)
    offset = np.linspace(-0.4, 0.6, N_JOINTS)  # the estimate must not depend on where the ramp starts
    for k in range(200):
        run(bank, range(k, k + 1), lambda k: offset + slope * k * cfg.dt_s)
        if k >= 1:
            for b in range(N_BOARDS):
                assert bank.published(b)[2] == pytest.approx([slope, slope], rel=1e-9)


@pytest.mark.parametrize("cutoff_hz", [200.0, 1000.0, 5000.0])
def test_lpf_step_response_is_first_order_with_cutoff_time_constant(cutoff_hz):
    cfg = make_cfg(velocity_filter="lpf", velocity_cutoff_hz=cutoff_hz, publish_every_ticks=1)
    bank = BoardBank(cfg)
    slope = 2.0  # [rad/s] a velocity step at tick 0: the first difference arrives at tick 1
    tau_ticks = cfg.tick_hz / (2 * math.pi * cutoff_hz)
    n_ticks = int(12 * tau_ticks) + 2
    v_hist = np.empty(n_ticks)
    for k in range(n_ticks):
        run(bank, range(k, k + 1), ramp(slope, dt_s=cfg.dt_s))
        v_hist[k] = bank.published(0)[2][0]
        assert bank.published(2)[2][1] == v_hist[k]  # every joint runs the same filter
    t_s = np.arange(n_ticks) * cfg.dt_s
    expected = slope * (1.0 - np.exp(-2 * math.pi * cutoff_hz * t_s))
    np.testing.assert_allclose(v_hist, expected, rtol=0, atol=1e-9 * slope)
    # The estimate lags a raw difference (a real filter) and reaches 63 % after one time constant.
    assert v_hist[1] < 0.9 * slope
    k_tau = int(round(tau_ticks))
    assert v_hist[k_tau] / slope == pytest.approx(1 - math.exp(-k_tau / tau_ticks), abs=1e-9)
    assert v_hist[-1] == pytest.approx(slope, rel=1e-4)


def test_velocity_cutoff_at_or_above_nyquist_is_rejected():
    with pytest.raises(FirmwareConfigError, match="Nyquist") as err:
        make_cfg(velocity_cutoff_hz=20_000.0)
    assert "20000" in str(err.value)
    with pytest.raises(FirmwareConfigError, match="Nyquist"):
        make_cfg(velocity_cutoff_hz=35_000.0)
    assert make_cfg(velocity_cutoff_hz=19_999.0).velocity_alpha < 1.0


def test_unknown_velocity_filter_lists_valid_names():
    with pytest.raises(FirmwareConfigError) as err:
        make_cfg(velocity_filter="kalman")
    msg = str(err.value)
    assert "kalman" in msg and "lpf" in msg and "diff" in msg


def test_unknown_safe_mode_lists_valid_names():
    with pytest.raises(FirmwareConfigError) as err:
        make_cfg(safe_mode="brake")
    msg = str(err.value)
    assert "brake" in msg and "damping" in msg and "zero" in msg


# -- ring ---------------------------------------------------------------------
@pytest.mark.parametrize("hop_ticks", [1, 3])
def test_ring_delay_is_hop_ticks_times_hop_distance(hop_ticks):
    cfg = make_cfg(hop_ticks=hop_ticks, velocity_filter="diff")
    bank = BoardBank(cfg)
    mem = bank.mem
    # Quadratic in k: every tick and every joint has its own angle and velocity.
    def enc_of(k):
        return 0.1 * np.arange(N_JOINTS) + 1e-6 * (np.arange(N_JOINTS) + 1) * k * k

    n_ticks = 8 * hop_ticks + 10
    own_x = np.empty((n_ticks, N_STATE))  # each board's own joints, as it measured them at tick k
    for k in range(n_ticks):
        run(bank, range(k, k + 1), enc_of)
        for b in range(N_BOARDS):
            for j in board_cols(b):
                own_x[k, q_idx(j)] = mem.known_x[b, q_idx(j)]
                own_x[k, v_idx(j)] = mem.known_x[b, v_idx(j)]
        assert np.array_equal(own_x[k, :N_JOINTS], enc_of(k))
        for i in range(N_BOARDS):
            for j in range(N_BOARDS):
                lag = hop_ticks * ((i - j) % N_BOARDS)
                stamp = k - lag if k - lag >= 0 else -1
                assert mem.known_tick[i, j] == stamp, (k, i, j)
                if stamp < 0:
                    continue
                for joint in board_cols(j):
                    assert mem.known_x[i, q_idx(joint)] == enc_of(stamp)[joint]
                    assert mem.known_x[i, v_idx(joint)] == own_x[stamp, v_idx(joint)]
            # The Health counter: the farthest peer (B - 1 hops) once heard, k + 1 before (never heard).
            expected_stale = min(hop_ticks * (N_BOARDS - 1), k + 1)
            assert ring_stale_ticks(mem.known_tick[i], i, k) == expected_stale, (k, i)


def test_hop_distance_follows_the_ring_direction():
    # Frames go 0 -> 1 -> 2 -> 0: board 1 is one hop from 0, board 0 two hops from 1.
    table = [[hop_distance(src, dst, N_BOARDS) for dst in range(N_BOARDS)] for src in range(N_BOARDS)]
    assert table == [[0, 1, 2], [2, 0, 1], [1, 2, 0]]
    assert [ring_delay_ticks(h, N_BOARDS) for h in (1, 3, 25)] == [2, 6, 50]
    assert ring_delay_ticks(4, 1) == 0


@pytest.mark.parametrize("hop_ticks", [1, 4])
def test_ring_stale_ticks_health_counter_is_the_ring_delay_on_a_healthy_ring(hop_ticks):
    """Health's ring_stale_ticks, computed by BoardNode from its board's known_tick row: 2 for H = 1 on Bolt."""
    from vhfi.nodes.board_node import BoardNode

    cfg = make_cfg(hop_ticks=hop_ticks, law_timeout_ticks=NO_TIMEOUT)
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.1, 0.1))
    last = 10 * hop_ticks + 20
    run(bank, range(0, last + 1))
    bound = {1: 2, 4: 8}[hop_ticks]  # H * (B - 1), written out
    for b in range(N_BOARDS):
        assert ring_stale_ticks(bank.mem.known_tick[b], b, last) == bound
        # The node's counter is this rule on its own row (no fleet needed: the method reads bank, b, fw).
        node = types.SimpleNamespace(bank=bank, b=b, fw=cfg)
        assert BoardNode.ring_stale_ticks(node, bank.status(b).last_tick) == bound
        assert BoardNode.ring_stale_ticks(node, -1) == 0  # before the first tick
    assert modes(bank) == ["armed"] * 3
    # Board 2 falls silent after tick `last`. Its frames in flight still arrive for H ticks; the last one
    # carried board 1's state of tick last - H, board 0's oldest peer state from then on, which ages a tick a tick.
    survivors = BoardBank(cfg, local_ids=[0, 1], memory=bank.mem)
    for k in range(last + 1, last + 2 * hop_ticks + 10):
        run(survivors, range(k, k + 1))
        assert ring_stale_ticks(bank.mem.known_tick[0], 0, k) == max(bound, k - (last - hop_ticks)), k


# -- law ----------------------------------------------------------------------
@pytest.mark.parametrize("hop_ticks", [1, 3])
def test_off_diagonal_entry_acts_on_the_other_boards_delayed_state(hop_ticks):
    """A step on joint 0 (board 0) reaches a torque on board i exactly H·((i - 0) mod 3) ticks later."""
    cfg = make_cfg(hop_ticks=hop_ticks, velocity_filter="diff", law_timeout_ticks=NO_TIMEOUT)
    bank = BoardBank(cfg)
    w = 1000.0  # [Nm/rad]
    for b in range(N_BOARDS):
        bank.request_arm(b)
        # Row 1 of every board weighs joint 0's angle only; board 0 sees it in its own row 1 too.
        assert bank.install_law(b, *law((0.0, 0.0), {(1, q_idx(0)): w}), apply_tick=0, seq=0)
    step_tick, step_rad = 30, 1e-4  # small: the one-tick velocity spike stays under the limit
    enc_of = lambda k: np.array([step_rad if k >= step_tick else 0.0, 0, 0, 0, 0, 0])  # noqa: E731
    ticks = range(0, step_tick + 4 * hop_ticks + 5)
    tau = run(bank, ticks, enc_of)
    assert modes(bank) == ["armed"] * 3
    for b in range(N_BOARDS):
        row1_joint = BOLT_JOINT_INDEX[b][1]
        first = step_tick + hop_ticks * (b % N_BOARDS)
        np.testing.assert_array_equal(tau[:first, row1_joint], 0.0)
        np.testing.assert_allclose(tau[first:, row1_joint], w * step_rad, rtol=1e-12)
        np.testing.assert_array_equal(tau[:, BOLT_JOINT_INDEX[b][0]], 0.0)  # row 0 has no weight


@pytest.mark.parametrize("hop_ticks", [1, 3])
def test_law_is_A_rows_times_assembled_full_state_plus_b(hop_ticks):
    cfg = make_cfg(hop_ticks=hop_ticks, velocity_filter="diff", law_timeout_ticks=NO_TIMEOUT)
    rng = np.random.default_rng(7)
    A = np.concatenate([rng.normal(0, 0.5, (N_BOARDS, 2, N_JOINTS)), rng.normal(0, 0.02, (N_BOARDS, 2, N_JOINTS))], axis=2)
    b_nm = rng.normal(0, 0.1, (N_BOARDS, 2))
    f_hz = np.array([3.0, 5.0, 7.0, 11.0, 13.0, 17.0])
    phase = rng.uniform(0, 2 * math.pi, N_JOINTS)
    # |v| <= 0.05·2π·17 ≈ 5.3 rad/s: neither the safe law nor the law reaches the clamp.
    enc_of = lambda k: 0.05 * np.sin(2 * math.pi * f_hz * k * cfg.dt_s + phase)  # noqa: E731
    bank = BoardBank(cfg)
    for b in range(N_BOARDS):
        bank.request_arm(b)
        assert bank.install_law(b, A[b], b_nm[b], apply_tick=10 * hop_ticks, seq=0)
    n_ticks = 400
    tau = run(bank, range(n_ticks), enc_of)
    q_hist = np.array([enc_of(k) for k in range(n_ticks)])
    v_hist = np.vstack([np.zeros(N_JOINTS), np.diff(q_hist, axis=0) / cfg.dt_s])
    delayed_differs = 0
    for k in range(10 * hop_ticks, n_ticks):
        for i in range(N_BOARDS):
            x = np.empty(N_STATE)
            for j in range(N_BOARDS):
                t = k - hop_ticks * ((i - j) % N_BOARDS)
                for joint in board_cols(j):
                    x[q_idx(joint)] = q_hist[t, joint]
                    x[v_idx(joint)] = v_hist[t, joint]
            expected = A[i] @ x + b_nm[i]
            np.testing.assert_allclose(tau[k, board_cols(i)], expected, rtol=1e-9, atol=1e-9)
            undelayed = A[i] @ np.concatenate([q_hist[k], v_hist[k]]) + b_nm[i]
            delayed_differs += np.max(np.abs(undelayed - expected)) > 1e-6
    assert delayed_differs > 0.9 * N_BOARDS * (n_ticks - 10 * hop_ticks)  # the delay is visible in τ
    for b in range(N_BOARDS):
        assert bank.status(b).saturated_ticks == 0  # the check above measured the law, not the clamp


@pytest.mark.parametrize("decimation", [2, 5, 8])
def test_decimation_holds_torque_between_evaluations(decimation):
    cfg = make_cfg(decimation=decimation, velocity_filter="diff", law_timeout_ticks=NO_TIMEOUT)
    assert cfg.feedback_hz == 40_000 / decimation
    bank = BoardBank(cfg)
    for b in range(N_BOARDS):
        bank.request_arm(b)
        # τ_row = q of the row's own joint: exact in floating point.
        rows = {(r, q_idx(BOLT_JOINT_INDEX[b][r])): 1.0 for r in range(2)}
        assert bank.install_law(b, *law((0.0, 0.0), rows), apply_tick=0, seq=0)
    enc_of = ramp(1.0 + np.arange(N_JOINTS), dt_s=cfg.dt_s)  # 1..6 rad/s: the angle changes every tick
    n_ticks = 12 * decimation
    tau = run(bank, range(n_ticks), enc_of)
    for k in range(n_ticks):
        assert np.array_equal(tau[k], enc_of(k - k % decimation)), k
        if k > 0:
            assert np.any(tau[k] != tau[k - 1]) == (k % decimation == 0), k


@pytest.mark.parametrize("decimation", [3, 7, 30_000])
def test_decimation_not_dividing_the_tick_rate_is_rejected(decimation):
    with pytest.raises(FirmwareConfigError, match=f"D={decimation}"):
        make_cfg(decimation=decimation)


def test_law_swapped_off_grid_waits_for_the_next_evaluation():
    D = 8
    cfg = make_cfg(decimation=D, law_timeout_ticks=NO_TIMEOUT)
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.1, 0.1), apply_tick=0, seq=0)
    tau = run(bank, range(0, 20))
    assert np.all(tau == 0.1)
    for b in range(N_BOARDS):
        assert bank.install_law(b, *law((0.2, 0.2)), apply_tick=20, seq=1)  # 20 % 8 == 4
    tau = run(bank, range(20, 33))
    assert bank.status(0).law_seq == 1 and bank.status(0).mode == "armed"
    # Evaluated every D ticks, held in between: the new law first shows at tick 24.
    np.testing.assert_array_equal(tau[:4], 0.1)
    np.testing.assert_array_equal(tau[4:], 0.2)


# -- double-buffered swap ---------------------------------------------------------
def test_pending_law_swaps_in_exactly_at_its_apply_tick():
    cfg = make_cfg()
    bank = BoardBank(cfg)
    b_first = np.array([[0.25, -0.5], [0.75, 0.1], [-0.3, 0.6]])
    b_second = np.array([[0.4, 0.4], [-0.2, -0.2], [1.1, -1.1]])
    for b in range(N_BOARDS):
        bank.request_arm(b)
        assert bank.install_law(b, *law(b_first[b]), apply_tick=37, seq=0, state_tick=-3)
    tau = run(bank, range(0, 37))
    np.testing.assert_array_equal(tau, 0.0)  # armed without a law: the safe law (v = 0)
    for b in range(N_BOARDS):
        st = bank.status(b)
        assert (st.mode, st.law_active, st.law_seq, st.laws_applied) == ("armed", False, -1, 0)
    tau = run(bank, range(37, 38))
    for b in range(N_BOARDS):
        np.testing.assert_array_equal(tau[0, board_cols(b)], b_first[b])
        st = bank.status(b)
        assert (st.law_active, st.law_seq, st.law_state_tick, st.laws_applied) == (True, 0, -3, 1)
        assert bank.install_law(b, *law(b_second[b]), apply_tick=50, seq=1, state_tick=10)
    tau = run(bank, range(38, 60))
    for b in range(N_BOARDS):
        np.testing.assert_array_equal(tau[:12, board_cols(b)], np.tile(b_first[b], (12, 1)))  # 38..49
        np.testing.assert_array_equal(tau[12:, board_cols(b)], np.tile(b_second[b], (10, 1)))  # 50..59
        st = bank.status(b)
        assert (st.law_seq, st.law_state_tick, st.laws_applied, st.rejected) == (1, 10, 2, {})


def test_newer_pending_law_overwrites_an_unapplied_older_one():
    cfg = make_cfg(law_timeout_ticks=NO_TIMEOUT)
    bank = BoardBank(cfg)
    bank.request_arm(1)
    assert bank.install_law(1, *law((0.1, 0.1)), apply_tick=20, seq=1)
    assert bank.install_law(1, *law((0.2, 0.2)), apply_tick=30, seq=2)
    tau = run(bank, range(0, 50))[:, board_cols(1)]
    np.testing.assert_array_equal(tau[:30], 0.0)  # seq 1 never ran, not even at its own apply tick
    np.testing.assert_array_equal(tau[30:], 0.2)
    st = bank.status(1)
    assert (st.law_seq, st.laws_applied) == (2, 1)
    # An overwrite may also move the apply tick earlier; the replaced law never runs later.
    assert bank.install_law(1, *law((0.3, 0.3)), apply_tick=80, seq=3)
    assert bank.install_law(1, *law((0.4, 0.4)), apply_tick=60, seq=4)
    tau = run(bank, range(50, 100))[:, board_cols(1)]
    np.testing.assert_array_equal(tau[:10], 0.2)
    np.testing.assert_array_equal(tau[10:], 0.4)
    st = bank.status(1)
    assert (st.law_seq, st.laws_applied) == (4, 2)


def _bad_a(shape=(2, N_STATE), fill=0.5, poke=None):
    A = np.full(shape, fill)
    if poke is not None:
        A[0, 3] = poke
    return A


BAD_LAWS = {
    # name: (A_rows, b, apply_tick, seq, reason)
    "seq_equal": (_bad_a(), np.array([2.0, 2.0]), 12, 5, "stale_seq"),
    "seq_older": (_bad_a(), np.array([2.0, 2.0]), 12, 4, "stale_seq"),
    "seq_negative": (_bad_a(), np.array([2.0, 2.0]), 12, -7, "stale_seq"),
    "A_too_narrow": (_bad_a((2, N_STATE - 1)), np.array([2.0, 2.0]), 12, 100, "shape"),
    "A_too_tall": (_bad_a((3, N_STATE)), np.array([2.0, 2.0]), 12, 100, "shape"),
    "b_wrong_len": (_bad_a(), np.array([2.0, 2.0, 2.0]), 12, 100, "shape"),
    "A_nan": (_bad_a(poke=np.nan), np.array([2.0, 2.0]), 12, 100, "non_finite"),
    "b_inf": (_bad_a(), np.array([2.0, np.inf]), 12, 100, "non_finite"),
    "A_complex": (_bad_a().astype(complex), np.array([2.0, 2.0]), 12, 100, "dtype"),
    "apply_negative": (_bad_a(), np.array([2.0, 2.0]), -1, 100, "apply_tick"),
    "apply_float": (_bad_a(), np.array([2.0, 2.0]), 12.0, 100, "apply_tick"),
}


@pytest.mark.parametrize("case", sorted(BAD_LAWS))
def test_rejected_law_is_counted_and_never_changes_torque(case):
    A_bad, b_bad, apply_tick, seq, reason = BAD_LAWS[case]
    cfg = make_cfg(law_timeout_ticks=NO_TIMEOUT)
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.3, -0.3), apply_tick=0, seq=5)
    run(bank, range(0, 10))
    assert bank.install_law(1, A_bad, b_bad, apply_tick=apply_tick, seq=seq) is False
    assert bank.status(1).rejected == {reason: 1}
    assert bank.status(0).rejected == {} and bank.status(2).rejected == {}
    tau = run(bank, range(10, 40))
    np.testing.assert_array_equal(tau[:, board_cols(1)], np.tile([0.3, -0.3], (30, 1)))
    st = bank.status(1)
    assert (st.law_seq, st.laws_applied, st.mode) == (5, 1, "armed")
    # The rejected seq did not advance the board's newest seq: seq 6 is still fresh.
    assert bank.install_law(1, *law((0.9, 0.9)), apply_tick=45, seq=6)
    tau = run(bank, range(40, 50))[:, board_cols(1)]
    np.testing.assert_array_equal(tau[:5], np.tile([0.3, -0.3], (5, 1)))
    np.testing.assert_array_equal(tau[5:], 0.9)
    assert bank.status(1).rejected == {reason: 1}


def test_rejected_law_leaves_the_pending_law_intact():
    cfg = make_cfg(law_timeout_ticks=NO_TIMEOUT)
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.3, 0.3), apply_tick=0, seq=5)
    tau = run(bank, range(0, 10))[:, board_cols(2)]
    np.testing.assert_array_equal(tau, 0.3)
    assert bank.install_law(2, *law((0.6, -0.6)), apply_tick=30, seq=6)
    A_nan = np.full((2, N_STATE), np.nan)
    assert not bank.install_law(2, A_nan, np.zeros(2), apply_tick=20, seq=7)
    assert not bank.install_law(2, *law((1.0, 1.0)), apply_tick=20, seq=6)  # equal to the pending seq
    assert bank.status(2).rejected == {"non_finite": 1, "stale_seq": 1}
    tau = run(bank, range(10, 40))[:, board_cols(2)]
    np.testing.assert_array_equal(tau[:20], 0.3)  # 10..29: neither bad law swapped in at 20
    np.testing.assert_array_equal(tau[20:], np.tile([0.6, -0.6], (10, 1)))
    st = bank.status(2)
    assert (st.law_seq, st.laws_applied) == (6, 2)


def test_ragged_law_is_rejected_and_counted_not_raised():
    bank = BoardBank(make_cfg())
    ragged = [[0.0] * N_STATE, [0.0] * (N_STATE - 1)]
    assert bank.install_law(0, ragged, [0.0, 0.0], apply_tick=10, seq=1) is False
    assert bank.status(0).rejected == {"shape": 1}


def test_malformed_law_for_a_non_local_board_is_handled_at_the_boundary():
    bank = BoardBank(make_cfg(), local_ids=(1,))  # a fleet process hosting board 1 only
    A_nan = np.full((2, N_STATE), np.nan)
    # Counted against board 0, never raised, never staged: a remote board's bad law is no crash.
    assert bank.install_law(0, A_nan, np.zeros(2), apply_tick=10, seq=1) is False
    assert bank.status(0).rejected == {"non_finite": 1}
    assert bank.status(1).rejected == {}
    assert bank.mem.status[0, F_PEND_VALID] == 0


# -- current limit ----------------------------------------------------------------
def test_torque_is_clamped_to_the_limit_and_saturation_is_counted():
    assert FirmwareConfig(joint_index=BOLT_JOINT_INDEX).torque_limit_nm == pytest.approx(12 * 0.025 * 9)
    cfg = make_cfg(torque_limit_nm=1.5, law_timeout_ticks=NO_TIMEOUT)
    bank = BoardBank(cfg)
    b_by_board = {0: (5.0, -5.0), 1: (1.4, -1.4), 2: (1.5, -1.5)}  # over, under, exactly at the limit
    for b, b_nm in b_by_board.items():
        bank.request_arm(b)
        assert bank.install_law(b, *law(b_nm), apply_tick=10, seq=0)
    tau = run(bank, range(0, 100))
    np.testing.assert_array_equal(tau[10:, board_cols(0)], np.tile([1.5, -1.5], (90, 1)))
    np.testing.assert_array_equal(tau[10:, board_cols(1)], np.tile([1.4, -1.4], (90, 1)))
    np.testing.assert_array_equal(tau[10:, board_cols(2)], np.tile([1.5, -1.5], (90, 1)))
    assert [bank.status(b).saturated_ticks for b in range(N_BOARDS)] == [90, 0, 0]
    assert np.max(np.abs(tau)) <= cfg.torque_limit_nm


def test_safe_damping_torque_is_clamped_too():
    cfg = make_cfg(torque_limit_nm=1.5, velocity_filter="diff")
    bank = BoardBank(cfg)  # idle: the safe law, −Kd·v = −0.3·20 = −6 Nm before the clamp
    tau = run(bank, range(0, 50), ramp(20.0, dt_s=cfg.dt_s))
    np.testing.assert_array_equal(tau[1:], -1.5)
    assert [bank.status(b).saturated_ticks for b in range(N_BOARDS)] == [49] * 3


# -- watchdog -------------------------------------------------------------------
def test_law_timeout_latches_safe_at_the_tick_after_the_timeout():
    T = 50
    cfg = make_cfg(law_timeout_ticks=T)
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.2, 0.2), apply_tick=5, seq=0)
    tau = run(bank, range(0, 5 + T + 1))  # through tick 55: T ticks since the swap at 5
    assert modes(bank) == ["armed"] * 3
    np.testing.assert_array_equal(tau[5:], 0.2)
    tau = run(bank, range(5 + T + 1, 5 + T + 2))  # tick 56
    np.testing.assert_array_equal(tau, 0.0)
    for b in range(N_BOARDS):
        st = bank.status(b)
        assert (st.mode, st.safe_reason, st.safe_tick, st.safe_latches) == ("safe", "law_timeout", 56, 1)


def test_fresh_laws_keep_the_law_watchdog_quiet():
    T = 50
    bank = BoardBank(make_cfg(law_timeout_ticks=T))
    for b in range(N_BOARDS):
        bank.request_arm(b)
    seq = 0
    for k0 in range(0, 2000, 40):  # a new law every 40 ticks < T
        for b in range(N_BOARDS):
            assert bank.install_law(b, *law((0.1, 0.1)), apply_tick=k0 + 5, seq=seq)
        seq += 1
        run(bank, range(k0, k0 + 40))
    assert modes(bank) == ["armed"] * 3
    assert all(bank.status(b).safe_latches == 0 and bank.status(b).laws_applied == 50 for b in range(N_BOARDS))


def _expected_stale_latch(observer: int, dead: int, dead_from: int, hop: int, stale: int) -> int | None:
    """Tick at which ``observer`` sees some peer's newest stamp older than ``stale`` ticks (None: never).

    ``dead``'s outgoing link carries no frame sent at ``dead_from`` or later (the board died, or
    only its link stalled). Peer j's state reaches the observer along j -> j+1 -> ... -> observer;
    once that link is on the path, the newest stamp freezes at what ``dead`` last forwarded.
    """
    latest = []
    for j in range(N_BOARDS):
        if j != observer and (dead - j) % N_BOARDS < (observer - j) % N_BOARDS:
            latest.append(dead_from - 1 - hop * ((dead - j) % N_BOARDS))
    return min(latest) + stale + 1 if latest else None


@pytest.mark.parametrize("hop_ticks", [1, 3])
@pytest.mark.parametrize("dead", [0, 2])
def test_stale_peer_latches_the_surviving_boards(hop_ticks, dead):
    P = 40
    cfg = make_cfg(hop_ticks=hop_ticks, peer_stale_ticks=P, law_timeout_ticks=NO_TIMEOUT)
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.1, 0.1), apply_tick=0, seq=0)
    dead_from = 100
    run(bank, range(0, dead_from))
    assert modes(bank) == ["armed"] * 3
    alive = [b for b in range(N_BOARDS) if b != dead]
    survivors = BoardBank(cfg, local_ids=alive, memory=bank.mem)  # the dead board is no longer ticked
    ring_delay = hop_ticks * (N_BOARDS - 1)
    ticks = range(dead_from, dead_from + P + ring_delay + 5)
    tau = run(survivors, ticks)
    for b in alive:
        st = bank.status(b)
        assert (st.mode, st.safe_reason, st.safe_latches) == ("safe", "stale_peer", 1)
        assert dead_from + P - ring_delay <= st.safe_tick <= dead_from + P + ring_delay
        assert st.safe_tick == _expected_stale_latch(b, dead, dead_from, hop_ticks, P)
        i = st.safe_tick - dead_from
        np.testing.assert_array_equal(tau[:i, board_cols(b)], 0.1)
        np.testing.assert_array_equal(tau[i:, board_cols(b)], 0.0)
    assert bank.status(dead).mode == "armed"  # frozen where it died


@pytest.mark.parametrize("hop_ticks", [1, 3])
@pytest.mark.parametrize("stalled", [0, 1, 2])
def test_stalled_link_latches_stale_peer_at_the_threshold_tick(hop_ticks, stalled):
    """Every board keeps ticking, but the link out of board ``stalled`` delivers nothing from tick
    stall_from on. The boards downstream of it latch 'stale_peer' at the tick the threshold gives;
    ``stalled`` itself still hears everyone and stays armed."""
    P = 40
    cfg = make_cfg(hop_ticks=hop_ticks, peer_stale_ticks=P, law_timeout_ticks=NO_TIMEOUT)
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.1, 0.1), apply_tick=0, seq=0)
    stall_from = 100
    n_slots = bank.mem.link_sent.shape[1]
    tau = np.empty((stall_from + P + 3 * hop_ticks + 20, N_JOINTS))
    for k in range(tau.shape[0]):
        tau[k] = run(bank, range(k, k + 1))[0]
        if k >= stall_from:
            bank.mem.link_sent[stalled, k % n_slots] = -1  # the frame of tick k never arrives
    expected = {b: _expected_stale_latch(b, stalled, stall_from, hop_ticks, P) for b in range(N_BOARDS)}
    assert expected[stalled] is None and all(expected[b] is not None for b in range(N_BOARDS) if b != stalled)
    for b in range(N_BOARDS):
        st = bank.status(b)
        if expected[b] is None:
            assert (st.mode, st.safe_reason, st.safe_latches) == ("armed", "", 0)
            np.testing.assert_array_equal(tau[:, board_cols(b)], 0.1)
            continue
        assert (st.mode, st.safe_reason, st.safe_tick, st.safe_latches) == ("safe", "stale_peer", expected[b], 1)
        np.testing.assert_array_equal(tau[: expected[b], board_cols(b)], 0.1)
        np.testing.assert_array_equal(tau[expected[b]:, board_cols(b)], 0.0)
    # Written out for three boards: stalled + 1 hears nobody any more, and its oldest peer state is the one
    # of stalled - 1 (one hop behind the last frame, of tick stall_from - 1); stalled + 2 misses only stalled.
    assert expected == {stalled: None, (stalled + 1) % 3: stall_from - hop_ticks + P, (stalled + 2) % 3: stall_from + P}


@pytest.mark.parametrize(("hop_ticks", "peer_stale_ticks"), [(25, 40), (25, 50), (1, 2), (1, 1)])
def test_stale_threshold_within_the_ring_delay_is_refused(hop_ticks, peer_stale_ticks):
    """A healthy ring holds its farthest peer H * (B - 1) ticks late: a threshold at or below that is refused."""
    delay = hop_ticks * (N_BOARDS - 1)
    with pytest.raises(FirmwareConfigError, match=rf"peer_stale_ticks={peer_stale_ticks} must exceed .* = {delay}"):
        make_cfg(hop_ticks=hop_ticks, peer_stale_ticks=peer_stale_ticks)


@pytest.mark.parametrize("hop_ticks", [1, 25])
def test_healthy_ring_at_the_tightest_accepted_threshold_never_latches(hop_ticks):
    delay = hop_ticks * (N_BOARDS - 1)
    cfg = make_cfg(hop_ticks=hop_ticks, peer_stale_ticks=delay + 1, law_timeout_ticks=NO_TIMEOUT)
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.1, 0.1), apply_tick=0, seq=0)
    n_ticks = 8 * delay + 100
    tau = run(bank, range(0, n_ticks))
    assert [(bank.status(b).mode, bank.status(b).safe_reason) for b in range(N_BOARDS)] == [("armed", "")] * 3
    np.testing.assert_array_equal(tau, 0.1)
    assert [ring_stale_ticks(bank.mem.known_tick[b], b, n_ticks - 1) for b in range(N_BOARDS)] == [delay] * 3


@pytest.mark.parametrize("safe_mode", ["damping", "zero"])
def test_velocity_limit_latches_safe_and_applies_the_safe_law(safe_mode):
    kd = 0.25  # [Nm s/rad]
    cfg = make_cfg(
        velocity_filter="diff", joint_velocity_limit_rad_s=5.0, safe_mode=safe_mode,
        safe_damping_nms_per_rad=kd, law_timeout_ticks=NO_TIMEOUT,
    )  # fmt: skip
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.1, 0.1), apply_tick=0, seq=0)
    # Joint 0 (board 0) at 8 rad/s > limit from tick 20; joint 1 (board 1) at 4 rad/s < limit.
    enc_of = ramp([8.0, 4.0, 0, 0, 0, 0], start_tick=20, dt_s=cfg.dt_s)
    tau = run(bank, range(0, 60), enc_of)
    st = bank.status(0)
    assert (st.mode, st.safe_reason, st.safe_tick) == ("safe", "limit", 21)  # first tick with v = 8
    assert modes(bank)[1:] == ["armed", "armed"]
    np.testing.assert_array_equal(tau[:21, board_cols(0)], 0.1)
    if safe_mode == "damping":
        np.testing.assert_allclose(tau[21:, 0], -kd * 8.0, rtol=1e-9)
        np.testing.assert_array_equal(tau[21:, 3], 0.0)  # joint 3 does not move
    else:
        assert np.all(tau[21:, board_cols(0)] == 0.0)
    np.testing.assert_array_equal(tau[:, board_cols(1)], 0.1)


def test_safe_stays_latched_and_rearm_does_not_revive_the_old_law():
    T, kd, v = 50, 0.3, 2.0  # [ticks], [Nm s/rad], [rad/s]
    cfg = make_cfg(law_timeout_ticks=T, velocity_filter="diff", safe_damping_nms_per_rad=kd)
    enc_of = ramp(v, dt_s=cfg.dt_s)
    safe_nm = -kd * v
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.2, -0.2), apply_tick=1, seq=0)
    run(bank, range(0, 60), enc_of)
    assert bank.status(0).safe_reason == "law_timeout" and bank.status(0).safe_tick == 1 + T + 1
    # Good laws keep arriving and swapping in: the latch holds.
    seq = 1
    for k0 in range(60, 150, 10):
        for b in range(N_BOARDS):
            assert bank.install_law(b, *law((0.7, 0.7)), apply_tick=k0 + 5, seq=seq)
        seq += 1
        tau = run(bank, range(k0, k0 + 10), enc_of)
        np.testing.assert_allclose(tau, safe_nm, rtol=1e-9)
    for b in range(N_BOARDS):
        st = bank.status(b)
        assert (st.mode, st.safe_reason, st.safe_latches, st.law_active) == ("safe", "law_timeout", 1, True)
        assert st.laws_applied == 1 + 9 and st.law_seq == seq - 1
    # Re-arm: armed at once, but the law swapped in during SAFE is not revived.
    for b in range(N_BOARDS):
        bank.request_arm(b)
    tau = run(bank, range(150, 170), enc_of)
    np.testing.assert_allclose(tau, safe_nm, rtol=1e-9)
    for b in range(N_BOARDS):
        st = bank.status(b)
        assert (st.mode, st.safe_reason, st.law_active, st.safe_latches) == ("armed", "", False, 1)
        assert bank.install_law(b, *law((-0.4, 0.4)), apply_tick=170, seq=seq)
    tau = run(bank, range(170, 190), enc_of)
    np.testing.assert_array_equal(tau[:, [0, 1, 4]], -0.4)  # row 0 of each board
    np.testing.assert_array_equal(tau[:, [3, 2, 5]], 0.4)  # row 1
    assert modes(bank) == ["armed"] * 3


def test_rearm_without_a_fresh_law_times_out_again():
    T = 50
    bank = BoardBank(make_cfg(law_timeout_ticks=T))
    arm_all(bank, b_nm=(0.2, 0.2), apply_tick=0, seq=0)
    run(bank, range(0, 60))
    assert bank.status(0).safe_tick == T + 1
    bank.request_arm(0)
    run(bank, range(60, 60 + T + 1))
    assert bank.status(0).mode == "armed"
    run(bank, range(60 + T + 1, 60 + T + 2))
    st = bank.status(0)
    assert (st.mode, st.safe_reason, st.safe_tick, st.safe_latches) == ("safe", "law_timeout", 60 + T + 1, 2)


def test_disarm_goes_idle_with_the_safe_law_and_no_watchdog():
    kd, v = 0.3, 2.0
    cfg = make_cfg(law_timeout_ticks=50, velocity_filter="diff", safe_damping_nms_per_rad=kd)
    enc_of = ramp(v, dt_s=cfg.dt_s)
    bank = BoardBank(cfg)
    arm_all(bank, b_nm=(0.5, 0.5), apply_tick=0, seq=0)
    tau = run(bank, range(0, 30), enc_of)
    np.testing.assert_array_equal(tau, 0.5)
    bank.request_disarm(1)
    tau = run(bank, range(30, 400), enc_of)
    st = bank.status(1)
    assert (st.mode, st.safe_reason, st.law_active, st.safe_latches) == ("idle", "disarmed", False, 0)
    np.testing.assert_allclose(tau[:, board_cols(1)], -kd * v, rtol=1e-9)
    np.testing.assert_array_equal(tau[:20, board_cols(0)], 0.5)  # the other boards are untouched


# -- publishing -------------------------------------------------------------------
@pytest.mark.parametrize("every", [40, 7])
def test_published_state_is_the_boards_own_joints_every_n_ticks(every):
    cfg = make_cfg(publish_every_ticks=every, velocity_filter="diff")
    bank = BoardBank(cfg)
    def enc_of(k):
        return 0.05 * np.arange(N_JOINTS) + 1e-6 * (np.arange(N_JOINTS) + 1) * k * k

    assert bank.published(0)[0] == -1
    for k in range(3 * every + 5):
        run(bank, range(k, k + 1), enc_of)
        t_pub = k - k % every
        for b in range(N_BOARDS):
            tick, q, v = bank.published(b)
            cols = board_cols(b)
            assert tick == t_pub
            assert np.array_equal(q, enc_of(t_pub)[cols])
            v_expected = np.zeros(2) if t_pub == 0 else (enc_of(t_pub) - enc_of(t_pub - 1))[cols] / cfg.dt_s
            np.testing.assert_allclose(v, v_expected, rtol=1e-9, atol=1e-12)
    tick, q, v = bank.published(0)
    q[:] = 99.0
    v[:] = 99.0
    assert not np.any(bank.published(0)[1] == 99.0) and not np.any(bank.published(0)[2] == 99.0)


# -- boundary: board ids -------------------------------------------------------------
@pytest.mark.parametrize("bad_id", [3, -1, 17, "0", 1.0, None])
def test_unknown_board_id_is_refused_with_the_valid_boards(bad_id):
    bank = BoardBank(make_cfg())
    calls = {
        "install_law": lambda: bank.install_law(bad_id, *law((0.1, 0.1)), apply_tick=0, seq=0),
        "request_arm": lambda: bank.request_arm(bad_id),
        "request_disarm": lambda: bank.request_disarm(bad_id),
        "status": lambda: bank.status(bad_id),
    }
    for name, call in calls.items():
        with pytest.raises(FirmwareConfigError, match=r"valid boards: 0\.\.2"):
            call()
    with pytest.raises(FirmwareConfigError, match=r"valid boards: 0\.\.2"):
        BoardBank(make_cfg(), local_ids=(0, bad_id))
    # Nothing reached the firmware memory.
    run(bank, range(0, 5))
    assert modes(bank) == ["idle"] * 3
    assert all(bank.status(b).laws_applied == 0 for b in range(N_BOARDS))


@pytest.mark.parametrize("bad_id", [-1, 3])
def test_readouts_refuse_unknown_board_ids(bad_id):
    bank = BoardBank(make_cfg())
    run(bank, range(0, 1))
    for readout in (bank.published, bank.torque_nm):
        with pytest.raises(FirmwareConfigError, match=r"valid boards: 0\.\.2"):
            readout(bad_id)
