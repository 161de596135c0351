"""The verdict judges the plant, not only the tracked estimate (hydrocli.judge.verdict, rule 4),
and force runs report the load-force error F_ref - F_load (MODEL.md §5).

Every case is a real run of 4 s (metrics from t = 2 s) except the synthetic ones."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CONFIGS
from hydrocli import api
from hydrocli.config import load_config
from hydrocli.judge import metrics, tracking_metrics, verdict

SHORT = ["duration=4", "metrics.settle_time=2"]
OBSERVER_K5000 = ["controller.gains.k3=5000", "controller.gains.k4=3000", "controller.model=exact"]


def _run(preset: str, overrides: list[str], runs_dir):
    return api.run(CONFIGS / preset, SHORT + overrides, runs_dir=runs_dir)


def test_observer_loop_at_k3_5000_is_a_limit_cycle_of_the_plant_though_f_est_tracks(runs_dir):
    # the case the tracked-error verdict called stable: F_est error 12 %, PL swinging at 83 Hz
    r = _run("rig_ch6_force_tracking_observer.yaml", OBSERVER_K5000, runs_dir)
    m = r.metrics
    assert r.attrs["verdict"] == "limit_cycle"
    reason = str(r.attrs["verdict_reason"])
    assert reason.startswith("the plant oscillates while the tracked error looks fine: load_pressure_true")
    assert m["rms_error_pct"][0] < 20.0                     # what the old verdict looked at
    assert m["oscillation_amplitude_pct"][0] < 25.0         # the tracked error's peak: below the threshold
    assert 75.0 < m["plant_oscillation_frequency"][0] < 90.0
    assert m["plant_oscillation_amplitude_pct"][0] > 20.0   # % of Ps (measured 42 %)
    assert m["plant_oscillation_band_fraction"][0] > 0.9
    assert m["force_rms_error_pct"][0] > 300.0              # A*PL - Ff swings with PL


# (preset, overrides, expected verdict): each controller family, both timings where it has them
CASES = {
    "position_p sampled, Kp = 3000 V/m": ("ch2_closed_loop_sine.yaml", ["controller.gains.Kp=3000"], "limit_cycle"),
    "position_p sampled, command limit 0.02 V": ("ch2_closed_loop_sine.yaml", ["command_limit=0.02"], "saturated"),
    "backstepping sampled, true velocity, no filter": ("sim_ch4_pressure_tracking.yaml", ["controller.timing=sampled"],
                                                       "limit_cycle"),
    "backstepping sampled, command limit 0.05 V": ("rig_ch4_pressure_tracking.yaml", ["command_limit=0.05"],
                                                   "saturated"),
    "backstepping continuous, k3 = 2000": ("sim_ch4_k3_2000.yaml", [], "limit_cycle"),
    "backstepping continuous, command limit 0.05 V": ("sim_ch4_pressure_tracking.yaml", ["command_limit=0.05"],
                                                      "saturated"),
    "adaptive sampled, observer, k3 = 5000": ("rig_ch6_force_tracking_observer.yaml", OBSERVER_K5000, "limit_cycle"),
    "adaptive sampled, command limit 0.05 V": ("rig_ch6_force_tracking_1hz.yaml", ["command_limit=0.05"], "saturated"),
    "adaptive continuous, k3 = 5000": ("sim_ch6_force_tracking_1hz.yaml",
                                       ["controller.gains.k3=5000", "controller.gains.k4=3000"], "limit_cycle"),
    "adaptive continuous, command limit 0.05 V": ("sim_ch6_force_tracking_1hz.yaml", ["command_limit=0.05"],
                                                  "saturated"),
    "open loop, a massless piston": ("reduced_open_loop.yaml", ["plant.params.m=1e-6"], "diverged"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_unstable_loops_of_every_family_and_timing_are_not_stable(case, runs_dir):
    preset, overrides, expected = CASES[case]
    r = _run(preset, overrides, runs_dir)
    assert r.attrs["verdict"] == expected, r.attrs["verdict_reason"]
    assert r.metrics["stable"][0] == 0.0


def _synthetic(tone_pa: float, seed: int = 0):
    """A pressure loop whose tracked pressure is perfect while the true pressure carries a tone
    of ``tone_pa`` at 83 Hz on a broadband noise floor of 0.2 bar."""
    cfg = load_config(CONFIGS / "rig_ch4_pressure_tracking.yaml", ["duration=4", "metrics.settle_time=0"])
    t = np.arange(4000) * 1e-3
    r = 30e5 + 8e5 * np.sin(2 * np.pi * t)
    rng = np.random.default_rng(seed)
    true = r + tone_pa * np.sin(2 * np.pi * 83.0 * t) + 0.2e5 * rng.standard_normal(t.size)
    sig = {"t": t, "reference": r, "pressure_desired": r, "load_pressure": r.copy(), "load_pressure_true": true,
           "position": 0.06 + 0 * t, "position_true": 0.06 + 0 * t, "valve_position": 1e-5 * np.cos(2 * np.pi * t),
           "valve_position_true": 1e-5 * np.cos(2 * np.pi * t), "command": 0.5 * np.cos(2 * np.pi * t)}
    return sig, cfg


@pytest.mark.parametrize("tone, expected", [(0.0, "stable"), (1.0e5, "stable"), (3.0e5, "limit_cycle"),
                                            (8.0e5, "limit_cycle")])
def test_a_tone_in_the_true_pressure_is_judged_on_its_share_of_ps(tone, expected):
    # Ps = 103.4 bar: 1 bar is 1 % (stable), 3 bar a 2.9 % tone far above the noise, 8 bar 7.7 %
    sig, cfg = _synthetic(tone)
    out, v = metrics.judge(sig, cfg)
    assert v.verdict == expected, v.reason
    assert out["plant_oscillation_amplitude_pct"][0] == pytest.approx(100 * tone / cfg.plant.parameters().Ps,
                                                                       abs=0.3)
    if expected == "limit_cycle":
        assert "load_pressure_true oscillates at 83.0 Hz" in v.reason


@pytest.mark.parametrize("with_drive", [False, True])
def test_the_verdicts_spectra_in_one_transform_are_those_made_one_by_one(with_drive, monkeypatch):
    # a tone in the true pressure: the peaks found, from one FFT over the stacked series, are
    # the per-series transforms' to the last bit (and with a drive: its spectrum taken from the batch)
    sig, cfg = _synthetic(3.0e5)
    mask = metrics.as_index(metrics.window(sig, cfg))
    t = sig["t"][mask]
    err, _ = verdict.tracking_error(sig, cfg)
    series = [err[mask]] + [ps.values[mask] for ps in verdict.plant_signals(sig, cfg)]
    drive = sig["reference"][mask] if with_drive else None
    calls = []
    real = np.fft.rfft
    monkeypatch.setattr(np.fft, "rfft", lambda a, *args, **kw: calls.append(np.shape(a)) or real(a, *args, **kw))
    batched = verdict.oscillations(t, series, cfg, drive)
    assert calls == [(len(series) + with_drive, t.size)]  # (one transform of every series at once)
    calls.clear()
    monkeypatch.setattr(verdict, "_BATCH_FFT", 0)
    one_by_one = verdict.oscillations(t, series, cfg, drive)
    assert calls == [(t.size,)] * (len(series) + with_drive)
    assert batched == one_by_one
    assert batched[2][0] == pytest.approx(83.0, abs=0.2)  # (load_pressure_true's tone)


def test_a_channel_at_its_rail_is_a_limit_with_its_span_in_units():
    sig, cfg = _synthetic(0.0)
    lo, hi = cfg.sensors.channels()["valve_position"].span
    sig["valve_position"] = np.where(sig["t"] < 2.0, hi, sig["valve_position"])  # (half the window on the rail)
    out, v = metrics.judge(sig, cfg)
    assert v.verdict == "hit_limit", v.reason
    assert (f"valve_position channel at its converter's rail for 50.0 % of the ticks (span {lo:.4g} m to {hi:.4g} m; "
            "set sensors.valve_position.offset to centre it)") in v.reason, v.reason


def test_a_rig_run_is_judged_on_its_measured_channels():
    sig, cfg = _synthetic(0.0)
    for name in ("load_pressure_true", "position_true", "valve_position_true"):  # the rig has no truth
        sig.pop(name)
    t = sig["t"]
    # the measured spool oscillating at 83 Hz with 12 % of its stroke while the pressure tracks
    sig["valve_position"] = sig["valve_position"] + 0.12 * 1.27e-4 * np.sin(2 * np.pi * 83.0 * t)
    assert [p.name for p in verdict.plant_signals(sig, cfg)] == ["position", "load_pressure", "valve_position"]
    out, v = metrics.judge(sig, cfg)
    assert v.verdict == "limit_cycle" and "valve_position oscillates at 83.0 Hz" in v.reason, v.reason
    assert out["plant_oscillation_amplitude_pct"][0] == pytest.approx(12.0, abs=0.2)


def test_load_force_error_is_against_the_true_spring_force(runs_dir):
    r = _run("rig_ch6_force_tracking_1hz.yaml", [], runs_dir)
    cfg = load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml", SHORT)
    s = r.signals
    P = cfg.plant.parameters()
    mask = metrics.window(s, cfg)
    e = (s["reference"] - P.k * (s["position_true"] - P.x_s))[mask]
    m = r.metrics
    assert m["load_force_rms_error"] == (pytest.approx(float(np.sqrt(np.mean(e * e)))), "N")
    assert m["load_force_rms_error_pct"][0] == pytest.approx(100 * m["load_force_rms_error"][0] / 131.0)
    assert m["load_force_max_error"][0] == pytest.approx(float(np.max(np.abs(e))))
    assert 5.0 < m["load_force_rms_error_pct"][0] < 60.0    # MODEL.md §5: about 21 % over 10 s
    assert m["rms_error_pct"][0] > 0 and m["force_rms_error_pct"][0] > 0  # the other force metrics stay


def test_load_force_is_absent_without_true_position_or_load_cell():
    cfg = load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml", SHORT)
    t = np.arange(3000) * 1e-3
    sig = {"t": t, "reference": 1013 + 131 * np.sin(2 * np.pi * t), "position": 0.063 + 0 * t,
           "force_estimate": 1013 + 131 * np.sin(2 * np.pi * t), "load_pressure": 31e5 + 0 * t,
           "valve_position": 0 * t, "command": 0 * t}
    mask = metrics.window(sig, cfg)
    assert tracking_metrics.load_force(sig, cfg) is None
    assert "load_force_rms_error_pct" not in tracking_metrics.tracking(sig, mask, cfg)
    sig["load_force"] = sig["reference"] + 13.1      # a load cell reading 10 % of the amplitude high
    out = tracking_metrics.tracking(sig, mask, cfg)
    assert out["load_force_rms_error_pct"][0] == pytest.approx(10.0)


def test_directional_ripple_is_each_estimates_own(runs_dir):
    r = _run("rig_ch6_force_tracking_1hz.yaml", [], runs_dir)
    m = r.metrics
    own = max(m["gamma_hat_upper_p2p_pct"][0], m["gamma_hat_lower_p2p_pct"][0])
    assert m["gamma_hat_p2p_pct"][0] == own
    up, lo = m["gamma_hat_upper_final"][0], m["gamma_hat_lower_final"][0]
    assert m["gamma_hat_direction_gap_pct"][0] == pytest.approx(200 * abs(up - lo) / (up + lo))
