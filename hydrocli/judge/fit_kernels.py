"""Compiled kernels of the least-squares fits of hydrocli.judge.tracking_metrics (``Fit``), and
the verdict's finiteness check of a signal (``all_finite``).

Each kernel does what a numpy expression of ``Fit`` did, in one pass and without the n x p
temporaries, and rounds exactly as that expression rounds: the same products, summed in
the same order (tests/test_fit_kernels.py compares them bit for bit):

* ``harmonic_columns``: the harmonic design's sines and cosines s_h, c_h of h w t, from the libm
  functions numpy's ``np.sin`` and ``np.cos`` call on this platform (``tracking_metrics``
  checks that they agree, else builds the columns with numpy); for a long window, the
  harmonics above the first by angle addition (``_rotated``: products and sums that numpy
  rounds the same way), one sine and one cosine a row instead of one per harmonic;
* ``gram``: G_ij = sum_k M_kj M_ki, each sum from 0 in row order, as
  ``(M * M[:, i:i + 1]).sum(axis=0)`` sums a C-ordered array along its outer axis; G is
  symmetric bit for bit (the same products in the same order), so half of it is summed;
* ``fit_rows``, for several series at once: the right-hand side r_j = sum_k M_kj y_k from 0
  in row order (``np.einsum("ij,i->j", M, y)``), the coefficients c = G^-1 r and the residual
  y - M c, each row of a matrix-vector product summed as numpy's pairwise sum sums a
  contiguous row (``(A * v[None, :]).sum(axis=1)``): eight partial sums over blocks of eight,
  combined pairwise, then the rest in order (rows of at most 128 columns);
* ``residuals_t``: the same residuals y - M c over the design transposed (p x n, each column of
  M a contiguous row), a block of rows at a time: each row's products summed in
  ``_pairwise``'s order, with the rows of the block as independent lanes, so the compiler
  vectorises across rows without reordering any sum (the same bits as ``fit_rows``).

* ``streamed_gram_rhs`` and ``streamed_fit``: the same sums over the harmonic design without a
  design array (``tracking_metrics.StreamedFit``, for windows too long to cache): each row made
  in a small buffer as it is summed (``_design_row``: ``harmonic_columns``' values, the trend as
  numpy's ``t - mean``), and left in a caller's buffer for the residual pass when it has room.

No fast-math: the compiler neither reorders the sums nor fuses a multiply and an add.  Designs
of at least two columns (numpy reduces an n x 1 array as a contiguous series, pairwise).
"""

from __future__ import annotations

import math

import numpy as np

from hydrocli.core.jit import njit

#: longest row ``predict`` sums (numpy's pairwise block; longer rows recurse in numpy)
PAIRWISE_BLOCK = 128


@njit(cache=True)
def harmonic_columns(t, w, harmonics, rotate, M, first):
    """M[:, first + 2(h-1)] = s_h, M[:, first + 2(h-1) + 1] = c_h for h = 1 .. ``harmonics``:
    the C library's sin(h w t) and cos(h w t) (h w rounded first, as numpy's ``(h * w) * t``),
    or (``rotate``) ``_rotated``'s recurrence from sin(w t), cos(w t)."""
    n = t.size
    for k in range(n):
        tk = t[k]
        if rotate:
            _rotated(w * tk, harmonics, M[k], first)
        else:
            for h in range(harmonics):
                x = ((h + 1) * w) * tk
                M[k, first + 2 * h] = math.sin(x)
                M[k, first + 2 * h + 1] = math.cos(x)


@njit(cache=True, inline="always")
def _rotated(x, harmonics, out, first):
    """out[first + 2(h-1)] = s_h, out[first + 2(h-1) + 1] = c_h for h = 1 .. ``harmonics``: s_1 =
    sin(x), c_1 = cos(x), and each next harmonic by angle addition (``_rotated_from``)."""
    _rotated_from(math.sin(x), math.cos(x), harmonics, out, first)


@njit(cache=True, inline="always")
def _rotated_from(s1, c1, harmonics, out, first):
    """``_rotated`` from s_1 and c_1: each next harmonic by angle addition, (s c1 + c s1,
    c c1 - s s1), each product and sum rounded in that order (numpy's ``s * c1 + c * s1`` gives
    the same bits)."""
    s, c = s1, c1
    for h in range(harmonics):
        if h:
            s, c = s * c1 + c * s1, c * c1 - s * s1
        out[first + 2 * h] = s
        out[first + 2 * h + 1] = c


