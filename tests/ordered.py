"""The fixed order of dynamics/fixed_order.py, written out in plain Python floats: each entry of A·x is
Σ_p A[i, p] x[p] summed from p = 0 up, one rounding per product and per sum. Tests compute expected laws
with it, independently of the code they check."""

from __future__ import annotations

import numpy as np


def ordered_matvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    out = []
    for row in np.asarray(A, dtype=float).tolist():
        s = 0.0
        for a, xp in zip(row, np.asarray(x, dtype=float).tolist()):
            s += a * xp
        out.append(s)
    return np.array(out)
