"""Sequence-gap accounting per stream: what was missing, reordered, duplicated, and where a sender restarted.

A stream is what one sender numbers consecutively (recorder.stream_of). Within
one epoch of a stream the span is [lowest, highest] seq seen; a seq in that
span never seen is missing, and a late arrival fills its gap (reordered, not
missing). A seq seen before is a duplicate and is not received twice.

Publishers seed seq from wall-clock µs (nodes/runtime.first_seq), so a
restarted sender jumps far ahead of its old seq: a jump of more than
EPOCH_JUMP ahead starts a new epoch (a restart), not EPOCH_JUMP losses. Seeds
only grow, so an arrival more than EPOCH_JUMP below the highest seq is a very
late one (or a duplicate of one, or from before a restart), never a restart:
it is counted as stale, neither received nor a restart. Gaps that old are final
(missing) and stop being tracked, which also bounds the memory per stream.
"""

from __future__ import annotations

import collections
import dataclasses

EPOCH_JUMP = 10_000  # [seq] 10 s of a 1 kHz stream; a restart after 10 ms of a node's life jumps further


@dataclasses.dataclass(frozen=True)
class StreamCounts:
    """One stream's counts; received + missing = span (the seqs the sender numbered, summed over epochs)."""

    received: int  # distinct seqs seen
    missing: int  # seqs inside an epoch's span never seen
    reordered: int  # arrivals below the highest seq seen that filled a gap
    duplicate: int  # arrivals of a seq already seen
    stale: int  # arrivals more than EPOCH_JUMP below the highest seq: too late to tell a fill from a duplicate
    restarts: int  # new epochs after a jump of more than EPOCH_JUMP ahead
    first_seq: int  # lowest seq of the current epoch
    last_seq: int  # highest seq of the current epoch
    span: int


class _Stream:
    """One stream's state: the current epoch's bounds and its open gaps (each within EPOCH_JUMP of the top)."""

    def __init__(self, seq: int):
        self.first = self.last = seq
        self.open: set[int] = set()  # gaps that a late arrival may still fill
        self.open_order: collections.deque[int] = collections.deque()  # the same, ascending (lazily pruned)
        self.received = 1
        self.closed_missing = 0  # gaps of past epochs, or older than EPOCH_JUMP: final
        self.closed_span = 0  # the spans of past epochs
        self.reordered = self.duplicate = self.stale = self.restarts = 0

    def see(self, seq: int) -> None:
        if seq > self.last + EPOCH_JUMP:
            self._new_epoch(seq)
        elif seq < self.last - EPOCH_JUMP:  # its gap, if it had one, is already final: the span is unchanged
            self.stale += 1
        elif seq > self.last:
            self.open.update(range(self.last + 1, seq))
            self.open_order.extend(range(self.last + 1, seq))
            self.last = seq
            self.received += 1
            self._close_old_gaps()
        elif seq in self.open:
            self.open.discard(seq)
            self.received += 1
            self.reordered += 1
        elif seq < self.first:  # below the span (a late joiner's first seq was itself late): widen it
            self.open.update(range(seq + 1, self.first))
            self.open_order.extendleft(range(self.first - 1, seq, -1))
            self.first = seq
            self.received += 1
            self.reordered += 1
        else:
            self.duplicate += 1

    def _new_epoch(self, seq: int) -> None:
        self.closed_missing += len(self.open)
        self.closed_span += self.last - self.first + 1
        self.open.clear()
        self.open_order.clear()
        self.first = self.last = seq
        self.received += 1
        self.restarts += 1

    def _close_old_gaps(self) -> None:
        oldest = self.last - EPOCH_JUMP
        while self.open_order and self.open_order[0] < oldest:
            gap = self.open_order.popleft()
            if gap in self.open:
                self.open.discard(gap)
                self.closed_missing += 1

    def counts(self) -> StreamCounts:
        return StreamCounts(received=self.received, missing=self.closed_missing + len(self.open),
                            reordered=self.reordered, duplicate=self.duplicate, stale=self.stale,
                            restarts=self.restarts,
                            first_seq=self.first, last_seq=self.last,
                            span=self.closed_span + self.last - self.first + 1)  # fmt: skip


class SeqTracker:
    """Sequence accounting per stream, from the first message seen (a late joiner owes nothing before that)."""

    def __init__(self):
        self._streams: dict[str, _Stream] = {}

    def see(self, stream: str, seq: int) -> None:
        state = self._streams.get(stream)
        if state is None:
            self._streams[stream] = _Stream(seq)
        else:
            state.see(seq)

    def counts(self, stream: str) -> StreamCounts:
        return self._streams[stream].counts()

    def missing_total(self) -> int:
        return sum(s.counts().missing for s in self._streams.values())

    def report(self) -> dict:
        return {name: dataclasses.asdict(self.counts(name)) for name in sorted(self._streams)}
