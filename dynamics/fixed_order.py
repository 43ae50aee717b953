"""Small matrix products in one fixed order of operations, on every CPU.

numpy hands `a @ b` to OpenBLAS, which picks its kernel by the CPU it runs on
(AVX-512, AVX2, SSE3, NEON), and each kernel sums in its own order, fused or
not. The trajectory of a run then depends on the machine: Bolt's default run
gave another SHA-256 on an AVX2 machine than on the one its pin was taken on,
and another again with OPENBLAS_CORETYPE=Prescott on the same machine
(docs/results.md, "Bits across machines"). The controllers and the linearizer
on the trajectory's path use these instead: each entry is Σ_p a[i, p] b[p, j]
summed from p = 0 up, one rounding per product and per sum (compiled without
fast-math, so LLVM neither reorders nor fuses them), whatever the CPU.

The sizes here are a robot's: at most a few dozen rows and columns, where
BLAS gains nothing.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _mat_mat(a, b, out):
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            s = 0.0
            for p in range(a.shape[1]):
                s += a[i, p] * b[p, j]
            out[i, j] = s


@numba.njit(cache=True)
def _mat_vec(a, x, out):
    for i in range(a.shape[0]):
        s = 0.0
        for p in range(a.shape[1]):
            s += a[i, p] * x[p]
        out[i] = s


def matmul(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """a @ b for a float64 matrix a and a float64 matrix or vector b, in the fixed order; into out if given
    (out must not overlap a or b: the loops read their inputs while they write)."""
    if a.dtype != np.float64 or b.dtype != np.float64:
        raise TypeError(f"matmul: dtypes {a.dtype} and {b.dtype}, expected float64 for both")
    if a.ndim != 2 or b.ndim not in (1, 2) or a.shape[1] != b.shape[0]:
        raise ValueError(f"matmul: shapes {a.shape} and {b.shape} do not chain (expected (n, k) and (k,) or (k, m))")
    shape = (a.shape[0],) if b.ndim == 1 else (a.shape[0], b.shape[1])
    if out is None:
        out = np.empty(shape)
    elif out.shape != shape or out.dtype != np.float64:
        raise ValueError(f"matmul: out is {out.dtype} {out.shape}, expected float64 {shape}")
    elif np.may_share_memory(out, a) or np.may_share_memory(out, b):
        raise ValueError("matmul: out overlaps an input; expected separate memory")
    (_mat_vec if b.ndim == 1 else _mat_mat)(a, b, out)
    return out
