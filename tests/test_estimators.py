"""Estimators of the thesis C code (Appendix A), MODEL.md §4: paper numbers, streaming
equals batch, chunks equal all at once, bumpless starts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter, lfilter_zi

from hydrocli.model import estimators as est

T = 1e-3

# Appendix A (thesis p. 110): x2 = 0.93239381990595*x2old + 70.0*(x1 - x1old)
C_POLE = 0.93239381990595
# Appendix A: x3f = 2.87435689267748*x3fold1 - 2.75648319522570*x3fold2 + 0.88189313059249*x3fold3
#                   + 0.29146494465726e-4*x3 + 0.87439483397844e-4*x3old1 + ...
C_B = np.array([0.29146494465726e-4, 0.87439483397844e-4, 0.87439483396068e-4, 0.29146494466281e-4])
C_A = np.array([1.0, -2.87435689267748, 2.75648319522570, -0.88189313059249])


def _signal(n=3000, seed=1):
    """A smooth position-like signal with noise: something for the filters to chew on."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T
    return 0.009 * np.sin(2 * np.pi * t) + 0.002 * np.sin(2 * np.pi * 7.3 * t) + 1e-5 * rng.standard_normal(n)


# ---------------------------------------------------------------- paper numbers


def test_lpd_pole_and_gain_match_the_c_code():
    pole, gain = est.lpd_coefficients(70.0, T)
    assert abs(pole - C_POLE) < 1e-14
    assert gain == 70.0


def test_butterworth_coefficients_match_the_c_code():
    b, a = est.butter_coefficients(3, 10.0, 1000.0)
    assert b.shape == (4,) and a.shape == (4,)
    np.testing.assert_allclose(b, C_B, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a, C_A, rtol=0, atol=1e-10)
    # tighter than the spec asks: the C code's digits are scipy's to ~1e-11 relative
    np.testing.assert_allclose(b, C_B, rtol=1e-9)
    # unity DC gain (a low-pass)
    assert abs(b.sum() / a.sum() - 1.0) < 1e-9


def test_observer_packs_the_c_code_coefficients():
    op = est.ObserverConfig(pressure_filter=True).pack(T)
    OP = est.OP
    assert abs(op[OP.pole] - C_POLE) < 1e-14 and op[OP.gain] == 70.0
    np.testing.assert_allclose(op[OP.b0:OP.b3 + 1], C_B, atol=1e-10)
    np.testing.assert_allclose(op[OP.a0:OP.a3 + 1], C_A, atol=1e-10)


def test_observer_without_pressure_filter_designs_none():
    # a disabled filter is not designed (so e.g. rate=20 Hz with its 10 Hz default is no error)
    op = est.ObserverConfig(pressure_filter=False).pack(1 / 20.0)
    np.testing.assert_array_equal(op[est.OP.b0:est.OP.a3 + 1], [1, 0, 0, 0, 1, 0, 0, 0])


# ---------------------------------------------------------------- IIR against scipy


def test_iir_equals_lfilter_from_steady_state():
    b, a = est.butter_coefficients(3, 10.0, 1000.0)
    x = 2e6 + 1e6 * _signal()
    y, _ = est.iir_filter(x, b, a)  # bumpless: steady state for x[0]
    y_ref, _ = lfilter(b, a, x, zi=lfilter_zi(b, a) * x[0])
    np.testing.assert_allclose(y, y_ref, rtol=1e-12, atol=1e-9 * np.abs(x).max())


def test_iir_equals_lfilter_from_rest():
    b, a = est.butter_coefficients(3, 10.0, 1000.0)
    x = _signal()
    y, _ = est.iir_filter(x, b, a, state=np.zeros(6))
    np.testing.assert_allclose(y, lfilter(b, a, x), rtol=1e-12, atol=1e-15)


def test_iir_step_response_reaches_the_input():
    b, a = est.butter_coefficients(3, 10.0, 1000.0)
    y, _ = est.iir_filter(np.ones(1000), b, a, state=np.zeros(6))
    assert y[0] == pytest.approx(C_B[0], rel=1e-9)
    assert abs(y[-1] - 1.0) < 1e-6  # 10 Hz corner: settled after 1 s


# ---------------------------------------------------------------- chunks equal all at once


def _chunks(n, seed=3):
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.choice(np.arange(1, n), size=12, replace=False))
    return np.split(np.arange(n), cuts)


