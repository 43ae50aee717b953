"""What the firmware accepts as a law: one stateless check, the same for both executors.

A law is its board's rows of A (2, 2n), b (2,), the time term ḃ (2,) and an apply tick. Order
(a seq newer than the last) is not the firmware's to judge: the Inbox checks
it per sender on the wire side (schema/inbox.py), and this check reads no
state, so the communication thread never reads what the firmware thread owns.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Why a law was refused (BoardStatus.rejected and the board's firmware_* Health counters).
LIMIT_SHAPE = "shape"
LIMIT_DTYPE = "dtype"
LIMIT_NON_FINITE = "non_finite"
LIMIT_APPLY_TICK = "apply_tick"
LIMIT_REASONS: tuple[str, ...] = (LIMIT_SHAPE, LIMIT_DTYPE, LIMIT_NON_FINITE, LIMIT_APPLY_TICK)
QUAT_NORM_TOLERANCE = 1e-6  # a law's attitude is computed in float64: it is a unit quaternion or a mistake


class LawProblem(NamedTuple):
    """Why a law cannot be applied: a reason from LIMIT_REASONS and a sentence for the log."""

    reason: str
    text: str


def law_problem(A_rows, b_nm, apply_tick, n_state: int, b_dot_nm_s=None, state_tick: int = -1, base_quat=None,
                b_no_imu_nm=None) -> LawProblem | None:  # fmt: skip
    """None when the firmware can apply the law as given, else what is wrong with it.

    b_dot_nm_s None is no time term. A time term needs the state tick it counts from (>= 0). base_quat and
    b_no_imu_nm, a floating robot's law's attitude and b for a stale IMU, are checked when given.
    """
    if base_quat is not None or b_no_imu_nm is not None:
        try:
            quat = np.asarray(base_quat, dtype=float)
            b_no_imu = np.asarray(b_no_imu_nm, dtype=float)
        except (ValueError, TypeError) as exc:
            return LawProblem(LIMIT_SHAPE, f"base_quat/b_no_imu are not numeric arrays: {exc}")
        if quat.shape != (4,) or b_no_imu.shape != (2,):
            return LawProblem(LIMIT_SHAPE, f"expected base_quat (4,) and b_no_imu (2,), got {quat.shape} and "
                                           f"{b_no_imu.shape}")  # fmt: skip
        if not (np.all(np.isfinite(quat)) and np.all(np.isfinite(b_no_imu))):
            return LawProblem(LIMIT_NON_FINITE, "base_quat or b_no_imu holds NaN or inf")
        if abs(float(np.linalg.norm(quat)) - 1.0) > QUAT_NORM_TOLERANCE:
            return LawProblem(LIMIT_SHAPE, f"base_quat must be a unit quaternion, its norm is {np.linalg.norm(quat):.6g}")
    try:
        A_rows = np.asarray(A_rows)
        b_nm = np.asarray(b_nm)
        b_dot = np.zeros(2) if b_dot_nm_s is None else np.asarray(b_dot_nm_s)
    except (ValueError, TypeError) as exc:
        return LawProblem(LIMIT_SHAPE, f"A_rows/b/b_dot are not rectangular arrays: {exc}")
    if A_rows.shape != (2, n_state) or b_nm.shape != (2,) or b_dot.shape != (2,):
        return LawProblem(LIMIT_SHAPE, f"expected A_rows (2, {n_state}), b (2,) and b_dot (2,), got {A_rows.shape}, "
                                       f"{b_nm.shape} and {b_dot.shape}")  # fmt: skip
    if A_rows.dtype.kind not in "fi" or b_nm.dtype.kind not in "fi" or b_dot.dtype.kind not in "fi":
        return LawProblem(LIMIT_DTYPE, f"expected real arrays, got {A_rows.dtype}, {b_nm.dtype} and {b_dot.dtype}")
    if not (np.all(np.isfinite(A_rows)) and np.all(np.isfinite(b_nm)) and np.all(np.isfinite(b_dot))):
        return LawProblem(LIMIT_NON_FINITE, "A_rows, b or b_dot holds NaN or inf")
    if not isinstance(apply_tick, (int, np.integer)) or apply_tick < 0:
        return LawProblem(LIMIT_APPLY_TICK, f"apply_tick must be an integer >= 0, got {apply_tick!r}")
    if np.any(b_dot != 0.0) and not (isinstance(state_tick, (int, np.integer)) and 0 <= state_tick <= apply_tick):
        return LawProblem(LIMIT_APPLY_TICK, f"a law with a time term needs its state tick in [0, apply_tick = "
                                            f"{apply_tick}], got {state_tick!r}")  # fmt: skip
    return None