@njit(cache=True)
def gram(M):
    """G = M^T M, G_ij = sum_k M_kj * M_ki summed from 0 in row order (four rows a step, each
    added in turn to the loaded partial sum: the same order, a quarter of the loads and stores)."""
    n, p = M.shape
    G = np.zeros((p, p))
    k = 0
    while k + 4 <= n:
        for i in range(p):
            a0, a1, a2, a3 = M[k, i], M[k + 1, i], M[k + 2, i], M[k + 3, i]
            for j in range(i + 1):
                g = G[i, j]
                g += M[k, j] * a0
                g += M[k + 1, j] * a1
                g += M[k + 2, j] * a2
                g += M[k + 3, j] * a3
                G[i, j] = g
        k += 4
    while k < n:
        for i in range(p):
            a0 = M[k, i]
            for j in range(i + 1):
                G[i, j] += M[k, j] * a0
        k += 1
    for i in range(p):
        for j in range(i):
            G[j, i] = G[i, j]
    return G


@njit(cache=True, inline="always")
def _pairwise(row):
    """sum(row) as numpy's pairwise sum adds a contiguous row of at most PAIRWISE_BLOCK values
    (from its identity 0: eight partial sums over blocks of eight, combined pairwise, the rest in order)."""
    p = row.size
    if p < 8:
        s = 0.0
        for j in range(p):
            s += row[j]
        return s
    r0, r1, r2, r3 = row[0], row[1], row[2], row[3]
    r4, r5, r6, r7 = row[4], row[5], row[6], row[7]
    m = p - p % 8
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
    return 0.0 + s  # (-0.0 sums to 0.0, as from the identity)


@njit(cache=True)
def fit_rows(M, G_inv, Y, residuals):
    """(C, R) of the series Y[s] (rows of Y, n each) over the design M (n x p, p <= PAIRWISE_BLOCK):
    C[s] = G_inv r_s with r_sj = sum_k M_kj Y_sk (from 0 in row order) and C_si the pairwise sum
    of G_inv_ij r_sj over j; R[s] = Y[s] - M C[s], each row of M C summed pairwise (when
    ``residuals``; else R has no columns).  One pass over M for every series' right-hand side,
    one for every residual."""
    n, p = M.shape
    S = Y.shape[0]
    r = np.zeros((S, p))
    k = 0
    while k + 4 <= n:  # (four rows a step, as in ``gram``)
        for s in range(S):
            y0, y1, y2, y3 = Y[s, k], Y[s, k + 1], Y[s, k + 2], Y[s, k + 3]
            for j in range(p):
                g = r[s, j]
                g += M[k, j] * y0
                g += M[k + 1, j] * y1
                g += M[k + 2, j] * y2
                g += M[k + 3, j] * y3
                r[s, j] = g
        k += 4
    while k < n:
        for s in range(S):
            y0 = Y[s, k]
            for j in range(p):
                r[s, j] += M[k, j] * y0
        k += 1
    C = np.empty((S, p))
    row = np.empty(p)
    for s in range(S):
        for i in range(p):
            for j in range(p):
                row[j] = G_inv[i, j] * r[s, j]
            C[s, i] = _pairwise(row)
    R = np.empty((S, n if residuals else 0))
    if residuals:
        for k in range(n):
            for s in range(S):
                for j in range(p):
                    row[j] = M[k, j] * C[s, j]
                R[s, k] = Y[s, k] - _pairwise(row)
    return C, R


#: rows of the design ``residuals_t`` takes at a time (its partial sums, 8 x this, stay in L1)
RESIDUAL_BLOCK = 128