def _chained(run, x):
    out, state = [], None
    for idx in _chunks(x.size):
        y, state = run(x[idx], state)
        out.append(y)
    return np.concatenate(out)


def test_lpd_in_chunks_equals_all_at_once():
    x = _signal()
    whole, _ = est.lpd_filter(x, 70.0, T)
    parts = _chained(lambda xs, st: est.lpd_filter(xs, 70.0, T, st) if st is not None
                     else est.lpd_filter(xs, 70.0, T), x)
    assert np.array_equal(whole, parts)


def test_median_in_chunks_equals_all_at_once():
    x = _signal()
    whole, _ = est.median_filter(x)
    parts = _chained(lambda xs, st: est.median_filter(xs, st), x)
    assert np.array_equal(whole, parts)


def test_iir_in_chunks_equals_all_at_once():
    b, a = est.butter_coefficients(3, 10.0, 1000.0)
    x = 1e6 * _signal()
    whole, _ = est.iir_filter(x, b, a)
    parts = _chained(lambda xs, st: est.iir_filter(xs, b, a, st), x)
    assert np.array_equal(whole, parts)


def test_chunks_with_a_short_first_chunk():
    """A one-sample first chunk: the bumpless init must not depend on the chunk length."""
    x = _signal(200)
    b, a = est.butter_coefficients(3, 10.0, 1000.0)
    for run in (lambda xs, st: est.lpd_filter(xs, 70.0, T, st),
                lambda xs, st: est.median_filter(xs, st),
                lambda xs, st: est.iir_filter(xs, b, a, st)):
        whole, _ = run(x, None)
        y0, st = run(x[:1], None)
        y1, _ = run(x[1:], st)
        assert np.array_equal(whole, np.concatenate([y0, y1]))


# ---------------------------------------------------------------- median


def _median_reference(s):
    """Median of (s_k, s_k-4, s_k-8), with s_{k<0} = s_0 (the bumpless fill)."""
    pad = np.concatenate([np.full(8, s[0]), s])
    return np.array([np.median([pad[k + 8], pad[k + 4], pad[k]]) for k in range(s.size)])


def test_median_equals_a_direct_implementation():
    s = _signal(500)
    y, _ = est.median_filter(s)
    assert np.array_equal(y, _median_reference(s))


def test_median_removes_a_single_sample_spike():
    s = np.linspace(0.0, 0.05, 200)  # a ramp (a smooth velocity estimate)
    spiked = s.copy()
    spiked[100] += 10.0
    y, _ = est.median_filter(spiked)
    assert np.abs(y - s).max() < 0.05 / 199 * 9  # at most the 8-sample lag of the ramp
    assert y.max() <= s.max()
    y_clean, _ = est.median_filter(s)
    assert np.array_equal(y[:100], y_clean[:100])


def test_median3_of_every_order():
    for a, b, c in ((1, 2, 3), (1, 3, 2), (2, 1, 3), (2, 3, 1), (3, 1, 2), (3, 2, 1), (2, 2, 1), (1, 1, 1)):
        assert est.median3(float(a), float(b), float(c)) == sorted((a, b, c))[1]


# ---------------------------------------------------------------- LPD behaviour


def test_lpd_of_a_ramp_converges_to_its_slope():
    slope = 0.04  # m/s
    x = slope * np.arange(2000) * T
    y, _ = est.lpd_filter(x, 70.0, T)
    pole = math.exp(-70 * T)
    # steady state of y = pole*y + 70*slope*T: the ZOH-discretised LPD reads the
    # slope times 70T/(1 - exp(-70T)) = 1.0354 (a 3.5 % over-read at T = 1 ms, as in the C code)
    steady = 70.0 * slope * T / (1.0 - pole)
    assert y[-1] == pytest.approx(steady, rel=1e-12)
    assert y[-1] == pytest.approx(slope, rel=0.04)
    assert abs(y[-1] - slope) > 0.03 * slope  # the over-read is real: not the exact slope
    # the approach is first order with the 70 rad/s pole: after 100 ms, within 0.1 %
    assert abs(y[100] - steady) / steady < 1e-3


def test_lpd_matches_its_difference_equation():
    x = _signal(300)
    y, _ = est.lpd_filter(x, 70.0, T)
    prev_x, prev_y = x[0], 0.0
    for k in range(x.size):
        ref = C_POLE * prev_y + 70.0 * (x[k] - prev_x)
        assert y[k] == pytest.approx(ref, rel=1e-12, abs=1e-15)
        prev_x, prev_y = x[k], y[k]


