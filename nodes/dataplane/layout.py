"""What lives in shared memory between the plant and the boards, and where.

plant region (owned by the plant):
    ctr   int64   [PLANT_TICK, STOP, GO, PLANT_PID, spare...,
                   DONE_0..DONE_{B-1}, DEAD_0..DEAD_{B-1}, PID_0..PID_{B-1}]
    enc   float64 (2, n)  encoder angles of tick k in row k % 2
    tau   float64 (2, n)  motor torque computed at tick k in row k % 2;
                          each board writes only its own joints' columns
link region b (owned by board b): its outgoing ring link to board b+1
    sent  int64   (S,)     tick each slot's frame was sent, -1 while written
    tick  int64   (S, B)   stamps of the frame's per-board state
    x     float64 (S, 2n)  the frame: the newest full state board b knows
"""

from __future__ import annotations

import pathlib
from typing import NamedTuple

import numpy as np

from vhfi.boards.state import RingLink, ring_slots

from vhfi.nodes.dataplane.shm import SHM_ROOT, Field

PLANT_TICK, STOP, GO, PLANT_PID = 0, 1, 2, 3
DONE0 = 8  # DONE_b = DONE0 + b: last tick board b finished


def dead_index(n_boards: int, board_id: int) -> int:
    """1 once the plant found board b's process gone: nobody waits for it any more."""
    return DONE0 + n_boards + board_id


def pid_index(n_boards: int, board_id: int) -> int:
    return DONE0 + 2 * n_boards + board_id


def run_root(run_id: str) -> pathlib.Path:
    return SHM_ROOT / f"vhfi-{run_id}"


def plant_fields(n_joints: int, n_boards: int) -> list[Field]:
    return [
        Field("ctr", "<i8", (DONE0 + 3 * n_boards,)),
        Field("sleepers", "<i8", (DONE0 + 3 * n_boards,)),  # futex sleepers per counter
        Field("enc", "<f8", (2, n_joints)),
        Field("tau", "<f8", (2, n_joints)),
    ]


def link_fields(n_joints: int, n_boards: int, hop_ticks: int) -> list[Field]:
    slots = ring_slots(hop_ticks)
    return [
        Field("sent", "<i8", (slots,)),
        Field("tick", "<i8", (slots, n_boards)),
        Field("x", "<f8", (slots, 2 * n_joints)),
    ]


class PlantShm(NamedTuple):
    """The plant region's arrays, as the compiled loops on both sides take them."""

    ctr: np.ndarray
    sleepers: np.ndarray
    enc: np.ndarray
    tau: np.ndarray

    @classmethod
    def of(cls, region) -> "PlantShm":
        return cls(ctr=region["ctr"], sleepers=region["sleepers"], enc=region["enc"], tau=region["tau"])


def ring_link(region) -> RingLink:
    """A link region's arrays as the firmware's RingLink."""
    return RingLink(x=region["x"], tick=region["tick"], sent=region["sent"])


def plant_path(run_id: str) -> pathlib.Path:
    return run_root(run_id) / "plant"


def link_path(run_id: str, board_id: int) -> pathlib.Path:
    return run_root(run_id) / f"link{board_id}"
