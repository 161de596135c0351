"""The least-squares designs of the verdict and the sinusoid fits are made once per time axis
(``tracking_metrics.design``): a cached design gives the very values a fresh one does, and a
different time axis of the same length never gets another's design."""

from __future__ import annotations

import numpy as np

from conftest import ROOT, load
from hydrocli.judge import tracking_metrics as tm
from hydrocli.judge import verdict


def test_a_cached_design_gives_the_same_bits_and_follows_its_time_axis(monkeypatch):
    cfg = load(ROOT / "configs/rig_ch4_pressure_tracking.yaml")  # a sine reference: the harmonic design
    rng = np.random.default_rng(7)
    t1 = np.arange(6000) * 1e-3
    t2 = t1 + 0.25  # same length, another window
    e = np.sin(2 * np.pi * cfg.reference.frequency * t1) + 0.1 * np.sin(2 * np.pi * 37.0 * t1) \
        + 1e-3 * rng.standard_normal(t1.size)
    monkeypatch.setattr(tm, "_DESIGNS", {})
    fresh = [verdict.oscillation(t, e, cfg) for t in (t1, t2)] + [tm.fit_sinusoid(t1, e, 2.0)]
    assert len(tm._DESIGNS) == 3
    cached = [verdict.oscillation(t, e, cfg) for t in (t1, t2)] + [tm.fit_sinusoid(t1, e, 2.0)]
    assert cached == fresh  # bit for bit
    assert fresh[0] != fresh[1]  # the two axes give their own fits
    assert abs(fresh[0][0] - 37.0) < 0.5 and abs(fresh[0][1] - 0.1) < 0.01  # the 37 Hz residual
    # without any cache (over the row limit) the same values again
    monkeypatch.setattr(tm, "_DESIGN_MAX_ROWS", 10)
    assert [verdict.oscillation(t, e, cfg) for t in (t1, t2)] + [tm.fit_sinusoid(t1, e, 2.0)] == fresh
    # at most _DESIGN_KEEP designs are kept
    monkeypatch.setattr(tm, "_DESIGN_MAX_ROWS", 32768)
    for k in range(8):
        tm.fit_sinusoid(t1 + k, e, 2.0)
    assert len(tm._DESIGNS) == tm._DESIGN_KEEP
    assert not next(iter(tm._DESIGNS.values()))[1].M.flags.writeable


def test_the_fit_agrees_with_lstsq_and_does_not_depend_on_the_thread_it_runs_in():
    """The normal equations in elementwise numpy give lstsq's coefficients (to rounding), and the
    same bits from concurrent threads (a multi-threaded BLAS would not: a Dask worker's threads)."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(3)
    t = np.arange(10_000) * 1e-3
    w = 2 * np.pi * 1.0
    cols = [np.ones_like(t), t - t.mean()] + [f(h * w * t) for h in range(1, 11) for f in (np.sin, np.cos)]
    M = np.column_stack(cols)
    y = M @ rng.standard_normal(M.shape[1]) + 0.01 * rng.standard_normal(t.size)
    fit = tm.Fit(M)
    c = fit.coefficients(y)
    ref, *_ = np.linalg.lstsq(M, y, rcond=None)
    assert np.allclose(c, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda _: tm.Fit(M).coefficients(y).tobytes(), range(8)))
    assert set(got) == {c.tobytes()}
    # its right-hand side (einsum, no temporary) is the elementwise product summed row by row, bit
    # for bit, as the fits were made before: a numpy whose einsum sums otherwise fails here
    rhs = (M * y[:, None]).sum(axis=0)
    assert np.array_equal(c, (fit.G_inv * rhs[None, :]).sum(axis=1))
    # a dependent column (t - mean of a constant axis) is left out, not a division by zero
    M1 = np.column_stack([np.ones(5), np.zeros(5)])
    assert np.allclose(tm.Fit(M1).coefficients(np.full(5, 2.0)), [2.0, 0.0])
