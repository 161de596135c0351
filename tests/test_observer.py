"""The model-based velocity observer (``controller.velocity.estimator: observer``): a
steady-state Kalman filter on the position with the measured pressure as force input."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONFIGS

from hydrocli.config import ConfigError, load_config
from hydrocli.model.controllers import REGISTRY
from hydrocli.model.estimators import OF, Observer, ObserverConfig, kalman_design
from hydrocli.run.runner import simulate

T = 1e-3


def test_kalman_design_is_a_stable_steady_state_filter():
    kd = kalman_design(24.0, 16010.0, 3.2673e-4, T, 2e-5, 1e3)
    assert np.all(np.abs(kd.poles) < 1.0)
    assert 0 < kd.L[0] < 1 and kd.L[1] > 0 and kd.L[2] > 0
    # ZOH of x2' = (A*PL - k*x1 + d)/m: a constant PL over one tick moves x2 by about A*PL*T/m
    assert kd.Bd[1] == pytest.approx(3.2673e-4 * T / 24.0, rel=1e-3)
    # more trust in the measurement (less position noise) gives a faster filter
    fast = kalman_design(24.0, 16010.0, 3.2673e-4, T, 2e-6, 1e3)
    assert np.max(np.abs(fast.poles)) < np.max(np.abs(kd.poles))


def _rig_run():
    cfg = load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml", ["duration=6", "metrics.settle_time=1"])
    return cfg, simulate(cfg).as_dict()


def _estimate(velocity: str, y: np.ndarray, **kw) -> np.ndarray:
    ob = Observer(ObserverConfig(velocity=velocity, median=velocity == "lpd", **kw), T)
    log = np.zeros((1, 3))
    ob.init(y[0])
    return np.array([ob.step(row, log, 0)[1] for row in y])


def test_observer_estimates_velocity_better_than_the_lpd_from_the_same_sensors():
    """Offline on one rig run's measurements (12-bit, noise): the observer's velocity error
    against the plant's true velocity is below the LPD + median's (measured: 5.6 against
    7.5 mm/s)."""
    cfg, d = _rig_run()
    m = cfg.controller.model
    nan = np.full(d["t"].size, np.nan)  # a rig has no true velocity: the observer must not need it
    y = np.column_stack([d["position"], d["load_pressure"], d["valve_position"], nan])
    v_lpd = _estimate("lpd", y)
    v_obs = _estimate("observer", y, model=(m.m, m.k, m.A, m.x_s))
    assert np.all(np.isfinite(v_obs))
    w = d["t"] >= 1.0
    err = {n: np.sqrt(np.mean((v[w] - d["velocity_true"][w]) ** 2)) for n, v in (("lpd", v_lpd), ("obs", v_obs))}
    assert err["obs"] < 0.8 * err["lpd"], err


def test_observer_runs_in_the_loop_from_sensors_only():
    cfg = load_config(CONFIGS / "rig_ch6_force_tracking_observer.yaml", ["duration=3", "metrics.settle_time=1"])
    assert cfg.sensors.enabled and cfg.controller.velocity.estimator == "observer"
    d = simulate(cfg).as_dict()
    assert np.all(np.isfinite(d["velocity_estimate"]))
    assert not np.array_equal(d["velocity_estimate"], d["velocity_true"])


def test_observer_options_are_checked():
    with pytest.raises(ConfigError, match="median: applies to the lpd estimator only"):
        load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml", ["controller.velocity.estimator=observer",
                                                                  "controller.velocity.median=true"])
    # (the estimator alone: the LPD's median goes with the LPD)
    assert load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml",
                       ["controller.velocity.estimator=observer"]).controller.velocity.median is False
    with pytest.raises(ConfigError, match="observer is a sampled-loop estimator"):
        simulate(load_config(CONFIGS / "sim_ch6_force_tracking_1hz.yaml", ["controller.velocity.estimator=observer"]))
    with pytest.raises(ConfigError, match="position_noise: must be > 0"):
        load_config(CONFIGS / "rig_ch6_force_tracking_observer.yaml", ["controller.velocity.observer.position_noise=0"])


def _errors(preset: str, overrides: list[str]) -> tuple[float, float]:
    from hydrocli.judge import metrics

    cfg = load_config(CONFIGS / preset, overrides)
    res = simulate(cfg)
    m, v = metrics.judge(res.as_dict(), cfg, res.status, res.reason)
    assert v.verdict == "stable", v.reason
    return m["rms_error_pct"][0], m.get("force_rms_error_pct", (np.nan,))[0]


@pytest.mark.parametrize("preset, short, lpd_at_least, obs_at_most", [
    # measured: 67.5 % (LPD + median) against 58.0 % (observer)
    ("rig_ch4_pressure_tracking.yaml", ["duration=4", "metrics.settle_time=2"], 63.0, 62.0),
    # force error against F_est, measured: 15.5 % against 12.3 %
    ("rig_ch6_force_tracking_1hz.yaml", ["duration=8", "metrics.settle_time=3"], 14.5, 14.0),
])
def test_observer_beats_the_lpd_in_the_loop(preset, short, lpd_at_least, obs_at_most):
    """Same gains, same sensors, same seed: only controller.velocity changes.  The observer's
    velocity goes through the LPD's roll-off (output_cutoff null: velocity.cutoff), so the loop
    keeps the LPD's bandwidth and gains the observer's lower noise and lag; a_hat gets a lower
    one (acceleration_cutoff 20 rad/s)."""
    lpd, lpd_f = _errors(preset, short)
    obs, obs_f = _errors(preset, short + ["controller.velocity.estimator=observer", "controller.velocity.median=false"])
    assert obs < lpd, (obs, lpd)
    assert lpd > lpd_at_least and obs < obs_at_most, (obs, lpd)
    if preset.startswith("rig_ch6"):
        # and against the true force F (sim only), measured: 23.3 % against 21.8 %
        assert obs_f < lpd_f, (obs_f, lpd_f)


def test_observer_roll_off_defaults_to_the_lpd_corner():
    cfg = load_config(CONFIGS / "rig_ch6_force_tracking_observer.yaml", ["controller.velocity.cutoff=90"])
    ctl = REGISTRY[cfg.controller.type](cfg.controller, cfg.plant.parameters(), cfg.T, cfg.reference.quantity)
    assert ctl.observer.cfg.output_cutoff == 90.0 and ctl.observer.cfg.output_order == 1
    assert ctl.observer.cfg.acceleration_cutoff == 20.0
    off = load_config(CONFIGS / "rig_ch6_force_tracking_observer.yaml", ["controller.velocity.observer.output_cutoff=0"])
    ctl = REGISTRY[off.controller.type](off.controller, off.plant.parameters(), off.T, off.reference.quantity)
    assert ctl.observer.flags[OF.kal_out] == 0
    with pytest.raises(ConfigError, match="output_order"):
        load_config(CONFIGS / "rig_ch6_force_tracking_observer.yaml", ["controller.velocity.observer.output_order=4"])


def _synthetic(n: int = 400) -> np.ndarray:
    """A 12-bit-like sine motion of the piston with a pressure that drives it, as y rows."""
    t = np.arange(n) * T
    x1 = 0.06 + 0.005 * np.sin(2 * np.pi * 3 * t) + 2e-5 * np.sin(2 * np.pi * 170 * t)
    pl = 3.0e6 + 2.0e5 * np.sin(2 * np.pi * 3 * t + 0.3) + 3e4 * np.sin(2 * np.pi * 140 * t)
    return np.column_stack([x1, pl, np.zeros(n), np.full(n, np.nan)])


def _run(cfg: ObserverConfig, y: np.ndarray) -> np.ndarray:
    ob = Observer(cfg, T)
    log = np.zeros((1, 3))
    ob.init(y[0])
    return np.array([ob.step(row, log, 0).copy() for row in y])


MODEL = (24.0, 16010.0, 3.2673e-4, 0.0)


def test_observer_roll_off_is_a_butterworth_on_its_velocity():
    from scipy.signal import butter, lfilter

    y = _synthetic()
    raw = _run(ObserverConfig(velocity="observer", median=False, model=MODEL), y)[:, 1]
    for cutoff, order in ((70.0, 1), (100.0, 3)):
        z = _run(ObserverConfig(velocity="observer", median=False, model=MODEL, output_cutoff=cutoff,
                                output_order=order), y)
        b, a = butter(order, 2.0 * cutoff / (2.0 * np.pi) * T)
        np.testing.assert_allclose(z[:, 1], lfilter(b, a, raw), rtol=1e-9, atol=1e-12)
        # a_hat is still the LPD of the velocity the controller gets
        from hydrocli.model.estimators import lpd_filter

        np.testing.assert_allclose(z[:, 4], lpd_filter(z[:, 1], 70.0, T, np.zeros(2))[0], rtol=1e-9, atol=1e-9)


def test_observer_force_input_and_acceleration_roll_off_options():
    from hydrocli.model.estimators import butter_coefficients, iir_filter, lpd_filter

    y = _synthetic()
    base = dict(velocity="observer", median=False, model=MODEL, pressure_filter=True)
    meas = _run(ObserverConfig(**base), y)
    filt = _run(ObserverConfig(**base, force_input="filtered"), y)
    assert np.max(np.abs(filt[:, 1] - meas[:, 1])) > 1e-4  # a different input, a different estimate
    # the filtered input is the controller's x3_hat: feeding that sequence as "measured" is the same filter
    b, a = butter_coefficients(3, 10.0, 1.0 / T)
    y_f = y.copy()
    y_f[:, 1] = iir_filter(y[:, 1], b, a)[0]
    np.testing.assert_allclose(filt[:, 1], _run(ObserverConfig(**{**base, "pressure_filter": False}), y_f)[:, 1],
                               rtol=1e-9, atol=1e-12)
    # acceleration_cutoff: a_hat is the LPD of the raw observer velocity through a 1st-order
    # Butterworth at that corner; the velocity the law gets is untouched
    both = dict(velocity="observer", median=False, model=MODEL, output_cutoff=70.0)
    v70 = _run(ObserverConfig(**both), y)
    raw = _run(ObserverConfig(velocity="observer", median=False, model=MODEL), y)[:, 1]
    acc = _run(ObserverConfig(**both, acceleration_cutoff=20.0), y)
    np.testing.assert_array_equal(acc[:, 1], v70[:, 1])
    b1, a1 = butter_coefficients(1, 20.0 / (2.0 * np.pi), 1.0 / T)
    v20 = iir_filter(raw, b1, a1, np.zeros(2))[0]
    np.testing.assert_allclose(acc[:, 4], lpd_filter(v20, 70.0, T, np.zeros(2))[0], rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(acc[:, 4] - v70[:, 4])) > 1e-3
