"""substeps: fixed N (the default, unchanged bit for bit) and auto (hydrocli.model.plants.adaptive)."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from conftest import CONFIGS, SHIPPED_CONFIGS
from hydrocli.config import ConfigError, load_config
from hydrocli.run.runner import simulate

#: sha256 (first 32 hex digits) over every signal's name and float64 bytes of simulate() on each
#: shipped sim-backend preset at duration=1, computed on main just before substeps: auto was merged
#: (commit 7e7d184: issue 10's presets and laws, the daq backend); the daq preset runs on a rig
PINNED = {
    "closed_loop_frf": "8ad4ccbc4eb3a35a92a718b625892dd9",      # issue 9's FRF presets, pinned at merge
    "valve_frf_chirp": "02e29240e48a01e07df439bea117d729",
    "ch2_closed_loop_sine": "b0bd603ad9b8864cb456f1ff9b244a46",
    "ch2_closed_loop_square": "ab8e315559b88fc7e226bd9e1cd90ccd",
    "ch2_open_loop_sine": "b9890b20884be7abf4e53babb381b226",
    "ch2_open_loop_square": "b755d8d534bcd45ab7456f49dc7b1b40",
    "reduced_adaptive": "8b66e513fc7bd06ac47e44cd4f58ed87",
    "reduced_backstepping": "fdec689d8c62eb53da169b81b3455bf8",
    "reduced_open_loop": "2c4fa5fed84963639a3815c22ae3594b",
    "rig_ch4_pressure_tracking": "420c3aea348afd823af50eec5da7e3ef",
    "rig_ch6_force_tracking_1hz": "6e699b8099603669457921622aaebf01",
    "rig_ch6_force_tracking_2hz": "440347d2c4eb7653297040cbed66c085",
    "rig_ch6_force_tracking_observer": "63a5b92e101166f67d0abda2a04479c5",  # re-pinned: observer roll-offs (issue 10)
    "rig_ch6_force_tracking_prephase": "fb2e8aad1f03dc62b2dcd1e2dad5c265",
    "sim_ch4_k3_2000": "77312b019b55899285565bb6795afe9a",
    "sim_ch4_k4_2000": "761dc8efb42247ae8aafdecb152fd58e",
    "sim_ch4_pressure_tracking": "56534010258f16a495fc0a946cb4d16c",
    "sim_ch6_force_tracking_1hz": "5433fe1ce5eb8f375817ef3bfd609788",
    "sim_ch6_force_tracking_2hz": "f72a7a7f3f714216a8be44924ac34344",
}


def _digest(res, names=None) -> str:
    h = hashlib.sha256()
    for i, n in enumerate(res.names):
        if names is None or n in names:
            h.update(n.encode())
            h.update(res.data[:, i].tobytes())
    return h.hexdigest()[:32]


def test_every_shipped_preset_is_pinned():
    assert sorted(PINNED) == sorted(p.stem for p in SHIPPED_CONFIGS if not p.stem.endswith("_daq"))


@pytest.mark.parametrize("preset", sorted(PINNED))
def test_fixed_substeps_leave_every_stored_signal_unchanged(preset):
    """Fixed N stays the default and bit for bit what main computed, every signal of every preset."""
    cfg = load_config(CONFIGS / f"{preset}.yaml", ["duration=1"])
    assert isinstance(cfg.substeps, int)
    res = simulate(cfg)
    assert res.status == "complete"
    assert "substeps_used" not in res.names
    assert _digest(res) == PINNED[preset]


# ---------------------------------------------------------------- substeps: auto

OPEN_LOOP = CONFIGS / "ch2_open_loop_sine.yaml"


def _sim(path, *overrides):
    return simulate(load_config(path, list(overrides)))


def _rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


@pytest.fixture(scope="module")
def open_loop_runs():
    """ch2 open loop, the whole 10 s: the fine reference (N = 400), the default fixed N = 10 and auto."""
    return {name: _sim(OPEN_LOOP, *ov) for name, ov in
            (("ref", ["substeps=400"]), ("fixed10", []), ("auto", ["substeps=auto"]))}


def test_auto_is_as_accurate_as_fixed_10_for_a_third_of_the_substeps(open_loop_runs):
    """Against N = 400 on the ch2 open loop, auto (3 base substeps, refined where friction or the
    valve switch branch) is at least as accurate in position and pressure as fixed N = 10 and
    computes fewer than 4 RK4 steps per period on average (fixed: 10).  (The sampled force, whose
    error sits in the few periods where the piston sticks, is not: see the README's Speed.)"""
    ref, f10, auto = open_loop_runs["ref"], open_loop_runs["fixed10"], open_loop_runs["auto"]
    for name in ("position_true", "load_pressure_true"):
        e_auto, e_10 = _rms(auto.signal(name), ref.signal(name)), _rms(f10.signal(name), ref.signal(name))
        assert e_auto <= e_10, (name, e_auto, e_10)
    used = auto.signal("substeps_used")
    assert 3.0 < used.mean() < 4.0
    assert used.min() == 3  # smooth periods: the base substeps only
    assert used.max() > 20  # a stick/slip period is refined


def test_auto_refines_exactly_where_the_friction_branch_changes(open_loop_runs):
    auto = open_loop_runs["auto"]
    v = auto.signal("velocity_true")
    used = auto.signal("substeps_used")
    refined = used > 3
    assert 0.002 < refined.mean() < 0.2  # a small fraction of the periods
    # every period that went from slip to stuck (x2 = 0 after it) was refined
    stuck_next = (v[1:] == 0.0) & (v[:-1] != 0.0)
    assert stuck_next.any() and refined[:-1][stuck_next].all()


def test_auto_logs_substeps_used_and_its_mean_in_the_run(cli_run_auto):
    import h5py

    with h5py.File(cli_run_auto["path"], "r") as f:
        d = f["signals/substeps_used"]
        assert d.attrs["origin"] == "sim" and d.attrs["units"] == "1"
        used = d[...]
        assert f.attrs["config"].count("substeps: auto") == 1
    assert used.shape == (200,) and np.all(used >= 3) and np.all(used == np.round(used))
    m = cli_run_auto["metrics"]["substeps_mean"]
    assert m["units"] == "1" and m["value"] == pytest.approx(used.mean(), rel=1e-12)


@pytest.fixture
def cli_run_auto(tmp_path):
    import json

    from typer.testing import CliRunner

    from hydrocli.cli import app

    result = CliRunner().invoke(app, ["run", str(OPEN_LOOP), "substeps=auto", "duration=0.2",
                                      "--runs-dir", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_auto_without_room_to_refine_is_fixed_base_bit_for_bit():
    """max = base leaves no finer grid, and the reduced plant has no input ramp: auto is then
    fixed N = base, bit for bit (auto calls the same integrator)."""
    path = CONFIGS / "reduced_open_loop.yaml"
    fixed = _sim(path, "duration=1", "substeps=4")
    auto = _sim(path, "duration=1", "substeps=auto", "substeps_auto.base=4", "substeps_auto.max=4")
    assert np.all(auto.signal("substeps_used") == 4)
    for i, name in enumerate(fixed.names):
        assert np.array_equal(fixed.data[:, i], auto.signal(name)), name


def test_auto_is_deterministic_and_tighter_tol_is_more_accurate():
    path = CONFIGS / "rig_ch6_force_tracking_1hz.yaml"
    a = _sim(path, "duration=0.5", "substeps=auto")
    b = _sim(path, "duration=0.5", "substeps=auto")
    assert np.array_equal(a.data, b.data, equal_nan=True)
    ref = _sim(path, "duration=0.5", "substeps=400")
    loose = _sim(path, "duration=0.5", "substeps=auto", "substeps_auto.tol=1e-3")
    e = {n: _rms(r.signal("load_pressure_true"), ref.signal("load_pressure_true")) for n, r in
         (("tight", a), ("loose", loose))}
    assert e["tight"] < e["loose"]
    assert a.signal("substeps_used").mean() > loose.signal("substeps_used").mean()


@pytest.mark.parametrize("overrides, text", [
    (["substeps=0"], "substeps: must be >= 1"),
    (["substeps=fast"], "substeps: expected an integer or auto, got 'fast' (allowed: 1..10000, auto)"),
    (["substeps_auto.tol=1e-3"], "substeps_auto: has no effect with a fixed number of substeps"),
    (["substeps=auto", "substeps_auto.tol=0"], "substeps_auto.tol: must be > 0"),
    (["substeps=auto", "substeps_auto.base=8", "substeps_auto.max=4"], "substeps_auto.max: must be >= base (8)"),
    (["substeps=auto", "substeps_auto.atol=1"], "substeps_auto.atol: unknown key 'atol'"),
])
def test_bad_substeps_settings_are_one_line_errors(overrides, text):
    with pytest.raises(ConfigError, match=None) as exc:
        load_config(OPEN_LOOP, overrides)
    assert text in str(exc.value), str(exc.value)


def test_fixed_substeps_resolve_to_the_same_config_as_before_auto_existed():
    cfg = load_config(OPEN_LOOP)
    assert "substeps_auto" not in cfg.resolved_yaml()
    auto = load_config(OPEN_LOOP, ["substeps=auto"])
    assert "substeps_auto:\n  base: 3\n  max: 96\n  tol: 1.0e-06" in auto.resolved_yaml()
    from hydrocli.config import from_yaml_text

    assert from_yaml_text(auto.resolved_yaml()) == auto
    assert from_yaml_text(cfg.resolved_yaml()) == cfg
