"""Between a board's two threads: the 40 kHz firmware thread and its communication thread.

On a uOmodri the control interrupt never waits for the network. A board
process mirrors that: its firmware thread runs compiled code, without the GIL,
for the whole run, and its communication thread (Python, Zenoh) hands it laws
and arm commands and takes its 1 kHz state samples. They meet here: plain
arrays, each slot written by one side only, and counters written with atomic
stores after the slot they announce.

    counters   int64  see the names below; "in" counters are the comm thread's,
                      "out" and "taken" counters the firmware thread's (except
                      SAMPLES_TAKEN, which the comm thread advances)
    law_meta   int64  (LAW_SLOTS, 3)   apply_tick, seq, state_tick
    law_A      f8     (LAW_SLOTS, 2, 2n) the board's rows of A
    law_b      f8     (LAW_SLOTS, 2)
    law_b_dot  f8     (LAW_SLOTS, 2)   the time term ḃ (zeros for none)
    law_quat   f8     (LAW_SLOTS, 4)   a floating robot's law's attitude q_k (the identity on a stand)
    law_b_no_imu f8   (LAW_SLOTS, 2)   its b with the IMU's columns frozen at x_k (b itself on a stand)
    arm        int64  (LAW_SLOTS, 2)   request (ARM_ARM | ARM_DISARM), at_tick (-1: the next tick)
    sample_i   int64  (SAMPLE_SLOTS, 5) tick, mode, reason, law_seq, monotonic ns
    sample_f   f8     (SAMPLE_SLOTS, 6) q_rad (2), v_rad_s (2), tau_nm (2)
    swap       int64  (SWAP_SLOTS, 4)  of the law swapped in: state tick, monotonic ns, seq, swap tick

About 300 lines, one concept: both sides of this layout stay in one module, so that each slot's writer and
reader can be read together.
"""

from __future__ import annotations

import pathlib
import threading
from typing import NamedTuple

import numba
import numpy as np

from vhfi.boards.jit_cache import BOARDS_FOLDER, flush_stale_caches
from vhfi.boards.bank import UNIT_QUAT
from vhfi.boards.stage import law_pending, stage_arm, stage_law

from vhfi.nodes.dataplane.atomics import (
    WAIT_OK,
    atomic_load,
    atomic_store,
    clock_gettime,
    load_acquire,
    publish,
    sleep_until_at_least,
    store_seq_cst,
)

(
    LAWS_IN, LAWS_TAKEN, ARMS_IN, ARMS_TAKEN, SAMPLES_OUT, SAMPLES_TAKEN, SWAPS_OUT, SWAPS_TAKEN,
    READY_APPLY, HALT, HOT_EXITED, LAW_WAITS_GIVEN_UP, SAMPLES_DROPPED, LAWS_SUPERSEDED, SWAPS_DROPPED,
) = range(15)  # fmt: skip
N_COUNTERS = 16

LAW_SLOTS = 16  # laws in flight: more than any latency/period ratio we run
SAMPLE_SLOTS = 64  # 64 ms of 1 kHz samples
SWAP_SLOTS = 64

# Columns of law_meta and arm.
META_APPLY_TICK, META_SEQ, META_STATE_TICK = range(3)
ARM_REQUEST, ARM_AT_TICK = range(2)
ARM_NEXT_TICK = -1  # ARM_AT_TICK for "at the next tick the firmware runs" (realtime)

CLOCK_MONOTONIC = 1


@numba.njit(nogil=True, cache=True)
def monotonic_ns(timespec) -> int:
    """CLOCK_MONOTONIC in ns, callable from compiled code; ``timespec`` is an int64[2] scratch array."""
    clock_gettime(CLOCK_MONOTONIC, timespec.ctypes.data)
    return timespec[0] * 1_000_000_000 + timespec[1]


class Swap(NamedTuple):
    """One law swap, as the firmware thread logged it."""

    state_tick: int  # the state the law was built from
    wall_ns: int  # CLOCK_MONOTONIC at the swap
    seq: int  # the law's seq
    tick: int  # the tick the law swapped in at


