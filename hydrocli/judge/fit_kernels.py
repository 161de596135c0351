"""Compiled kernels of the least-squares fits of hydrocli.judge.tracking_metrics (``Fit``).

Each kernel does what a numpy expression of ``Fit`` did, in one pass and without the n x p
temporaries, and rounds exactly as that expression rounds: the same products, summed in
the same order (tests/test_fit_kernels.py compares them bit for bit):

* ``harmonic_columns``: sin(a_h t) and cos(a_h t), the libm functions numpy's ``np.sin`` and
  ``np.cos`` call on this platform (``tracking_metrics`` checks that they agree, else builds
  the columns with numpy);
* ``gram``: G_ij = sum_k M_kj M_ki, each sum from 0 in row order, as
  ``(M * M[:, i:i + 1]).sum(axis=0)`` sums a C-ordered array along its outer axis; G is
  symmetric bit for bit (the same products in the same order), so half of it is summed;
* ``rhs``: r_j = sum_k M_kj y_k from 0 in row order (``np.einsum("ij,i->j", M, y)``);
* ``predict``: (M c)_k = sum_j M_kj c_j, the row summed as numpy's pairwise sum sums a
  contiguous row (``(M * c[None, :]).sum(axis=1)``): eight partial sums over blocks of eight,
  combined pairwise, then the rest in order (rows of at most 128 columns).

No fast-math: the compiler neither reorders the sums nor fuses a multiply and an add.  Designs
of at least two columns (numpy reduces an n x 1 array as a contiguous series, pairwise).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: longest row ``predict`` sums (numpy's pairwise block; longer rows recurse in numpy)
PAIRWISE_BLOCK = 128


@njit(cache=True)
def harmonic_columns(t, a, M, first):
    """M[:, first + 2h] = sin(a[h] * t), M[:, first + 2h + 1] = cos(a[h] * t) for each h."""
    n = t.size
    for k in range(n):
        tk = t[k]
        for h in range(a.size):
            x = a[h] * tk
            M[k, first + 2 * h] = math.sin(x)
            M[k, first + 2 * h + 1] = math.cos(x)


@njit(cache=True)
def gram(M):
    """G = M^T M, G_ij = sum_k M_kj * M_ki summed from 0 in row order."""
    n, p = M.shape
    G = np.zeros((p, p))
    for k in range(n):
        for i in range(p):
            mi = M[k, i]
            for j in range(i + 1):
                G[i, j] += M[k, j] * mi
    for i in range(p):
        for j in range(i):
            G[j, i] = G[i, j]
    return G


@njit(cache=True)
def rhs(M, y):
    """r_j = sum_k M_kj * y_k summed from 0 in row order."""
    n, p = M.shape
    r = np.zeros(p)
    for k in range(n):
        yk = y[k]
        for j in range(p):
            r[j] += M[k, j] * yk
    return r


@njit(cache=True)
def predict(M, c):
    """(M c)_k = sum_j M_kj * c_j, each row summed as numpy's pairwise sum (p <= PAIRWISE_BLOCK)."""
    n, p = M.shape
    out = np.empty(n)
    row = np.empty(p)
    m = p - p % 8
    for k in range(n):
        for j in range(p):
            row[j] = M[k, j] * c[j]
        if p < 8:
            s = 0.0
            for j in range(p):
                s += row[j]
        else:
            r0, r1, r2, r3 = row[0], row[1], row[2], row[3]
            r4, r5, r6, r7 = row[4], row[5], row[6], row[7]
            for j in range(8, m, 8):
                r0 += row[j]
                r1 += row[j + 1]
                r2 += row[j + 2]
                r3 += row[j + 3]
                r4 += row[j + 4]
                r5 += row[j + 5]
                r6 += row[j + 6]
                r7 += row[j + 7]
            s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
            for j in range(m, p):
                s += row[j]
        out[k] = 0.0 + s  # (the reduction starts from its identity: -0.0 sums to 0.0)
    return out


__all__ = ["harmonic_columns", "gram", "rhs", "predict", "PAIRWISE_BLOCK"]
