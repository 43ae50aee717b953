"""A board's record of applied laws, its latency pairing, the mailbox's swap log and the plant's pacing,
each on a controlled clock (no fleet, no wall time)."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from vhfi.nodes.board_record import SAMPLE_WINDOW_TICKS, AppliedLaw, AppliedLawRecord, LatencyPairing, law_digest
from vhfi.nodes.dataplane.mailbox import SWAP_SLOTS, SWAPS_DROPPED, SWAPS_OUT, Mailbox, Swap, log_swap
from vhfi.nodes.plant_pacing import Pacer, time_dilation


# -- latency pairing ----------------------------------------------------------------------

def test_latency_pairs_each_swap_with_the_sample_of_its_own_state_tick():
    pairing = LatencyPairing()
    sample_ns = {0: 1_000, 40: 2_000, 80: 3_000, 120: 4_000}
    for tick in (0, 80, 40, 120):  # out of order
        pairing.note_sample(tick, sample_ns[tick])
    assert pairing.note_swap(40, 2_500) == pytest.approx(0.5)  # 500 ns after the sample of tick 40, not of 0 or 80
    assert pairing.pending_samples == 2  # tick 0 can no longer pair: no law is built from a state older than 40
    assert pairing.note_swap(120, 7_000) == pytest.approx(3.0)  # the law from 80 never swapped (superseded)
    assert pairing.pending_samples == 0
    assert pairing.note_swap(160, 9_000) is None  # its sample was never seen (dropped): no latency invented
    assert pairing.latency_us == [pytest.approx(0.5), pytest.approx(3.0)]


def test_latency_pairing_ignores_a_sample_that_came_after_its_swap():
    pairing = LatencyPairing()
    assert pairing.note_swap(40, 5_000) is None
    pairing.note_sample(40, 4_000)  # late; a later swap of another state must not pair with it
    assert pairing.note_swap(80, 6_000) is None
    assert pairing.latency_us == []


def test_pending_samples_stay_bounded_when_no_law_swaps_in():
    # A board never armed, or SAFE, in a long realtime run: samples at 1 kHz (every 40 ticks), no swap.
    pairing = LatencyPairing()
    for tick in range(0, 100 * SAMPLE_WINDOW_TICKS, 40):
        pairing.note_sample(tick, tick * 25_000)
    assert pairing.pending_samples == SAMPLE_WINDOW_TICKS // 40 + 1  # the last window's samples, no more
    # Samples within the window still pair: a law swaps in 2 ms after its state was sampled.
    last = 100 * SAMPLE_WINDOW_TICKS - 40
    assert pairing.note_swap(last - SAMPLE_WINDOW_TICKS, last * 25_000) == pytest.approx(SAMPLE_WINDOW_TICKS * 25.0)
    assert pairing.note_swap(last, last * 25_000 + 2_000_000) == pytest.approx(2000.0)


def test_the_sample_window_leaves_the_pairing_of_a_normal_run_unchanged():
    # Laws a few ms late, every 1 ms: the same latencies with the window as with no bound at all.
    def latencies(pairing):
        for k in range(5000):
            tick = 40 * k
            pairing.note_sample(tick, tick * 25_000)
            if k >= 3 and k % 2 == 0:  # a law from 3 samples ago swaps in; every other one is superseded
                pairing.note_swap(tick - 120, tick * 25_000 + 500)
        return pairing.latency_us

    bounded = latencies(LatencyPairing())
    assert len(bounded) == 2498 and bounded == latencies(LatencyPairing(window_ticks=10**12))
    assert bounded[0] == pytest.approx(3000.5)


# -- the record of applied laws ---------------------------------------------------------------

def test_law_digest_is_sha256_of_little_endian_A_rows_then_b():
    A = np.arange(24, dtype=float).reshape(2, 12) / 7
    b = np.array([0.25, -1.5])
    want = hashlib.sha256(A.astype("<f8").tobytes() + b.astype("<f8").tobytes()).hexdigest()[:16]
    assert law_digest(A, b) == want
    assert law_digest(A.T.copy().T, b) == want  # memory order does not matter, the values do
    assert law_digest(A * 0.5, b) != want and law_digest(A, b[::-1]) != want


def test_record_joins_swaps_with_what_was_accepted_and_forgets_superseded_laws():
    rec = AppliedLawRecord()
    A = np.zeros((2, 12))
    for seq, b in ((10, 1.0), (11, 2.0), (12, 3.0)):
        rec.note_accepted(seq, "linearizer", A_rows=A, b_nm=np.full(2, b))
    rec.note_accepted(10**15, "intruder", A_rows=A, b_nm=np.full(2, 2.0))
    assert rec.note_swap(10, state_tick=800, tick=840) == AppliedLaw(10, "linearizer", 800, 840,
                                                                     law_digest(A, np.full(2, 1.0)))  # fmt: skip
    rec.note_swap(12, state_tick=960, tick=1001)  # 11 was superseded in the mailbox
    assert [(e.seq, e.sender, e.tick) for e in rec.applied] == [(10, "linearizer", 840), (12, "linearizer", 1001)]
    assert rec.applied[1].digest == law_digest(A, np.full(2, 3.0))
    # An accepted law is in the record only if it swapped in; one that swaps in is, with its signature.
    assert rec.note_swap(11, 880, 1100).sender is None  # forgotten once superseded: never claimed as applied
    intruder = rec.note_swap(10**15, 0, 1200)
    assert intruder.sender == "intruder" and intruder.digest == law_digest(A, np.full(2, 2.0))
    assert rec.to_json()["laws"][0] == {"seq": 10, "sender": "linearizer", "state_tick": 800, "tick": 840,
                                        "digest": law_digest(A, np.full(2, 1.0))}  # fmt: skip


def test_record_keeps_the_newest_laws_and_counts_the_dropped_oldest():
    rec = AppliedLawRecord(kept=3)
    for seq in range(3):
        rec.note_accepted(seq, "linearizer", np.zeros((2, 12)), np.zeros(2))
        rec.note_swap(seq, seq, seq + 40)
    assert [e.seq for e in rec.applied] == [0, 1, 2] and rec.dropped == 0  # full, nothing dropped yet
    for seq in range(3, 5):
        rec.note_accepted(seq, "linearizer", np.zeros((2, 12)), np.zeros(2))
        rec.note_swap(seq, seq, seq + 40)
    assert [e.seq for e in rec.applied] == [2, 3, 4] and rec.dropped == 2
    assert [law["seq"] for law in rec.to_json()["laws"]] == [2, 3, 4] and rec.to_json()["dropped"] == 2


# -- the firmware's swap log (compiled) -------------------------------------------------------

def test_swap_log_carries_seq_and_tick_and_counts_drops_when_full():
    mb = Mailbox(12)
    timespec = np.zeros(2, dtype=np.int64)
    log_swap(mb.memory, 800, 123456789, 840, timespec)
    log_swap(mb.memory, 880, 123456790, 920, timespec)
    swaps = mb.take_swaps()
    assert [(s.state_tick, s.seq, s.tick) for s in swaps] == [(800, 123456789, 840), (880, 123456790, 920)]
    assert all(isinstance(s, Swap) for s in swaps) and swaps[0].wall_ns <= swaps[1].wall_ns
    assert mb.take_swaps() == []
    for n in range(SWAP_SLOTS + 5):  # nobody takes them: the log fills, and the firmware never waits
        log_swap(mb.memory, n, n, n, timespec)
    assert mb.ctr[SWAPS_DROPPED] == 5 and mb.ctr[SWAPS_OUT] == 2 + SWAP_SLOTS
    assert [s.seq for s in mb.take_swaps()] == list(range(SWAP_SLOTS))


# -- the plant's pacing -------------------------------------------------------------------------

class FakeClock:
    def __init__(self, t_s: float = 100.0):
        self.t_s = t_s
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t_s

    def sleep(self, dt_s: float) -> None:
        self.sleeps.append(dt_s)
        self.t_s += dt_s


TICK_S = 25e-6


def test_pacer_sleeps_until_the_chunk_deadline():
    clock = FakeClock()
    pacer = Pacer(TICK_S, overrun_after_s=40 * TICK_S, clock=clock, sleep=clock.sleep)
    pacer.start()
    clock.t_s += 0.0004  # ticks 0..39 (deadline 1 ms) took 0.4 ms
    assert pacer.after_chunk(39) == pytest.approx(-0.0006)
    assert clock.sleeps == [pytest.approx(0.0006)] and pacer.elapsed_s() == pytest.approx(0.001)
    clock.t_s += 0.001  # ticks 40..79 end exactly at their deadline of 2 ms: no sleep, no overrun
    assert pacer.after_chunk(79) == pytest.approx(0.0, abs=1e-12)
    assert len(clock.sleeps) == 1 and pacer.overruns == 0


def test_pacer_counts_an_overrun_when_a_chunk_ends_more_than_one_chunk_late():
    clock = FakeClock()
    pacer = Pacer(TICK_S, overrun_after_s=40 * TICK_S, clock=clock, sleep=clock.sleep)
    pacer.start()
    clock.t_s += 0.0019  # deadline 1 ms: 0.9 ms late, within one chunk
    pacer.after_chunk(39)
    assert pacer.overruns == 0 and clock.sleeps == []
    clock.t_s += 0.0012  # deadline 2 ms, ends at 3.1 ms: 1.1 ms late
    assert pacer.after_chunk(79) == pytest.approx(0.0011)
    assert pacer.overruns == 1 and clock.sleeps == []  # a late plant never sleeps to catch up


def test_time_dilation_is_wall_time_over_simulated_time():
    assert time_dilation(6.0, 2.0) == 3.0
    assert time_dilation(1.0, 4.0) == 0.25
    assert time_dilation(1.0, 0.0) is None
