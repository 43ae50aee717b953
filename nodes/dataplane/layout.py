"""What lives in shared memory between the plant, the boards and a floating robot's IMU, and where.

The ring's members are boards 0..B-1 and, for a floating robot, the IMU (member M-1 = B); M = B on a stand.

plant region (owned by the plant):
    ctr      int64   [PLANT_TICK, STOP, GO, PLANT_PID, spare...,
                      DONE_0..DONE_{M-1}, DEAD_0..DEAD_{M-1}, PID_0..PID_{M-1}]
    enc      float64 (2, n)  encoder angles of tick k in row k % 2
    tau      float64 (2, n)  motor torque computed at tick k in row k % 2;
                             each board writes only its own joints' columns
    imu_raw  float64 (2, 6)  the IMU site's true gyroscope (3) and accelerometer (3) after the step of tick k,
                             in row (k + 1) % 2; row 0 holds the reset's before tick 0 (a floating robot only)
    base0_quat_wxyz  float64 (4,)  the base's true attitude at the reset, where the IMU's filter starts
link region m (owned by member m): its outgoing ring link to member m+1
    sent  int64   (S,)     tick each slot's frame was sent, -1 while written
    tick  int64   (S, M)   stamps of the frame's per-member state
    x     float64 (S, 2n + 6 floating)  the frame: the newest full state member m knows
"""

from __future__ import annotations

import pathlib
from typing import NamedTuple

import numpy as np

from vhfi.boards.state import RingLink, ring_slots

from vhfi.nodes.dataplane.shm import SHM_ROOT, Field

PLANT_TICK, STOP, GO, PLANT_PID = 0, 1, 2, 3
DONE0 = 8  # DONE_b = DONE0 + b: last tick board b finished


IMU_RAW = 6  # the IMU site's gyroscope (3), then accelerometer (3)


def dead_index(n_members: int, member: int) -> int:
    """1 once the plant found member m's process gone: nobody waits for it any more."""
    return DONE0 + n_members + member


def pid_index(n_members: int, member: int) -> int:
    return DONE0 + 2 * n_members + member


def run_root(run_id: str) -> pathlib.Path:
    return SHM_ROOT / f"vhfi-{run_id}"


def plant_fields(n_joints: int, n_members: int) -> list[Field]:
    return [
        Field("ctr", "<i8", (DONE0 + 3 * n_members,)),
        Field("sleepers", "<i8", (DONE0 + 3 * n_members,)),  # futex sleepers per counter
        Field("enc", "<f8", (2, n_joints)),
        Field("tau", "<f8", (2, n_joints)),
        Field("imu_raw", "<f8", (2, IMU_RAW)),
        Field("base0_quat_wxyz", "<f8", (4,)),
    ]


def link_fields(n_joints: int, n_members: int, hop_ticks: int, n_base: int = 0) -> list[Field]:
    """A ring link's fields; n_base: the base's coordinates in each half of x (3 for a floating robot)."""
    slots = ring_slots(hop_ticks)
    return [
        Field("sent", "<i8", (slots,)),
        Field("tick", "<i8", (slots, n_members)),
        Field("x", "<f8", (slots, 2 * (n_joints + n_base))),
    ]


def plant_fields_of(fw) -> list[Field]:
    """The plant region of the ring a FirmwareConfig describes."""
    return plant_fields(fw.n_joints, fw.n_members)


def link_fields_of(fw) -> list[Field]:
    """A link region of the ring a FirmwareConfig describes."""
    return link_fields(fw.n_joints, fw.n_members, fw.hop_ticks, fw.n_base)


class PlantShm(NamedTuple):
    """The plant region's arrays, as the compiled loops on both sides take them."""

    ctr: np.ndarray
    sleepers: np.ndarray
    enc: np.ndarray
    tau: np.ndarray
    imu_raw: np.ndarray

    @classmethod
    def of(cls, region) -> "PlantShm":
        return cls(ctr=region["ctr"], sleepers=region["sleepers"], enc=region["enc"], tau=region["tau"],
                   imu_raw=region["imu_raw"])  # fmt: skip


def ring_link(region) -> RingLink:
    """A link region's arrays as the firmware's RingLink."""
    return RingLink(x=region["x"], tick=region["tick"], sent=region["sent"])


def plant_path(run_id: str) -> pathlib.Path:
    return run_root(run_id) / "plant"


def link_path(run_id: str, member: int) -> pathlib.Path:
    return run_root(run_id) / f"link{member}"