class MailboxMemory(NamedTuple):
    """A mailbox's arrays, as the compiled firmware side takes them (see the module's docstring)."""

    ctr: np.ndarray
    sleepers: np.ndarray
    law_meta: np.ndarray
    law_A: np.ndarray
    law_b: np.ndarray
    law_b_dot: np.ndarray
    law_quat: np.ndarray
    law_b_no_imu: np.ndarray
    arm: np.ndarray
    sample_i: np.ndarray
    sample_f: np.ndarray
    swap: np.ndarray


class Sample(NamedTuple):
    """One 1 kHz sample the firmware thread left for the comm thread (a board's; the IMU member's carries other
    values in the same slots: nodes/dataplane/imu_loop.py)."""

    tick: int
    mode: int  # a board mode code (boards/state.py)
    reason: int  # a SAFE reason code
    law_seq: int
    wall_ns: int  # CLOCK_MONOTONIC when it was taken
    values: np.ndarray  # (6,) q_rad (2), v_rad_s (2), tau_nm (2)

    @property
    def q_rad(self) -> np.ndarray:
        return self.values[0:2]

    @property
    def v_rad_s(self) -> np.ndarray:
        return self.values[2:4]

    @property
    def tau_nm(self) -> np.ndarray:
        return self.values[4:6]