# ---------------------------------------------------------------- bumpless starts


@pytest.mark.parametrize("x0", [0.0, 0.0123, -2.5e6])
def test_bumpless_start_on_a_constant_input(x0):
    x = np.full(50, x0)
    b, a = est.butter_coefficients(3, 10.0, 1000.0)
    v, _ = est.lpd_filter(x, 70.0, T)
    assert np.array_equal(v, np.zeros(50))
    m, _ = est.median_filter(x)
    assert np.array_equal(m, x)
    p, _ = est.iir_filter(x, b, a)
    # equal to the input up to rounding (the DC gain sum(b)/sum(a) is 1 - 1e-12 in floating point)
    np.testing.assert_allclose(p, x, rtol=1e-10, atol=0)
    assert np.ptp(p) <= 1e-10 * max(abs(x0), 1.0)  # steady from the first sample


def test_observer_bumpless_start_at_rest():
    obs = est.Observer(est.ObserverConfig(pressure_filter=True), T)
    y = np.array([-0.0017614, 3.1e5, 0.0, 0.0])
    obs.init(y)
    log = np.full((20, 3), np.nan)
    for k in range(20):
        z = obs.step(y, log, k)
        assert z[0] == y[0] and z[3] == y[2]
        assert z[1] == 0.0 and z[4] == 0.0
        assert z[2] == pytest.approx(y[1], rel=1e-10)
    np.testing.assert_allclose(log[:, 1], y[1], rtol=1e-10)
    assert np.array_equal(log[:, [0, 2]], np.zeros((20, 2)))


def test_observer_true_velocity_start_in_motion_has_no_acceleration_kick():
    """Bumpless start (STYLE §3) with ``velocity: true`` and a piston that is already moving
    at a constant velocity: a_hat (the LPD of x2_hat, used for the force estimate k*x1 + m*a)
    must start at 0, not at 70*v0."""
    obs = est.Observer(est.ObserverConfig(velocity="true"), T)
    v0 = 0.02
    y = np.array([0.0, 0.0, 0.0, v0])
    obs.init(y)
    log = np.full((1, 3), np.nan)
    z = obs.step(y, log, 0)
    assert z[1] == v0
    assert z[4] == 0.0, f"a_hat kicks to {z[4]:g} m/s^2 on the first sample"


def test_observer_velocity_estimate_of_a_ramp():
    """LPD + median over a ramp position reads the slope (times the discrete gain) after the lag."""
    obs = est.Observer(est.ObserverConfig(), T)
    slope = 0.03
    log = np.full((1000, 3), np.nan)
    obs.init(np.array([0.0, 0.0, 0.0, np.nan]))
    for k in range(1000):
        obs.step(np.array([slope * k * T, 0.0, 0.0, np.nan]), log, k)
    assert log[-1, 0] == pytest.approx(slope * 70 * T / (1 - C_POLE), rel=1e-9)
    assert np.isfinite(log).all()  # a NaN v_true is ignored when the LPD is selected


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5])
def test_butterworth_design_is_scipys_to_the_last_bit(order):
    """butter_coefficients designs without scipy.signal (a second of start-up); the result is
    scipy.signal.butter's, bit for bit, so filtered runs are unchanged."""
    from scipy.signal import butter

    rng = np.random.default_rng(order)
    for cutoff, rate in [(10.0, 1000.0), (1.0, 1000.0), (49.0, 100.0), (200.0, 1000.0)] + \
            [(float(f), 1000.0) for f in rng.uniform(0.5, 499.5, 50)]:
        b, a = est.butter_coefficients(order, cutoff, rate)
        bs, as_ = butter(order, 2.0 * cutoff / rate)
        np.testing.assert_allclose(b, bs, rtol=1e-12, atol=0)
        np.testing.assert_allclose(a, as_, rtol=1e-12, atol=1e-15)
        assert np.array_equal(b, bs) and np.array_equal(a, as_), (order, cutoff, rate)
        assert b.dtype == a.dtype == np.float64 and b.flags.c_contiguous and a.flags.c_contiguous


def test_butterworth_refuses_a_cutoff_at_or_above_nyquist():
    with pytest.raises(ValueError, match="half the rate"):
        est.butter_coefficients(3, 500.0, 1000.0)
