"""What a board process records about its laws: which ones it applied, and how late.

Pure bookkeeping of the communication thread, fed with what the Zenoh callback
accepted and the swaps the firmware thread logged (`dataplane/mailbox.py`).
Every instant is a parameter, so tests drive it with a fake clock.
"""

from __future__ import annotations

import hashlib
import threading
from collections import deque
from typing import NamedTuple

import numpy as np

from vhfi.boards.config import TICK_HZ

APPLIED_LAWS_KEPT = 20_000  # newest entries in a board's result; older ones are dropped and counted
ACCEPTED_KEPT = 256  # accepted laws waiting for their swap; far more than the mailbox's 16 slots
SAMPLE_WINDOW_TICKS = TICK_HZ  # 1 s of ticks: a sample older than the newest by more never pairs (laws are ms late)


def law_digest(A_rows: np.ndarray, b_nm: np.ndarray, b_dot_nm_s: np.ndarray | None = None) -> str:
    """SHA-256 (16 hex digits) of A_rows, b, then ḃ when the law has a time term, as little-endian float64 in C
    order (a law without one keeps the digest it had before the term existed)."""
    h = hashlib.sha256(np.ascontiguousarray(A_rows, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(b_nm, dtype="<f8").tobytes())
    if b_dot_nm_s is not None:
        h.update(np.ascontiguousarray(b_dot_nm_s, dtype="<f8").tobytes())
    return h.hexdigest()[:16]


class AcceptedLaw(NamedTuple):
    sender: str
    digest: str


class AppliedLaw(NamedTuple):
    """One law the firmware swapped in: who sent it, which one, and at which tick."""

    seq: int
    sender: str | None  # None: the accepted law had been forgotten (should never happen)
    state_tick: int
    tick: int  # the swap tick
    digest: str | None


class AppliedLawRecord:
    """Joins accepted laws (by seq) with the firmware's swaps: the board's record of the laws it applied.

    Keeps the newest `kept` entries (as the result keeps the newest latencies); `dropped` counts the older ones.
    """

    def __init__(self, kept: int = APPLIED_LAWS_KEPT):
        self._accepted: dict[int, AcceptedLaw] = {}
        self._lock = threading.Lock()  # accepted on Zenoh's threads, swapped on the comm thread
        self.applied: deque[AppliedLaw] = deque(maxlen=kept)
        self.dropped = 0

    def note_accepted(self, seq: int, sender: str, A_rows, b_nm, b_dot_nm_s=None) -> None:
        with self._lock:
            self._accepted[int(seq)] = AcceptedLaw(sender, law_digest(A_rows, b_nm, b_dot_nm_s))
            while len(self._accepted) > ACCEPTED_KEPT:
                del self._accepted[min(self._accepted)]

    def note_swap(self, seq: int, state_tick: int, tick: int) -> AppliedLaw:
        with self._lock:
            law = self._accepted.pop(int(seq), None)
            # Seqs only grow at a board, so an older accepted law was superseded: it will never swap in.
            for old in [s for s in self._accepted if s < seq]:
                del self._accepted[old]
        entry = AppliedLaw(int(seq), law.sender if law else None, int(state_tick), int(tick),
                           law.digest if law else None)  # fmt: skip
        if len(self.applied) == self.applied.maxlen:
            self.dropped += 1  # the append below pushes out the oldest
        self.applied.append(entry)
        return entry

    def to_json(self) -> dict:
        return {"laws": [e._asdict() for e in self.applied], "dropped": self.dropped}


class LatencyPairing:
    """Latency from the firmware's sample of tick k to its swap of the law built from the state of tick k.

    Both instants come from the same clock of the same thread; a swap whose sample was
    never seen (dropped, or before the run) gives no latency. Samples are noted at 1 kHz even when
    no law swaps in (a board never armed, or SAFE), so those older than the newest by more than
    `window_ticks` are forgotten: the pending samples stay bounded.
    """

    def __init__(self, window_ticks: int = SAMPLE_WINDOW_TICKS):
        self._window_ticks = window_ticks
        self._sample_ns: dict[int, int] = {}  # insertion order is tick order: the firmware samples in order
        self.latency_us: list[float] = []

    def note_sample(self, tick: int, wall_ns: int) -> None:
        self._sample_ns[tick] = wall_ns
        while (oldest := next(iter(self._sample_ns))) < tick - self._window_ticks:
            del self._sample_ns[oldest]

    def note_swap(self, state_tick: int, swap_ns: int) -> float | None:
        sampled = self._sample_ns.pop(state_tick, None)
        latency = None
        if sampled is not None:
            latency = (swap_ns - sampled) / 1e3
            self.latency_us.append(latency)
        # No later law is built from an older state.
        for old in [t for t in self._sample_ns if t < state_tick]:
            del self._sample_ns[old]
        return latency

    @property
    def pending_samples(self) -> int:
        return len(self._sample_ns)