class Mailbox:
    """One board's mailbox. The comm-thread side is the methods; the firmware side is compiled (below)."""

    def __init__(self, n_state: int):
        self.ctr = np.zeros(N_COUNTERS, dtype=np.int64)
        self.ctr[READY_APPLY] = -1
        self.sleepers = np.zeros(N_COUNTERS, dtype=np.int64)
        self.law_meta = np.zeros((LAW_SLOTS, 3), dtype=np.int64)
        self.law_A = np.zeros((LAW_SLOTS, 2, n_state))
        self.law_b = np.zeros((LAW_SLOTS, 2))
        self.law_b_dot = np.zeros((LAW_SLOTS, 2))
        self.law_quat = np.zeros((LAW_SLOTS, 4))
        self.law_b_no_imu = np.zeros((LAW_SLOTS, 2))
        self.arm = np.zeros((LAW_SLOTS, 2), dtype=np.int64)
        self.sample_i = np.zeros((SAMPLE_SLOTS, 5), dtype=np.int64)
        self.sample_f = np.zeros((SAMPLE_SLOTS, 6))
        self.swap = np.zeros((SWAP_SLOTS, 4), dtype=np.int64)
        self._timespec = np.zeros(2, dtype=np.int64)
        self._lock = threading.Lock()  # Zenoh may call back on more than one thread
        self._newest_apply = -1  # of the laws posted
        self._newest_withheld = -1  # of the apply ticks no law comes for
        self._armed_once = False

        self.memory = MailboxMemory(ctr=self.ctr, sleepers=self.sleepers, law_meta=self.law_meta, law_A=self.law_A,
                                    law_b=self.law_b, law_b_dot=self.law_b_dot, law_quat=self.law_quat,
                                    law_b_no_imu=self.law_b_no_imu, arm=self.arm, sample_i=self.sample_i,
                                    sample_f=self.sample_f, swap=self.swap)  # fmt: skip

    # -- comm thread -------------------------------------------------------
    def post_law(self, A_rows, b_nm, apply_tick: int, seq: int, state_tick: int, b_dot_nm_s=None, base_quat=None,
                 b_no_imu_nm=None) -> bool:  # fmt: skip
        """Queue a validated law (b_dot_nm_s None: no time term; base_quat and b_no_imu_nm None: a robot on a
        stand); False when every slot is in flight (nothing is written then)."""
        with self._lock:
            n = int(self.ctr[LAWS_IN])
            if n - atomic_load(self.ctr, LAWS_TAKEN) >= LAW_SLOTS:
                return False
            i = n % LAW_SLOTS
            self.law_A[i] = A_rows
            self.law_b[i] = b_nm
            self.law_b_dot[i] = 0.0 if b_dot_nm_s is None else b_dot_nm_s
            self.law_quat[i] = UNIT_QUAT if base_quat is None else base_quat
            self.law_b_no_imu[i] = b_nm if b_no_imu_nm is None else b_no_imu_nm
            self.law_meta[i, META_APPLY_TICK] = apply_tick
            self.law_meta[i, META_SEQ] = seq
            self.law_meta[i, META_STATE_TICK] = state_tick
            publish(self.ctr, self.sleepers, LAWS_IN, n + 1)
            self._newest_apply = max(self._newest_apply, int(apply_tick))
            self._announce()
            return True

    def post_withheld(self, apply_tick: int) -> None:
        """No law comes for apply_tick (its linearization was rejected): lockstep may run past it on the current law."""
        with self._lock:
            self._newest_withheld = max(self._newest_withheld, int(apply_tick))
            self._announce()

    def post_arm(self, request: int, at_tick: int) -> bool:
        """Queue ARM_ARM or ARM_DISARM for at_tick (ARM_NEXT_TICK: the next tick); False when full."""
        with self._lock:
            n = int(self.ctr[ARMS_IN])
            if n - atomic_load(self.ctr, ARMS_TAKEN) >= LAW_SLOTS:
                return False
            self.arm[n % LAW_SLOTS, ARM_REQUEST] = request
            self.arm[n % LAW_SLOTS, ARM_AT_TICK] = at_tick
            publish(self.ctr, self.sleepers, ARMS_IN, n + 1)
            self._armed_once = True
            self._announce()
            return True

    def _announce(self) -> None:
        # Lockstep: the law due at tick a may run once it and an arm command are here; a withheld tick needs
        # neither. Laws and withheld ticks come in apply order, so a withheld tick also vouches for the laws
        # before it, except while the first law still waits for its arm command.
        if self._armed_once:
            ready = max(self._newest_apply, self._newest_withheld)
        elif self._newest_apply < 0:
            ready = self._newest_withheld  # no law yet, so nothing to arm: the board stays idle, as in-process
        else:
            return
        if ready > self.ctr[READY_APPLY]:
            publish(self.ctr, self.sleepers, READY_APPLY, ready)

    def halt(self) -> None:
        """Ask the firmware thread to return at its next tick (or wait)."""
        publish(self.ctr, self.sleepers, HALT, 1)

    def wait_samples(self, timeout_ms: int) -> int:
        """Sleep (GIL released) until a sample is ready or about timeout_ms passed; how many are ready."""
        taken = int(self.ctr[SAMPLES_TAKEN])
        sleep_until_at_least(self.ctr, self.sleepers, SAMPLES_OUT, taken + 1, self.ctr, HOT_EXITED, timeout_ms,
                             self._timespec)  # fmt: skip
        return int(atomic_load(self.ctr, SAMPLES_OUT)) - taken

    def take_sample(self) -> Sample | None:
        """The oldest untaken sample, or None."""
        taken = int(self.ctr[SAMPLES_TAKEN])
        if atomic_load(self.ctr, SAMPLES_OUT) <= taken:
            return None
        i = taken % SAMPLE_SLOTS
        tick, mode, reason, law_seq, wall_ns = (int(v) for v in self.sample_i[i])
        f = self.sample_f[i].copy()
        atomic_store(self.ctr, SAMPLES_TAKEN, taken + 1)
        if self.sleepers[SAMPLES_TAKEN] > 0:  # a lockstep firmware thread waits for room
            publish(self.ctr, self.sleepers, SAMPLES_TAKEN, taken + 1)
        return Sample(tick, mode, reason, law_seq, wall_ns, f)

    def take_swaps(self) -> list[Swap]:
        """The law swaps since the last call, oldest first."""
        out = []
        taken = int(self.ctr[SWAPS_TAKEN])
        end = int(atomic_load(self.ctr, SWAPS_OUT))
        for n in range(taken, end):
            out.append(Swap(*(int(v) for v in self.swap[n % SWAP_SLOTS])))
        atomic_store(self.ctr, SWAPS_TAKEN, end)
        return out