@njit(cache=True, boundscheck=False)
def residuals_t(MT, C, Y):
    """R[s] = Y[s] - M C[s] over the transposed design MT = M^T (p x n, C order), each row's
    sum of M_kj C_sj in ``_pairwise``'s order (eight partial sums over blocks of eight,
    combined pairwise, the rest in order; fewer than eight columns: in order from 0), so R is
    ``fit_rows``' residual bit for bit.  The rows of a block are independent lanes: every
    step is one elementwise multiply or add over a contiguous slice."""
    p, n = MT.shape
    S = Y.shape[0]
    m = p - p % 8
    R = np.empty((S, n))
    acc = np.empty((8, RESIDUAL_BLOCK))
    tot = np.empty(RESIDUAL_BLOCK)
    k0 = 0
    while k0 < n:
        b = min(RESIDUAL_BLOCK, n - k0)
        for s in range(S):
            if m == 0:
                for i in range(b):
                    tot[i] = 0.0
            else:
                for q in range(8):
                    c = C[s, q]
                    a = acc[q]
                    col = MT[q, k0:k0 + b]
                    for i in range(b):
                        a[i] = col[i] * c
                for j in range(8, m, 8):
                    for q in range(8):
                        c = C[s, j + q]
                        a = acc[q]
                        col = MT[j + q, k0:k0 + b]
                        for i in range(b):
                            a[i] = a[i] + col[i] * c
                a0, a1, a2, a3 = acc[0], acc[1], acc[2], acc[3]
                a4, a5, a6, a7 = acc[4], acc[5], acc[6], acc[7]
                for i in range(b):
                    tot[i] = ((a0[i] + a1[i]) + (a2[i] + a3[i])) + ((a4[i] + a5[i]) + (a6[i] + a7[i]))
            for j in range(m, p):
                c = C[s, j]
                col = MT[j, k0:k0 + b]
                for i in range(b):
                    tot[i] = tot[i] + col[i] * c
            y = Y[s, k0:k0 + b]
            r = R[s, k0:k0 + b]
            for i in range(b):
                r[i] = y[i] - (0.0 + tot[i])
        k0 += b
    return R


@njit(cache=True, inline="always")
def _design_row(t, mean, w, harmonics, cols, k, full, out, o):
    """out[o, :] = row k of the harmonic design [1, t - mean, s_h, c_h for h = 1 .. harmonics]
    at the columns ``cols`` (``full``: a buffer of the whole row; s_h, c_h as in
    ``harmonic_columns`` with ``rotate``: a streamed design is a long window's, the trend as
    numpy's ``t - mean``)."""
    tk = t[k]
    full[0] = 1.0
    full[1] = tk - mean
    if harmonics:
        _rotated(w * tk, harmonics, full, 2)
    for j in range(cols.size):
        out[o, j] = full[cols[j]]


@njit(cache=True, inline="always")
def _design_row_trig(t, mean, w, harmonics, cols, k, full, out, o, trig, made):
    """``_design_row`` (harmonics > 0) that leaves sin(w t_k) and cos(w t_k) in ``trig[2k]``,
    ``trig[2k + 1]``, or (``made``) takes them from there instead of calling sin and cos (the
    rest of the row is made from them: the same values)."""
    tk = t[k]
    full[0] = 1.0
    full[1] = tk - mean
    if made:
        s1, c1 = trig[2 * k], trig[2 * k + 1]
    else:
        x = w * tk
        s1, c1 = math.sin(x), math.cos(x)
        trig[2 * k] = s1
        trig[2 * k + 1] = c1
    _rotated_from(s1, c1, harmonics, full, 2)
    for j in range(cols.size):
        out[o, j] = full[cols[j]]


@njit(cache=True, inline="always")
def _kept(M, n, p, harmonics):
    """What a streamed design of n rows of p columns leaves in the buffer ``M`` for its residual
    pass: 2, its whole rows (room for n p values); 1, each row's sin(w t) and cos(w t) (room
    for 2 n, and harmonics to make from them); 0, nothing (the rows are made again)."""
    if M.shape[0] >= n * p:
        return 2
    if harmonics and M.shape[0] >= 2 * n:
        return 1
    return 0


