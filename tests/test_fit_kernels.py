"""The compiled kernels of the fits (hydrocli.judge.fit_kernels) give the numpy expressions'
values bit for bit: the design, its Gram matrix, the right-hand side and the prediction."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CONFIGS, load
from hydrocli.judge import fit_kernels as fk
from hydrocli.judge import tracking_metrics as tm
from hydrocli.judge import verdict


def _numpy_design(t, w, harmonics, rotate=False):
    """The harmonic design in numpy: np.sin(h * w * t) ..., or (``rotate``, a long window's)
    sin(w t), cos(w t), then angle addition for each harmonic."""
    cols = [np.ones_like(t), t - t.mean()]
    s1, c1 = np.sin(w * t), np.cos(w * t)
    s, c = s1, c1
    for h in range(1, harmonics + 1):
        if not rotate:
            s, c = np.sin(h * w * t), np.cos(h * w * t)
        elif h > 1:
            s, c = s * c1 + c * s1, c * c1 - s * s1
        cols += [s, c]
    return np.column_stack(cols)


def _numpy_gram(M):
    p = M.shape[1]
    G = np.empty((p, p))
    for i in range(p):
        G[i] = (M * M[:, i:i + 1]).sum(axis=0)
    return G


@pytest.mark.parametrize("preset", ["rig_ch4_pressure_tracking", "sim_ch6_force_tracking_2hz",
                                    "ch2_closed_loop_sine", "rig_ch6_force_tracking_prephase"])
def test_the_harmonic_design_is_numpys_on_the_presets_time_axes(preset):
    cfg = load(CONFIGS / f"{preset}.yaml")
    t = np.arange(cfg.n_ticks) * cfg.T
    t = t[t >= cfg.metrics.settle_time]
    w = 2.0 * np.pi * cfg.reference.frequency
    assert tm._trig_agrees()
    M = tm.harmonic_design(t, w, verdict.HARMONICS)
    ref = _numpy_design(t, w, verdict.HARMONICS)
    assert M.flags.c_contiguous and np.array_equal(M, ref)
    assert np.array_equal(tm.gram(M), _numpy_gram(ref))


@pytest.mark.parametrize("f", [0.5, 1.0, 2.0, 7.3])
def test_a_long_windows_harmonics_come_from_angle_addition_as_close_as_numpys_own(f):
    """Beyond ROTATE_ROWS the harmonics above the first are made by angle addition: numpy's
    expressions of it give the same bits, the fundamental is np.sin's bit for bit (the sinusoid
    fits of phase_lag read it), and every harmonic is np.sin(h * w * t) to within the rounding
    of that argument (a few eps times h w t)."""
    t = 3.0 + np.arange(tm.ROTATE_ROWS + 1001) * 1e-3
    w = 2.0 * np.pi * f
    M = tm.harmonic_design(t, w, verdict.HARMONICS)
    assert np.array_equal(M, _numpy_design(t, w, verdict.HARMONICS, rotate=True))
    exact = _numpy_design(t, w, verdict.HARMONICS)
    assert np.array_equal(M[:, :4], exact[:, :4])
    gap = np.abs(M - exact).max()
    assert 0 < gap < 4 * np.finfo(float).eps * verdict.HARMONICS * w * t.max()
    with_numpy = np.empty_like(M)  # (where the kernel's libm differs from numpy's: numpy's steps)
    orig = tm._trig_agrees
    try:
        tm._trig_agrees = lambda streamed=False: False
        tm._trig_columns(t, w, verdict.HARMONICS, True, with_numpy, 2)
        tm._trig_columns(t[:100], w, verdict.HARMONICS, False, with_numpy[:100], 2)
    finally:
        tm._trig_agrees = orig
    assert np.array_equal(with_numpy[100:, 2:], M[100:, 2:])
    assert np.array_equal(with_numpy[:100, 2:], exact[:100, 2:])
    # one window past the bound is a long one; one at it, a short one
    assert np.array_equal(tm.harmonic_design(t[:tm.ROTATE_ROWS], w, 3), _numpy_design(t[:tm.ROTATE_ROWS], w, 3))


@pytest.mark.parametrize("p", [2, 3, 7, 8, 9, 15, 16, 22, 23, 40, 128])
def test_gram_rhs_and_predict_round_as_numpy(p):
    rng = np.random.default_rng(p)
    n = 3001
    M = rng.standard_normal((n, p)) * np.exp(rng.uniform(-20, 20, p))
    y = rng.standard_normal(2 * n)[::2] * 1e3  # (a strided series too)
    assert np.array_equal(fk.gram(M), _numpy_gram(M))
    G_inv = rng.standard_normal((p, p))
    Y = np.stack([y, -2 * y, y[::-1]])
    C, R = fk.fit_rows(M, G_inv, Y, True)
    for s in range(3):
        rhs = np.einsum("ij,i->j", M, Y[s])
        assert np.array_equal(rhs, (M * Y[s][:, None]).sum(axis=0))
        assert np.array_equal(C[s], (G_inv * rhs[None, :]).sum(axis=1))
        assert np.array_equal(R[s], Y[s] - (M * C[s][None, :]).sum(axis=1))
    assert np.array_equal(fk.fit_rows(M, G_inv, Y[:1], False)[0], C[:1])
    # the residuals over the transposed design, a block of rows as lanes: the same bits
    MT = np.ascontiguousarray(M.T)
    assert fk.residuals_t(MT, C, Y).tobytes() == R.tobytes()
    assert fk.residuals_t(MT[:, :fk.RESIDUAL_BLOCK - 3], C, Y[:, :fk.RESIDUAL_BLOCK - 3]).tobytes() == \
        R[:, :fk.RESIDUAL_BLOCK - 3].tobytes()  # (one block, shorter than its size)
    fit = tm.Fit(M)  # through the fit, a series at a time (and its numpy expressions)
    assert np.array_equal(fit.coefficients(y), (fit.G_inv * np.einsum("ij,i->j", M, y)[None, :]).sum(axis=1))
    assert [r.tobytes() for r in fit.residuals([y, 2 * y])] == \
        [(v - (M * fit.coefficients(v)[None, :]).sum(axis=1)).tobytes() for v in (y, 2 * y)]


def test_a_one_column_design_is_numpys():
    rng = np.random.default_rng(1)
    M, y = rng.standard_normal((3001, 1)), rng.standard_normal(3001)
    fit = tm.Fit(M)
    assert np.array_equal(tm.gram(M), _numpy_gram(M))
    assert np.array_equal(fit.coefficients(y), (fit.G_inv * np.einsum("ij,i->j", M, y)[None, :]).sum(axis=1))


def test_signed_zeros_sum_as_numpy_sums_them():
    M = np.array([[-0.0, 1.0], [-0.0, -1.0]] * 5)
    C, R = fk.fit_rows(M, np.eye(2), np.ones((1, 10)), True)
    rhs = np.einsum("ij,i->j", M, np.ones(10))
    for got, want in ((fk.gram(M), _numpy_gram(M)), (C[0], (np.eye(2) * rhs[None, :]).sum(axis=1)),
                      (R[0], 1.0 - (M * C[0][None, :]).sum(axis=1)),
                      (fk.residuals_t(np.ascontiguousarray(M.T), C, np.ones((1, 10)))[0], R[0])):
        assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))


def test_a_long_window_is_streamed_shared_within_a_judge_and_gets_the_made_designs_values(monkeypatch):
    """A window longer than the per-process cache keeps is fitted without making its design
    (the rows made block by block as the kernels sum), over one fit per judge, with the values
    the made design gives, bit for bit."""
    cfg = load(CONFIGS / "rig_ch4_pressure_tracking.yaml")
    f = cfg.reference.frequency
    rng = np.random.default_rng(5)
    t = np.arange(40_001) * 1e-3  # more rows than the per-process cache keeps (and not a multiple of 4)
    e = np.sin(2 * np.pi * f * t) + 0.05 * np.sin(2 * np.pi * 23.0 * t) + 1e-3 * rng.standard_normal(t.size)
    assert t.size > tm._DESIGN_MAX_ROWS

    def fits():
        return [verdict.oscillation(t, e, cfg), verdict.oscillation(t, 2 * e, cfg), tm.fit_sinusoid(t, e, f)]

    alone = fits()
    built, streamed = [], []
    fit, sfit = tm.Fit, tm.StreamedFit

    def counting(M, G=None):
        if G is None:
            built.append(M.shape)
        return fit(M, G)

    def counting_streamed(t_, mean, w, harmonics, cols, G=None):
        streamed.append(len(cols))
        return sfit(t_, mean, w, harmonics, cols, G)

    monkeypatch.setattr(tm, "Fit", counting)
    monkeypatch.setattr(tm, "StreamedFit", counting_streamed)
    with tm.designs_shared():
        shared = fits() + [tm.fit_sinusoid(t, 3 * e, f)]
    assert shared[:3] == alone  # bit for bit
    assert built == [] and streamed == [2 + 2 * verdict.HARMONICS, 3]  # one design, never made, for every fit
    assert tm._SCOPE.get() is None  # nothing kept after the block
    # the sinusoid fit first (as the metrics run before the verdict): its three columns summed alone
    with tm.designs_shared():
        first = [tm.fit_sinusoid(t, e, f), verdict.oscillation(t, e, cfg)]
    assert first == [alone[2], alone[0]]
    # the same bits as the made design (where the streamed kernels cannot be used)
    monkeypatch.setattr(tm, "streamed_design", lambda *a: None)
    assert fits() == alone and built == [(t.size, 2 + 2 * verdict.HARMONICS)] * 3
    made = tm.harmonic_fit(t, f)
    s = sfit(t, float(t.mean()), 2 * np.pi * f, 10, tuple(range(22)))
    assert [r.tobytes() for r in s.residuals([e, -e])] == [r.tobytes() for r in made.residuals([e, -e])]
    assert np.array_equal(s.G, made.G) and np.array_equal(s.coefficients(e), made.coefficients(e))
    sub = sfit(t, float(t.mean()), 2 * np.pi * f, 1, (2, 3, 0))
    assert np.array_equal(sub.coefficients(e), made.columns((2, 3, 0)).coefficients(e))
    assert np.array_equal(sub.G, made.columns((2, 3, 0)).G)
    # a sub-fit of higher harmonics makes them up to the highest it uses, with the full design's values
    cols = (7, 1, 12, 0)
    hi = s.columns((7, 1, 12, 0))
    assert hi.harmonics == 6 and tuple(hi.cols) == cols
    assert np.array_equal(hi.coefficients(e), made.columns(cols).coefficients(e))
    alone_hi = sfit(t, float(t.mean()), 2 * np.pi * f, 6, cols)  # (its Gram matrix summed over these columns)
    assert np.array_equal(alone_hi.coefficients(e), made.columns(cols).coefficients(e))
    assert np.array_equal(alone_hi.G, made.columns(cols).G)


def test_the_sinusoid_fit_is_the_fit_of_its_three_columns_alone():
    """Its columns of the harmonic design and the block of its Gram matrix give what a design of
    [sin(w t), cos(w t), 1] made in numpy gives, bit for bit."""
    rng = np.random.default_rng(11)
    t = 1.5 + np.arange(9000) * 1e-3
    y = 3.0 * np.sin(2 * np.pi * 2.0 * t + 0.4) + 0.2 + 0.01 * rng.standard_normal(t.size)
    w = 2.0 * np.pi * 2.0
    M = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    G_inv = tm._invert(_numpy_gram(M))
    a, b, c = (G_inv * np.einsum("ij,i->j", M, y)[None, :]).sum(axis=1)
    assert tm.fit_sinusoid(t, y, 2.0) == (float(np.hypot(a, b)), float(np.arctan2(b, a)), float(c))


def test_the_finiteness_check_is_numpys():
    rng = np.random.default_rng(2)
    for bad in (np.nan, np.inf, -np.inf, None):
        v = rng.standard_normal(1001) * 1e307
        if bad is not None:
            v[rng.integers(v.size)] = bad
        for x in (v, v[::3], v[:0], v[500:]):
            assert verdict._finite(x) == bool(np.all(np.isfinite(x)))
    assert verdict._finite(np.array([1e308, 1e308]))  # (a sum that overflows: every value is finite)


def test_a_long_windows_gram_matrix_is_kept_for_its_time_axis_only(monkeypatch):
    """A streamed design's Gram matrix is reused for an equal time axis (the same bits as summed
    afresh) and never for another axis with the same length, start and end."""
    cfg = load(CONFIGS / "rig_ch4_pressure_tracking.yaml")
    monkeypatch.setattr(tm, "_LONG_GRAMS", {})
    tm._trig_agrees(streamed=True)  # (the libm probe first: run alone, the test would record it too)
    summed = []
    kernel = fk.streamed_gram_rhs

    def recording(t_, mean, w, harmonics, cols, Y, with_gram, M):
        summed.append(with_gram)
        return kernel(t_, mean, w, harmonics, cols, Y, with_gram, M)

    monkeypatch.setattr(fk, "streamed_gram_rhs", recording)
    t = np.arange(40_000) * 1e-3
    t2 = t.copy()
    t2[1:-1] += 1e-7  # same size, first and last sample: another axis
    e = np.sin(2 * np.pi * 3.0 * t) + 0.05 * np.sin(2 * np.pi * 23.0 * t)
    first = verdict.oscillation(t, e, cfg)
    assert verdict.oscillation(t, e, cfg) == first and summed == [True, False]  # kept, the same bits
    other = verdict.oscillation(t2, e, cfg)
    assert summed[2] is True and other != first  # not another axis's
    monkeypatch.setattr(tm, "_LONG_GRAMS", {})
    assert verdict.oscillation(t2, e, cfg) == other
    made = tm.Fit(tm.harmonic_design(t2, 2 * np.pi * cfg.reference.frequency, verdict.HARMONICS))
    assert np.array_equal(next(iter(tm._LONG_GRAMS.values()))[1], made.G)


def test_streamed_fits_in_threads_and_without_the_rows_buffer_give_the_same_bits(monkeypatch):
    """Each thread keeps its own buffer of a streamed design's rows; a design too long for it
    makes its rows again for the residuals, with the same values."""
    from concurrent.futures import ThreadPoolExecutor

    cfg = load(CONFIGS / "rig_ch4_pressure_tracking.yaml")
    rng = np.random.default_rng(9)
    ts = [np.arange(40_000 + 7 * i) * 1e-3 for i in range(4)]  # different lengths: buffers resized
    es = [np.sin(2 * np.pi * 2.0 * t) + 0.1 * np.sin(2 * np.pi * 31.0 * t) + 1e-3 * rng.standard_normal(t.size)
          for t in ts]
    alone = [verdict.oscillation(t, e, cfg) for t, e in zip(ts, es)]
    with ThreadPoolExecutor(4) as pool:
        for _ in range(3):
            assert list(pool.map(lambda te: verdict.oscillation(*te, cfg), zip(ts, es))) == alone
    monkeypatch.setattr(tm, "_SCRATCH_MAX", 10)
    assert [verdict.oscillation(t, e, cfg) for t, e in zip(ts, es)] == alone


def test_a_threads_first_long_fit_keeps_each_rows_sine_and_cosine_and_later_ones_the_whole_rows():
    """A process's one long run touches a tenth of the fresh pages (two values a row); from a
    thread's second long fit on, the buffer holds whole rows; all three ways give the same bits."""
    import threading

    cfg = load(CONFIGS / "rig_ch4_pressure_tracking.yaml")
    t = np.arange(50_000) * 1e-3
    e = np.sin(2 * np.pi * 2.0 * t) + 0.1 * np.sin(2 * np.pi * 37.0 * t)
    sizes, got = [], []

    def fits():
        for _ in range(3):
            got.append(verdict.oscillation(t, e, cfg))
            sizes.append(tm._SCRATCH.bufs["rows"].size)

    tm._trig_agrees(streamed=True)
    th = threading.Thread(target=fits)  # (a thread of its own: no long fit before)
    th.start()
    th.join()
    p = 2 + 2 * verdict.HARMONICS
    assert sizes[0] == 2 * t.size and sizes[1] >= t.size * p and sizes[2] == sizes[1]
    assert got[0] == got[1] == got[2]
