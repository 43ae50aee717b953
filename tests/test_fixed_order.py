"""dynamics/fixed_order.py: the products sum in the order it documents, bit for bit, for every layout the
controllers hand it, and refuse what they cannot do."""

from __future__ import annotations

import numpy as np
import pytest

from vhfi.dynamics.fixed_order import matmul

from .ordered import ordered_matvec

RNG = np.random.default_rng(3)


def _layouts(m: np.ndarray):
    """The same values C-ordered, Fortran-ordered (what Pinocchio's bindings return) and strided."""
    wide = np.zeros((m.shape[0], 2 * m.shape[1]))
    wide[:, ::2] = m
    return [np.ascontiguousarray(m), np.asfortranarray(m), wide[:, ::2]]


@pytest.mark.parametrize("shape", [(3, 3), (6, 12), (12, 24), (1, 1), (4, 0)])
def test_a_product_is_the_ordered_sum_bit_for_bit_in_every_layout(shape):
    a = RNG.standard_normal(shape) * 10.0 ** RNG.integers(-8, 8, shape)  # magnitudes apart: order shows in bits
    x = RNG.standard_normal(shape[1])
    X = RNG.standard_normal((shape[1], 5))
    want_vec = ordered_matvec(a, x)
    want_mat = np.stack([ordered_matvec(a, X[:, j]) for j in range(5)], axis=1)
    for layout in _layouts(a):
        assert matmul(layout, x).tobytes() == want_vec.tobytes()
        assert matmul(layout, X).tobytes() == want_mat.tobytes()
        out = np.full(shape[0], np.nan)
        assert matmul(layout, x, out=out) is out and out.tobytes() == want_vec.tobytes()


def test_the_order_is_not_numpys_pairwise_or_a_blas_kernels_where_they_differ():
    # 1 + 1e-16 + ... : summed from p = 0 up, each tiny term is lost; a reordered sum would keep some of them.
    a = np.array([[1.0] + [1e-16] * 15 + [-1.0]])
    x = np.ones(17)
    assert matmul(a, x)[0] == 0.0 == ordered_matvec(a, x)[0]
    assert np.sum(a[0][1:-1]) + 0.0 != 0.0  # the tiny terms alone are not nothing


def test_what_it_cannot_do_is_refused_with_what_was_expected():
    a, x = np.ones((2, 3)), np.ones(3)
    with pytest.raises(ValueError, match="do not chain"):
        matmul(a, np.ones(2))
    with pytest.raises(TypeError, match="expected float64"):
        matmul(a, np.ones(3, dtype=np.int64))
    with pytest.raises(ValueError, match="expected float64 \\(2,\\)"):
        matmul(a, x, out=np.ones(3))
    square = np.ones((3, 3))
    with pytest.raises(ValueError, match="overlaps an input"):
        matmul(square, x, out=x)
