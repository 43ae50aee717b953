"""The daisy ring's timing, as pure functions: hop distances, the delay bound, a board's staleness.

Frames travel one way, 0 -> 1 -> ... -> B-1 -> 0, one hop every H ticks, so
board i holds board j's state H * hop_distance(j, i) ticks late on a healthy
ring (DESIGN.md, "Ring"). The watchdog and the Health counter rely on this.
"""

from __future__ import annotations

import numpy as np


def hop_distance(src: int, dst: int, n_boards: int) -> int:
    """Hops a frame takes from board ``src`` to board ``dst`` along the ring."""
    return (dst - src) % n_boards


def ring_delay_ticks(hop_ticks: int, n_boards: int) -> int:
    """The staleness bound of a healthy ring: the farthest peer is B - 1 hops of H ticks away."""
    return hop_ticks * (n_boards - 1)


def default_peer_stale_ticks(hop_ticks: int, n_boards: int, silence_ticks: int) -> int:
    """The stale-peer threshold when none is set: silence_ticks (PEER_STALE_TICKS), or twice the ring's own
    delay where a long ring (many boards, slow hops) would reach that: it grows with the ring, and a healthy
    ring never trips it."""
    return max(silence_ticks, 2 * ring_delay_ticks(hop_ticks, n_boards))


def ring_stale_ticks(known_tick: np.ndarray, board_id: int, last_tick: int) -> int:
    """Age in ticks of the oldest peer state board ``board_id`` holds at ``last_tick``.

    ``known_tick`` is that board's row of FirmwareMemory.known_tick (-1: never
    heard). 0 before the first tick and on a ring of one board.
    """
    if last_tick < 0:
        return 0
    ages = [last_tick - int(known_tick[src]) for src in range(known_tick.shape[0]) if src != board_id]
    return max(0, *ages) if ages else 0
