"""The thesis's headline results (issue 10, MODEL.md §6-§7): every preset's verdict is what its
header says, and the behaviour the thesis reports comes back (pinned as ranges, not digits:
the stick-slip is chaotic)."""

from __future__ import annotations

import re
from functools import lru_cache

import numpy as np
import pytest
from conftest import CONFIGS, SHIPPED_CONFIGS

from hydrocli.judge import metrics
from hydrocli.config import load_config
from hydrocli.run.runner import simulate
from hydrocli.judge.verdict import VERDICTS


@lru_cache(maxsize=None)
def _run(name: str, *overrides: str):
    """(cfg, signals, metrics, verdict) of a shipped preset, run once per session."""
    cfg = load_config(CONFIGS / f"{name}.yaml", list(overrides))
    res = simulate(cfg)
    d = res.as_dict()
    m, v = metrics.judge(d, cfg, res.status, res.reason)
    return cfg, d, m, v


def _header_verdict(path) -> str:
    m = re.search(r"^# hydroservo verdict: ([a-z_]+)", path.read_text(), re.M)
    assert m, f"{path.name}: the header must say '# hydroservo verdict: <class>'"
    return m.group(1)


@pytest.mark.slow
@pytest.mark.parametrize("path", [pytest.param(p, marks=pytest.mark.realtime) if p.stem.endswith("_daq") else p
                                  for p in SHIPPED_CONFIGS], ids=lambda p: p.stem)
def test_every_preset_runs_as_shipped_with_the_verdict_its_header_says(path):
    want = _header_verdict(path)
    assert want in VERDICTS
    cfg, d, m, v = _run(path.stem)
    assert d["t"].size == cfg.n_ticks
    if cfg.backend.type == "daq":
        # a rig run is paced by the wall clock: on a loaded machine its late ticks change the
        # run, so it must complete with its timing logged, and the header's verdict is its sim
        # twin's (the same config on the deterministic sim backend)
        assert d["tick_lateness"].size == cfg.n_ticks and "tick_lateness_p99" in m
        cfg, d, m, v = _run(path.stem, "backend=sim")
    assert v.verdict == want, v.reason
    assert m["stable"][0] == (1.0 if want == "stable" else 0.0)


def test_thesis_presets_replace_the_old_ones():
    names = {p.stem for p in SHIPPED_CONFIGS}
    assert {"sim_ch4_pressure_tracking", "sim_ch4_k4_2000", "sim_ch4_k3_2000", "sim_ch6_force_tracking_1hz",
            "sim_ch6_force_tracking_2hz", "rig_ch4_pressure_tracking", "rig_ch6_force_tracking_1hz",
            "rig_ch6_force_tracking_2hz", "rig_ch6_force_tracking_prephase",
            "rig_ch6_force_tracking_observer"} <= names
    assert not any(n.startswith(("ch4_", "ch6_")) for n in names)
    for n in names:
        cfg = load_config(CONFIGS / f"{n}.yaml")
        if n.startswith("sim_ch"):
            assert cfg.controller.timing == "continuous" and cfg.plant.initial == "operating_point"
            assert cfg.backend.type == "sim" and not cfg.sensors.enabled
        if n.startswith("rig_"):
            assert cfg.controller.timing == "sampled" and cfg.sensors.enabled
            # the rig family runs on the sim backend; its *_daq twin runs the same config on a rig
            assert cfg.backend.type == ("daq" if n.endswith("_daq") else "sim")


# ---------------------------------------------------------------- ch. 4 in simulation


def test_sim_ch4_tracks_with_lag_and_the_model_mismatch_error():
    # MODEL.md §7: about 59 % (gain 0.74, lag 11 deg) with thesis alpha/beta
    cfg, d, m, v = _run("sim_ch4_pressure_tracking")
    assert v.verdict == "stable"
    assert 40.0 < m["rms_error_pct"][0] < 80.0
    assert 0.6 < m["gain_ratio"][0] < 0.9
    assert 5.0 < m["phase_lag"][0] < 20.0


def test_sim_ch4_with_the_exact_model_is_far_better():
    # MODEL.md §7: about 14 % with the exact model
    cfg, d, m, v = _run("sim_ch4_pressure_tracking", "controller.model=exact")
    assert v.verdict == "stable"
    assert m["rms_error_pct"][0] < 25.0
    assert abs(m["gain_ratio"][0] - 1.0) < 0.1


@pytest.mark.parametrize("name", ["sim_ch4_k3_2000", "sim_ch4_k4_2000"])
def test_sim_ch4_gain_variations_limit_cycle_as_the_thesis_reports(name):
    cfg, d, m, v = _run(name)
    assert v.verdict == "limit_cycle"
    assert m["rms_error_pct"][0] > 200.0
    assert 50.0 < m["oscillation_frequency"][0] < 150.0  # the merged valve/hydraulic mode
    assert m["oscillation_band_fraction"][0] > 0.8


# ---------------------------------------------------------------- ch. 6 in simulation


