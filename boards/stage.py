"""The stager: the one writer of a board's pending law and arm request in FirmwareMemory.

Laws and arm requests reach the firmware only through these compiled
functions, whoever carries them: the bank in-process (between ticks, on the
caller's thread) and the fleet's mailbox (on the firmware thread, before the
tick). The tick then swaps the pending law in at its apply tick and acts on
the arm request at its tick. Nothing here checks the law: boards/limits.py
did that at the boundary, once.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from vhfi.boards.jit_cache import BOARDS_FOLDER, flush_stale_caches
from vhfi.boards.state import (
    AUX_B_DOT,
    AUX_B_NO_IMU,
    AUX_QUAT,
    F_ARM_REQ,
    F_ARM_TICK,
    F_PEND_APPLY,
    F_PEND_SEQ,
    F_PEND_STATE_TICK,
    F_PEND_VALID,
    FI_N_SUPERSEDED,
    FI_PEND_AVAIL,
    FI_PEND_STAMP,
    FI_PEND_VALID,
)


class PendingView(NamedTuple):
    """The fields of a FirmwareMemory the stager writes, for a caller in Python (the bank): numba types every
    argument on every call from Python, and four arrays cost a fraction of the whole memory's twenty-odd.
    Every function here takes a FirmwareMemory or this view."""

    status: np.ndarray
    pend_A: np.ndarray
    pend_b: np.ndarray
    pend_aux: np.ndarray

    @classmethod
    def of(cls, mem) -> "PendingView":
        return cls(status=mem.status, pend_A=mem.pend_A, pend_b=mem.pend_b, pend_aux=mem.pend_aux)


class ImuPendingView(NamedTuple):
    """The fields stage_imu_sample writes, for a caller in Python."""

    imu_status: np.ndarray
    imu_pend: np.ndarray

    @classmethod
    def of(cls, mem) -> "ImuPendingView":
        return cls(imu_status=mem.imu_status, imu_pend=mem.imu_pend)


@numba.njit(nogil=True, cache=True)
def law_pending(mem, b) -> bool:
    """True while board b holds a staged law that has not swapped in yet."""
    return mem.status[b, F_PEND_VALID] == 1


@numba.njit(nogil=True, cache=True)
def stage_law(mem, b, A_rows, b_nm, b_dot_nm_s, apply_tick, seq, state_tick, base_quat, b_no_imu_nm) -> bool:
    """Stage a law for board b in its pending buffer, to swap in at apply_tick.

    A_rows (2, n_state), b_nm (2,) and b_dot_nm_s (2,), the time term (zeros for
    none), are float64; so are a floating robot's base_quat (4,), the law's
    linearization attitude, and b_no_imu_nm (2,), its b for a stale IMU (on a
    stand: the identity and b). Returns True when it replaced a staged law that
    had not swapped in (a superseded law). The valid flag is written last, so
    the tick never sees half a law.
    """
    st = mem.status
    superseded = st[b, F_PEND_VALID] == 1
    for r in range(2):
        mem.pend_b[b, r] = b_nm[r]
        mem.pend_aux[b, AUX_B_DOT + r] = b_dot_nm_s[r]
        mem.pend_aux[b, AUX_B_NO_IMU + r] = b_no_imu_nm[r]
        for s in range(A_rows.shape[1]):
            mem.pend_A[b, r, s] = A_rows[r, s]
    for c in range(4):
        mem.pend_aux[b, AUX_QUAT + c] = base_quat[c]
    st[b, F_PEND_APPLY] = apply_tick
    st[b, F_PEND_SEQ] = seq
    st[b, F_PEND_STATE_TICK] = state_tick
    st[b, F_PEND_VALID] = 1
    return superseded


@numba.njit(nogil=True, cache=True)
def stage_arm(mem, b, request, at_tick) -> None:
    """Request ARM_ARM or ARM_DISARM for board b at the first tick >= at_tick; a later request replaces it."""
    mem.status[b, F_ARM_TICK] = at_tick
    mem.status[b, F_ARM_REQ] = request


@numba.njit(nogil=True, cache=True)
def stage_imu_sample(mem, sample, stamp_tick, arrival_tick) -> bool:
    """Stage an IMU sample (quaternion w x y z, gyroscope ω) measured at stamp_tick, for the IMU member to take
    at arrival_tick. Unchecked here: the member checks it when it arrives (boards/tick.py, imu_tick). Returns
    True when it replaced a sample that had not arrived (counted as superseded)."""
    ist = mem.imu_status
    superseded = ist[FI_PEND_VALID] == 1
    if superseded:
        ist[FI_N_SUPERSEDED] += 1
    ist[FI_PEND_VALID] = 0
    for c in range(sample.shape[0]):
        mem.imu_pend[c] = sample[c]
    ist[FI_PEND_STAMP] = stamp_tick
    ist[FI_PEND_AVAIL] = arrival_tick
    ist[FI_PEND_VALID] = 1
    return superseded


flush_stale_caches(globals(), (BOARDS_FOLDER,))
