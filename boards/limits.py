"""What the firmware accepts as a law: one stateless check, the same for both executors.

A law is its board's rows of A (2, 2n), b (2,) and an apply tick. Order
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


class LawProblem(NamedTuple):
    """Why a law cannot be applied: a reason from LIMIT_REASONS and a sentence for the log."""

    reason: str
    text: str


def law_problem(A_rows, b_nm, apply_tick, n_state: int) -> LawProblem | None:
    """None when the firmware can apply the law as given, else what is wrong with it."""
    try:
        A_rows = np.asarray(A_rows)
        b_nm = np.asarray(b_nm)
    except (ValueError, TypeError) as exc:
        return LawProblem(LIMIT_SHAPE, f"A_rows/b are not rectangular arrays: {exc}")
    if A_rows.shape != (2, n_state) or b_nm.shape != (2,):
        return LawProblem(LIMIT_SHAPE, f"expected A_rows (2, {n_state}) and b (2,), got {A_rows.shape} and {b_nm.shape}")
    if A_rows.dtype.kind not in "fi" or b_nm.dtype.kind not in "fi":
        return LawProblem(LIMIT_DTYPE, f"expected real arrays, got {A_rows.dtype} and {b_nm.dtype}")
    if not (np.all(np.isfinite(A_rows)) and np.all(np.isfinite(b_nm))):
        return LawProblem(LIMIT_NON_FINITE, "A_rows or b holds NaN or inf")
    if not isinstance(apply_tick, (int, np.integer)) or apply_tick < 0:
        return LawProblem(LIMIT_APPLY_TICK, f"apply_tick must be an integer >= 0, got {apply_tick!r}")
    return None
