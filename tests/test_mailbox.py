"""A board's mailbox (nodes/dataplane/mailbox.py), both sides called directly, in one thread.

The comm-thread side queues; the compiled firmware side hands over to the stager, in order, each law once.
"""

from __future__ import annotations

import numpy as np

from vhfi.boards.bank import BoardBank
from vhfi.boards.config import FirmwareConfig
from vhfi.boards.state import ARM_ARM, ARM_DISARM, F_ARM_REQ, F_ARM_TICK, F_LAW_SEQ, F_N_SWAPS, F_PEND_APPLY
from vhfi.nodes.dataplane.atomics import WAIT_OK
from vhfi.nodes.dataplane.mailbox import (
    ARM_NEXT_TICK,
    ARMS_TAKEN,
    LAW_SLOTS,
    LAWS_IN,
    LAWS_SUPERSEDED,
    LAWS_TAKEN,
    SAMPLE_SLOTS,
    SAMPLES_DROPPED,
    SWAP_SLOTS,
    SWAPS_DROPPED,
    Mailbox,
    log_swap,
    put_sample,
    take_arms,
    take_laws,
)

BOLT_JOINT_INDEX = ((0, 3), (1, 2), (4, 5))
N_STATE = 12
BOARD = 1
NO_TIMEOUT = 10_000_000


def bank() -> BoardBank:
    cfg = FirmwareConfig(joint_index=BOLT_JOINT_INDEX, law_timeout_ticks=NO_TIMEOUT, peer_stale_ticks=NO_TIMEOUT)
    return BoardBank(cfg, local_ids=[BOARD])


def law(i: int) -> tuple[np.ndarray, np.ndarray]:
    """Law number i: every entry names it."""
    return np.full((2, N_STATE), float(i)), np.array([i, -i], dtype=np.float64)


def test_lockstep_hands_laws_over_in_order_each_once_at_its_apply_tick():
    mb, bk = Mailbox(N_STATE), bank()
    apply_ticks = [10 + 7 * i for i in range(2 * LAW_SLOTS)]  # more laws than slots: the queue wraps
    posted, swaps = 0, []
    enc, tau = np.zeros(6), np.zeros(6)
    st = bk.mem.status[BOARD]
    for k in range(apply_ticks[-1] + 2):
        while posted < len(apply_ticks) and mb.post_law(*law(posted), apply_ticks[posted], posted, posted):
            posted += 1
        take_arms(BOARD, k, mb.memory, bk.mem)
        take_laws(BOARD, k, False, mb.memory, bk.mem)
        n_swaps = st[F_N_SWAPS]
        bk.tick(k, enc, tau)
        if st[F_N_SWAPS] != n_swaps:
            seq = int(st[F_LAW_SEQ])
            assert np.array_equal(bk.mem.law_A[BOARD], law(seq)[0]) and np.array_equal(bk.mem.law_b[BOARD], law(seq)[1])
            swaps.append((seq, k))
    assert swaps == [(i, a) for i, a in enumerate(apply_ticks)]  # in order, nothing lost, nothing doubled
    assert mb.ctr[LAWS_TAKEN] == mb.ctr[LAWS_IN] == len(apply_ticks)
    assert mb.ctr[LAWS_SUPERSEDED] == 0


def test_lockstep_never_replaces_a_pending_law():
    mb, bk = Mailbox(N_STATE), bank()
    for i in range(3):
        assert mb.post_law(*law(i), 100 + i, i, i)
    take_laws(BOARD, 0, False, mb.memory, bk.mem)
    take_laws(BOARD, 1, False, mb.memory, bk.mem)
    assert mb.ctr[LAWS_TAKEN] == 1 and bk.mem.status[BOARD, F_PEND_APPLY] == 100


