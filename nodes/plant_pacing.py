"""The realtime plant's pacing to the wall clock: sleep to each chunk's deadline, count the late ones.

The clock and the sleep are parameters, so tests drive the pacer with a fake clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable


def time_dilation(wall_s: float, sim_s: float) -> float | None:
    """Wall time per simulated second (1.0: real time; 3.0: three times slower than real time)."""
    return wall_s / sim_s if sim_s > 0 else None


class Pacer:
    """Chunk k0..k ends at the deadline (k + 1) tick_s after start(); overran when it ends later than
    overrun_after_s past that deadline."""

    def __init__(self, tick_s: float, overrun_after_s: float, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep):  # fmt: skip
        self.tick_s = tick_s  # [s]
        self.overrun_after_s = overrun_after_s  # [s]
        self._clock = clock
        self._sleep = sleep
        self.wall0_s = 0.0
        self.overruns = 0

    def start(self) -> None:
        self.wall0_s = self._clock()

    def elapsed_s(self) -> float:
        return self._clock() - self.wall0_s

    def after_chunk(self, last_tick: int) -> float:
        """Call when ticks up to last_tick are done: sleeps to the deadline if early; returns the lag [s]."""
        lag_s = self.elapsed_s() - (last_tick + 1) * self.tick_s
        if lag_s < 0:
            self._sleep(-lag_s)
        elif lag_s > self.overrun_after_s:
            self.overruns += 1
        return lag_s