@njit(cache=True)
def streamed_gram_rhs(t, mean, w, harmonics, cols, Y, with_gram, M):
    """(G, r) of the harmonic design at ``cols`` (``_design_row``) without a design array: each
    block of four rows made in a small buffer, then summed as ``gram`` and ``fit_rows`` sum the
    rows of the made design (the same products in the same order, so the same bits); G only
    when ``with_gram`` (else zeros).  One pass over the rows for the Gram matrix and every
    series' right-hand side.  For ``streamed_fit`` the rows are also left in ``M``
    (``_kept``): whole (row after row, C order) when it has room for them all, else each row's
    sin(w t) and cos(w t) (two values a row) when it has room for those, from which
    ``streamed_fit`` makes the rest of each row (a tenth of the memory: a thread's first long
    fit, whose fresh pages would cost more than the arithmetic)."""
    n = t.size
    p = cols.size
    S = Y.shape[0]
    full = np.empty(2 + 2 * harmonics)
    B = np.empty((4, p))
    G = np.zeros((p, p))
    r = np.zeros((S, p))
    kept = _kept(M, n, p, harmonics)
    k = 0
    while k + 4 <= n:
        if kept == 1:
            for q in range(4):
                _design_row_trig(t, mean, w, harmonics, cols, k + q, full, B, q, M, False)
        else:
            for q in range(4):
                _design_row(t, mean, w, harmonics, cols, k + q, full, B, q)
        if kept == 2:
            for q in range(4):
                for j in range(p):
                    M[(k + q) * p + j] = B[q, j]
        if with_gram:
            for i in range(p):
                a0, a1, a2, a3 = B[0, i], B[1, i], B[2, i], B[3, i]
                for j in range(i + 1):
                    g = G[i, j]
                    g += B[0, j] * a0
                    g += B[1, j] * a1
                    g += B[2, j] * a2
                    g += B[3, j] * a3
                    G[i, j] = g
        for s in range(S):
            y0, y1, y2, y3 = Y[s, k], Y[s, k + 1], Y[s, k + 2], Y[s, k + 3]
            for j in range(p):
                g = r[s, j]
                g += B[0, j] * y0
                g += B[1, j] * y1
                g += B[2, j] * y2
                g += B[3, j] * y3
                r[s, j] = g
        k += 4
    while k < n:
        if kept == 1:
            _design_row_trig(t, mean, w, harmonics, cols, k, full, B, 0, M, False)
        else:
            _design_row(t, mean, w, harmonics, cols, k, full, B, 0)
        if kept == 2:
            for j in range(p):
                M[k * p + j] = B[0, j]
        if with_gram:
            for i in range(p):
                a0 = B[0, i]
                for j in range(i + 1):
                    G[i, j] += B[0, j] * a0
        for s in range(S):
            y0 = Y[s, k]
            for j in range(p):
                r[s, j] += B[0, j] * y0
        k += 1
    for i in range(p):
        for j in range(i):
            G[j, i] = G[i, j]
    return G, r


@njit(cache=True)
def streamed_fit(t, mean, w, harmonics, cols, G_inv, r, Y, residuals, M):
    """(C, R) of the series Y over the harmonic design at ``cols`` from their right-hand sides
    r (``streamed_gram_rhs``): C[s] = G_inv r[s], each C_si the pairwise sum of G_inv_ij r_sj
    over j, and (when ``residuals``; else R has no columns) R[s] = Y[s] - M C[s], each row of M
    taken from ``M`` where ``streamed_gram_rhs`` left it whole, else made again in a small
    buffer (from the sines and cosines it left there, ``_kept``), and its product summed
    pairwise: ``fit_rows``'s values."""
    n = t.size
    S, p = r.shape
    C = np.empty((S, p))
    row = np.empty(p)
    for s in range(S):
        for i in range(p):
            for j in range(p):
                row[j] = G_inv[i, j] * r[s, j]
            C[s, i] = _pairwise(row)
    R = np.empty((S, n if residuals else 0))
    if residuals:
        full = np.empty(2 + 2 * harmonics)
        B = np.empty((1, p))
        kept = _kept(M, n, p, harmonics)
        for k in range(n):
            if kept == 2:
                for j in range(p):
                    B[0, j] = M[k * p + j]
            elif kept == 1:
                _design_row_trig(t, mean, w, harmonics, cols, k, full, B, 0, M, True)
            else:
                _design_row(t, mean, w, harmonics, cols, k, full, B, 0)
            for s in range(S):
                for j in range(p):
                    row[j] = B[0, j] * C[s, j]
                R[s, k] = Y[s, k] - _pairwise(row)
    return C, R


@njit(cache=True)
def all_finite(v):
    """Every value of v is finite (no NaN, no infinity): the verdict's check of each signal."""
    for k in range(v.size):
        if not math.isfinite(v[k]):
            return False
    return True


__all__ = ["harmonic_columns", "gram", "fit_rows", "residuals_t", "streamed_gram_rhs", "streamed_fit",
           "all_finite", "PAIRWISE_BLOCK", "RESIDUAL_BLOCK"]