def test_realtime_stages_the_newest_law_for_this_tick_and_counts_the_superseded():
    mb, bk = Mailbox(N_STATE), bank()
    for i in range(3):
        assert mb.post_law(*law(i), 500 + i, i, i)
    take_laws(BOARD, 42, True, mb.memory, bk.mem)
    assert mb.ctr[LAWS_TAKEN] == 3 and mb.ctr[LAWS_SUPERSEDED] == 2
    assert bk.mem.status[BOARD, F_PEND_APPLY] == 42  # the first tick after it arrived, not its apply tick
    assert np.array_equal(bk.mem.pend_A[BOARD], law(2)[0])


def test_a_full_queue_refuses_a_law_and_writes_nothing():
    mb, bk = Mailbox(N_STATE), bank()
    for i in range(LAW_SLOTS):
        assert mb.post_law(*law(i), 10 + i, i, i)
    before = (mb.law_A.copy(), mb.law_meta.copy(), int(mb.ctr[LAWS_IN]))
    assert mb.post_law(*law(99), 999, 99, 99) is False
    assert np.array_equal(mb.law_A, before[0]) and np.array_equal(mb.law_meta, before[1])
    assert mb.ctr[LAWS_IN] == before[2] == LAW_SLOTS
    take_laws(BOARD, 0, False, mb.memory, bk.mem)  # room again: the refused law never comes out
    assert mb.post_law(*law(LAW_SLOTS), 10 + LAW_SLOTS, LAW_SLOTS, LAW_SLOTS)


def test_arm_requests_reach_the_stager_in_order_with_next_tick_resolved():
    mb, bk = Mailbox(N_STATE), bank()
    assert mb.post_arm(ARM_ARM, ARM_NEXT_TICK)
    take_arms(BOARD, 7, mb.memory, bk.mem)
    st = bk.mem.status[BOARD]
    assert (st[F_ARM_REQ], st[F_ARM_TICK]) == (ARM_ARM, 7)
    assert mb.post_arm(ARM_ARM, 30) and mb.post_arm(ARM_DISARM, 40)
    take_arms(BOARD, 8, mb.memory, bk.mem)
    assert (st[F_ARM_REQ], st[F_ARM_TICK]) == (ARM_DISARM, 40)  # the later request stands
    assert mb.ctr[ARMS_TAKEN] == 3
    for _ in range(LAW_SLOTS):
        assert mb.post_arm(ARM_ARM, 50)
    assert mb.post_arm(ARM_ARM, 60) is False  # full: refused, for the caller to count


def test_samples_come_out_in_order_and_a_full_realtime_queue_counts_the_dropped():
    mb = Mailbox(N_STATE)
    timespec = np.zeros(2, dtype=np.int64)
    n = SAMPLE_SLOTS + 5
    for i in range(n):
        q_v, tau = np.array([i, i + 0.25, i + 0.5, i + 0.75]), np.array([-i, i + 0.125])
        assert put_sample(mb.memory, True, 40 * i, 1, 0, i, q_v, tau, timespec, 1) == WAIT_OK
    assert mb.ctr[SAMPLES_DROPPED] == 5
    for i in range(SAMPLE_SLOTS):
        s = mb.take_sample()
        assert (s.tick, s.mode, s.reason, s.law_seq) == (40 * i, 1, 0, i)
        assert list(s.q_rad) == [i, i + 0.25] and list(s.v_rad_s) == [i + 0.5, i + 0.75]
        assert list(s.tau_nm) == [-i, i + 0.125] and s.wall_ns > 0
    assert mb.take_sample() is None


def test_swaps_are_logged_in_order_and_an_overflow_is_counted():
    mb = Mailbox(N_STATE)
    timespec = np.zeros(2, dtype=np.int64)
    for i in range(SWAP_SLOTS + 3):
        log_swap(mb.memory, 100 + i, i, 140 + i, timespec)
    assert mb.ctr[SWAPS_DROPPED] == 3
    swaps = mb.take_swaps()
    assert [(s.state_tick, s.seq, s.tick) for s in swaps] == [(100 + i, i, 140 + i) for i in range(SWAP_SLOTS)]
    assert mb.take_swaps() == []
