"""``hydroservo analyze`` on every shipped closed-loop preset, both timings, with its estimators,
filters and rate limiter: an operating point, continuous-time modes and the sampled spectral
radius (hydrocli.analysis.linearize, stability)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import CONFIGS, SHIPPED_CONFIGS
from hydrocli.analysis import linearize, stability
from hydrocli.cli import app
from hydrocli.config import load_config

CLOSED_LOOP = [p for p in SHIPPED_CONFIGS if "type: open_loop" not in p.read_text()]


def test_the_closed_loop_presets_are_all_there():
    names = {p.stem for p in CLOSED_LOOP}
    assert {"rig_ch4_pressure_tracking", "sim_ch4_pressure_tracking", "rig_ch6_force_tracking_observer",
            "sim_ch6_force_tracking_1hz", "rig_ch6_force_tracking_1hz_daq", "ch2_closed_loop_sine",
            "ident_excite_sine", "ident_excite_chirp"} <= names
    assert len(CLOSED_LOOP) == 18


def _tier(preset):
    """The force-tracking presets find their operating point by relaxing the loop, some 20 000
    ticks of the controller stepped in Python (about 1 s each): they run in the full suite; the
    fast tier keeps the others, and the CLI test below linearises a force preset in it too."""
    force = load_config(preset).reference.quantity == "force"
    return pytest.param(preset, marks=pytest.mark.slow) if force else preset


@pytest.mark.parametrize("preset", [_tier(p) for p in CLOSED_LOOP], ids=lambda p: p.stem)
def test_analyze_finds_the_operating_point_of_every_closed_loop_preset(preset):
    cfg = load_config(preset)
    p = stability.analyze(cfg)
    assert np.isfinite(p.spectral_radius) and 0.9 < p.spectral_radius < 1.5
    assert p.T == pytest.approx(1.0 / cfg.rate)
    assert p.modes and all(np.isfinite(wn) for wn, _, _ in p.modes)
    assert abs(p.operating_point["x2"]) < 1e-9                 # at rest
    notes = " ".join(p.notes)
    ctl = cfg.controller
    if getattr(ctl, "timing", "sampled") == "continuous":
        assert "controller.timing: continuous -> sampled" in notes
    if getattr(getattr(ctl, "velocity", None), "median", False):
        assert "controller.velocity.median: true -> false" in notes
    if cfg.plant.model == "detailed":
        assert "rate limiter as the identity" in notes
    if cfg.reference.quantity == "force":
        P = cfg.plant.parameters()
        # F_est = k*(x1 - x_s) at rest, near the reference (gamma_hat on its bound leaves an offset)
        assert p.operating_point["x1"] == pytest.approx(P.x_s + cfg.reference.offset / P.k, rel=0.01)


def test_pressure_presets_with_filter_and_continuous_timing_give_the_known_numbers():
    # MODEL.md §7: the pair near 842 rad/s, damping about 0.02, sampled 1 kHz unstable (1.06)
    p = stability.analyze(load_config(CONFIGS / "sim_ch4_pressure_tracking.yaml"))
    wn, zeta, _ = max(p.modes, key=lambda m: m[0] if m[1] < 0.5 else 0.0)
    assert 830 < wn < 860 and 0.01 < zeta < 0.04
    assert 1.03 < p.spectral_radius < 1.08
    # the rig's loop with the Butterworth and the LPD, at the same operating point
    q = stability.analyze(load_config(CONFIGS / "rig_ch4_pressure_tracking.yaml"))
    assert q.operating_point["PL"] == pytest.approx(p.operating_point["PL"], rel=1e-6)
    assert 0.99 < q.spectral_radius < 1.0 and q.stable


def test_analyze_of_a_continuous_timing_preset_says_what_its_own_modes_say():
    """sim_ch4 runs stable in continuous timing; its law sampled at 1 kHz is not: the verdict line
    says both, and a sampled preset's line is as before."""
    res = CliRunner().invoke(app, ["analyze", "sim_ch4_pressure_tracking", "--strict"])
    assert res.exit_code == 0, res.output  # (--strict: the config's own verdict)
    assert " x2 = 0 mm/s," in res.output.splitlines()[0]  # (at rest: not 1.2e-11 mm/s of the fixed point's precision)
    line = next(ln for ln in res.output.splitlines() if ln.startswith("continuous-timing loop"))
    assert line.startswith("continuous-timing loop (this config's controller): -> stable (every mode above in")
    assert line.endswith("sampled at 1000 Hz: spectral radius 1.0546 -> UNSTABLE")
    doc = json.loads(CliRunner().invoke(app, ["analyze", "sim_ch4_pressure_tracking", "--json"]).stdout)
    assert (doc["timing"], doc["config_stable"], doc["stable"]) == ("continuous", True, False)
    res = CliRunner().invoke(app, ["analyze", "rig_ch4_pressure_tracking"])
    line = next(ln for ln in res.output.splitlines() if ln.startswith("sampled loop at"))
    assert line.endswith("-> stable")
    doc = json.loads(CliRunner().invoke(app, ["analyze", "rig_ch4_pressure_tracking", "--json"]).stdout)
    assert (doc["timing"], doc["config_stable"], doc["stable"]) == ("sampled", True, True)


def test_the_settings_analyze_replaces_are_shown_in_yaml_and_display_units():
    """A parameter left to its set shows the set's value, in its unit; booleans as YAML writes them."""
    notes = stability.analyze(load_config(CONFIGS / "sim_ch4_pressure_tracking.yaml")).notes
    assert "plant.params.Fs_pos: 225 N -> 0 N (friction -> its viscous part" in " ".join(notes)
    assert "plant.params.rate_limit: 800 V/s -> 1e+12 V/s" in " ".join(notes)
    assert not any("None" in n or "True" in n or "'continuous'" in n for n in notes), notes


def test_the_daq_preset_is_linearised_on_its_model_and_the_cli_exits_0():
    res = CliRunner().invoke(app, ["analyze", str(CONFIGS / "rig_ch6_force_tracking_1hz_daq.yaml"), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert any("backend: daq -> sim" in n for n in doc["linearised_with"])
    assert doc["spectral_radius"] > 0 and doc["continuous_modes"]
    assert any("gamma_hat on its projection bound gamma_min" in n for n in doc["linearised_with"])


@pytest.mark.slow  # the search steps the loop in Python until it gives up (about 1.4 s)
def test_no_operating_point_names_the_state_that_runs_away():
    # a spring-less piston under a constant valve command: the flow moves it for ever
    cfg = load_config(CONFIGS / "reduced_open_loop.yaml", ["plant.params.k=0", "reference.kind=constant",
                                                          "reference.offset=0.5"])
    with pytest.raises(linearize.AnalysisError, match=r"no operating point found .*: x1 runs away \(\+"):
        stability.analyze(cfg)