def test_sim_ch6_1hz_thesis_model_gamma_hat_absorbs_the_mismatch():
    cfg, d, m, v = _run("sim_ch6_force_tracking_1hz")
    assert v.verdict == "stable"
    assert 10.0 < m["rms_error_pct"][0] < 35.0           # against F_est: about 22 %
    assert 0.65 < m["gamma_hat_ratio"][0] < 0.85         # settles near 0.75-0.8 gamma
    assert 4.0 < m["gamma_hat_p2p_pct"][0] < 15.0        # ripple about 10 %
    # both force errors are scored: F = A*PL - Ff differs from F_est by the -28.2 N offset
    assert "force_rms_error_pct" in m
    off = np.mean((d["force"] - d["force_estimate"])[metrics.window(d, cfg)])
    assert off == pytest.approx(-cfg.plant.parameters().F_offset, abs=5.0)


def test_sim_ch6_1hz_exact_model_tracks_within_a_few_percent():
    cfg, d, m, v = _run("sim_ch6_force_tracking_1hz", "controller.model=exact")
    assert v.verdict == "stable"
    assert m["rms_error_pct"][0] < 10.0                  # a few percent (LPD velocity: about 6 %)
    assert abs(m["gamma_hat_ratio"][0] - 1.0) < 0.03     # within 2 % of gamma
    assert m["gamma_hat_p2p_pct"][0] < 3.0               # ripple near 1 %


def test_sim_ch6_pressure_feedback_is_not_stable():
    # MODEL.md §5: force_feedback: pressure limit-cycles at the thesis gains even in continuous time
    cfg, d, m, v = _run("sim_ch6_force_tracking_1hz", "duration=8", "controller.force_feedback=pressure")
    assert v.verdict != "stable"


# ---------------------------------------------------------------- ch. 6 on the rig (sampled, sensors)


def test_rig_ch6_1hz_is_stable_from_sensors_without_the_stroke_limit():
    cfg, d, m, v = _run("rig_ch6_force_tracking_1hz")
    assert v.verdict == "stable"
    assert np.abs(d["position_true"]).max() < 0.9 * cfg.plant.parameters().x_max
    assert m["rms_error_pct"][0] < 30.0


def test_rig_ch6_2hz_overshoots_with_near_perfect_valve_tracking():
    # thesis rig: about 33 % force overshoot; MODEL.md §7: 40-60 % with the LPD
    cfg, d, m, v = _run("rig_ch6_force_tracking_2hz")
    assert v.verdict == "stable"
    assert 20.0 < m["overshoot_pct"][0] < 90.0
    assert m["valve_rms_error_pct"][0] < 5.0


# ---------------------------------------------------------------- the verdict


def test_the_457_percent_limit_cycle_is_a_limit_cycle():
    # MODEL.md §7: ch. 4 sampled, true velocity, no pressure filter: about 457 % RMS, 23 % saturated
    cfg, d, m, v = _run("rig_ch4_pressure_tracking", "sensors.enabled=false", "controller.velocity.estimator=true",
                        "controller.velocity.median=false",
                        "controller.pressure_filter.enabled=false", "plant.initial=equilibrium")
    assert m["rms_error_pct"][0] > 300.0
    assert 0.1 < m["saturated_fraction"][0] < 0.5
    assert v.verdict == "limit_cycle"
    assert "Hz" in v.reason and "saturated" in v.reason


def test_a_bang_bang_position_loop_is_saturated():
    cfg, d, m, v = _run("ch2_closed_loop_sine", "controller.gains.Kp=1e5")
    assert v.verdict == "saturated"
    assert m["saturated_fraction"][0] > 0.9
    assert "for 99" in v.reason or "for 98" in v.reason


@pytest.mark.parametrize("reason, want", [
    ("diverged: the plant state became non-finite at t = 0.0100 s", "diverged"),
    ("controller returned a non-finite command at t = 0.2000 s", "diverged"),
    ("safety: position 0.0251 m above 0.025 m (backend.safety.position) at t = 1.0000 s", "diverged"),
    ("overrun: tick 12 started 3.1 ms late (threshold 2.0 ms) at t = 0.0120 s", "failed"),
    ("ZeroDivisionError: float division by zero at t = 0.4500 s", "failed"),
    ("RuntimeError: the solver diverged at t = 0.3000 s", "failed"),  # (a message naming it is no divergence)
])
def test_a_failed_run_is_diverged_only_when_its_loop_diverged(reason, want):
    from hydrocli.judge import verdict
    from hydrocli.sweep.manifest import verdict_class

    cfg = load_config(CONFIGS / "reduced_open_loop.yaml")
    t = np.arange(100) * 1e-3
    signals = {"t": t, "command": np.zeros_like(t), "phase": np.zeros_like(t)}
    v = verdict.judge(signals, np.ones(t.size, bool), cfg, "failed", reason)
    assert v.verdict == want and not v.stable and v.reason == f"the run failed: {reason}"
    # a stored run without a verdict attribute (its metrics failed) is classed by the same rule
    assert verdict_class({"status": "failed", "reason": reason}) == want


def test_a_diverged_run_is_diverged_never_stable():
    # a 1 mg piston: the explicit RK4 at 0.1 ms goes unstable and the state blows up
    cfg, d, m, v = _run("reduced_open_loop", "duration=0.5", "metrics.settle_time=0", "plant.params.m=1e-6")
    assert v.verdict == "diverged"
    assert v.reason.startswith("the run failed: diverged")
    assert m["stable"][0] == 0.0