# -- firmware thread (compiled) --------------------------------------------
# The mailbox queues and hands over; the stager (boards/stage.py) writes the firmware's memory, which
# these functions pass through without reading.
@numba.njit(nogil=True, cache=True)
def take_arms(b, k, mb, fw):
    """Hand every queued arm request of board b to the stager; ARM_NEXT_TICK means this tick k."""
    n_in = load_acquire(mb.ctr, ARMS_IN)
    n = mb.ctr[ARMS_TAKEN]
    if n == n_in:
        return  # the usual tick: nothing came, and no fenced store either
    while n < n_in:
        i = n % LAW_SLOTS
        at = mb.arm[i, ARM_AT_TICK]
        stage_arm(fw, b, mb.arm[i, ARM_REQUEST], k if at == ARM_NEXT_TICK else at)
        n += 1
    store_seq_cst(mb.ctr, ARMS_TAKEN, n)


@numba.njit(nogil=True, cache=True)
def take_laws(b, k, realtime, mb, fw):
    """Hand queued laws of board b to the stager.

    Lockstep: the oldest one, once no law is pending; it swaps in at its own
    apply tick. Realtime: every arrived one, the newest winning, to swap in at
    this very tick; each one it replaces is counted in LAWS_SUPERSEDED.
    """
    ctr = mb.ctr
    n_in = load_acquire(ctr, LAWS_IN)
    n0 = n = ctr[LAWS_TAKEN]
    while n < n_in:
        if not realtime and law_pending(fw, b):
            break
        i = n % LAW_SLOTS
        apply_tick = k if realtime else mb.law_meta[i, META_APPLY_TICK]
        if stage_law(fw, b, mb.law_A[i], mb.law_b[i], mb.law_b_dot[i], apply_tick, mb.law_meta[i, META_SEQ],
                     mb.law_meta[i, META_STATE_TICK], mb.law_quat[i], mb.law_b_no_imu[i]):  # fmt: skip
            ctr[LAWS_SUPERSEDED] += 1
        n += 1
    if n != n0:
        store_seq_cst(ctr, LAWS_TAKEN, n)


@numba.njit(nogil=True, cache=True)
def put_sample(mb, realtime, tick, mode, reason, law_seq, q_v, tau_nm, timespec, max_sleeps):
    """Leave the 1 kHz sample (q_v: q0, q1, v0, v1; tau_nm: 2) for the comm thread. Lockstep waits for room
    (every sample must reach the controller); realtime never waits and counts a dropped sample."""
    ctr = mb.ctr
    n = ctr[SAMPLES_OUT]
    if n - load_acquire(ctr, SAMPLES_TAKEN) >= SAMPLE_SLOTS:
        if realtime:
            ctr[SAMPLES_DROPPED] += 1
            return WAIT_OK
        status = sleep_until_at_least(ctr, mb.sleepers, SAMPLES_TAKEN, n - SAMPLE_SLOTS + 1, ctr, HALT, max_sleeps,
                                      timespec)  # fmt: skip
        if status != WAIT_OK:
            return status
    i = n % SAMPLE_SLOTS
    mb.sample_i[i, 0] = tick
    mb.sample_i[i, 1] = mode
    mb.sample_i[i, 2] = reason
    mb.sample_i[i, 3] = law_seq
    mb.sample_i[i, 4] = monotonic_ns(timespec)
    for j in range(4):
        mb.sample_f[i, j] = q_v[j]
    mb.sample_f[i, 4] = tau_nm[0]
    mb.sample_f[i, 5] = tau_nm[1]
    publish(ctr, mb.sleepers, SAMPLES_OUT, n + 1)
    return WAIT_OK


@numba.njit(nogil=True, cache=True)
def log_swap(mb, state_tick, seq, k, timespec):
    """Note a law swap (latency figures, record of applied laws); dropped and counted, never waited for,
    when the log is full."""
    ctr, swap = mb.ctr, mb.swap
    n = ctr[SWAPS_OUT]
    if n - load_acquire(ctr, SWAPS_TAKEN) < SWAP_SLOTS:
        i = n % SWAP_SLOTS
        swap[i, 0] = state_tick
        swap[i, 1] = monotonic_ns(timespec)
        swap[i, 2] = seq
        swap[i, 3] = k
        store_seq_cst(ctr, SWAPS_OUT, n + 1)
    else:
        ctr[SWAPS_DROPPED] += 1


flush_stale_caches(globals(), (BOARDS_FOLDER, pathlib.Path(__file__).resolve().parent))
