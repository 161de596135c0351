"""substeps: fixed N (the default, unchanged bit for bit) and auto (hydrocli.model.plants.adaptive)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIGS, SHIPPED_CONFIGS
from hydrocli.config import ConfigError, load_config
from hydrocli.run.runner import simulate

#: every shipped sim-backend preset at duration=1 (the daq preset runs on a rig), pinned as
#: numbers, not bits: per signal its mean, its RMS and its count of NaN (tests/pinned_signals.json,
#: made by ``python tests/test_substeps.py --pin``).  A pin made on one machine is checked on
#: another only to a tolerance (CPU features, libm and LAPACK change the last bits, and a closed
#: loop carries them on); the bit-level checks compare two results made here: a rerun below, and
#: the interpreted and compiled executors in tests/test_tick.py.
PINNED_FILE = Path(__file__).with_name("pinned_signals.json")
PINNED: dict[str, dict] = json.loads(PINNED_FILE.read_text()) if PINNED_FILE.exists() else {}
#: mean and RMS of every signal within this fraction of the pinned RMS.  Measured: a change of
#: the last bit of one plant parameter moves them by at most 2e-8 of it (sim_ch4_k3_2000's
#: lyapunov_e4_term; most presets 1e-15), a 1e-5 change of the stiffness by about 1e-5.
RTOL = 1e-6


def _stats(res) -> dict:
    """{"rows": rows, "signals": {name: [mean, rms, NaN count]}}; mean and RMS over the finite samples."""
    out = {}
    for i, name in enumerate(res.names):
        x = res.data[:, i]
        ok = ~np.isnan(x)
        xs = x[ok]
        mean, rms = (float(np.mean(xs)), float(np.sqrt(np.mean(xs * xs)))) if xs.size else (0.0, 0.0)
        out[name] = [mean, rms, int(x.size - xs.size)]
    return {"rows": int(res.data.shape[0]), "signals": out}


def _off_pin(res, pinned: dict, rtol: float = RTOL) -> list[str]:
    """What in res is not the pinned numbers (to rtol of each signal's pinned RMS); [] if nothing."""
    got = _stats(res)
    if got["rows"] != pinned["rows"] or sorted(got["signals"]) != sorted(pinned["signals"]):
        return [f"rows {got['rows']} vs {pinned['rows']}, signals {sorted(got['signals'])} vs "
                f"{sorted(pinned['signals'])}"]
    off = []
    for name, (mean, rms, nans) in pinned["signals"].items():
        g_mean, g_rms, g_nans = got["signals"][name]
        tol = rtol * rms
        if g_nans != nans or abs(g_mean - mean) > tol or abs(g_rms - rms) > tol:
            off.append(f"{name}: mean {g_mean!r} vs {mean!r}, rms {g_rms!r} vs {rms!r}, NaN {g_nans} vs {nans}")
    return off


def _preset(preset: str, *overrides: str):
    cfg = load_config(CONFIGS / f"{preset}.yaml", ["duration=1", *overrides])
    assert isinstance(cfg.substeps, int)
    return simulate(cfg)


def test_every_shipped_preset_is_pinned():
    assert sorted(PINNED) == sorted(p.stem for p in SHIPPED_CONFIGS if not p.stem.endswith("_daq"))


@pytest.mark.parametrize("preset", sorted(PINNED))
def test_fixed_substeps_leave_every_stored_signal_unchanged(preset):
    """Fixed N stays the default and computes what was pinned, every signal of every preset (to
    RTOL), and a rerun here gives the same bits."""
    res = _preset(preset)
    assert res.status == "complete"
    assert "substeps_used" not in res.names
    assert _off_pin(res, PINNED[preset]) == []
    assert np.array_equal(_preset(preset).data, res.data, equal_nan=True)


@pytest.mark.parametrize("preset", ["ch2_open_loop_sine", "sim_ch6_force_tracking_1hz"])
def test_a_small_change_is_outside_the_pin(preset):
    """The tolerance still sees a change: stiffness k 1e-5 larger moves some signals by more than RTOL."""
    from hydrocli.model.params import PlantParams

    k = PlantParams().k
    assert _off_pin(_preset(preset), PINNED[preset]) == []
    off = _off_pin(_preset(preset, f"plant.params.k={k * (1 + 1e-5)!r}"), PINNED[preset])
    assert len(off) >= 3, off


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


@pytest.mark.slow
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


@pytest.mark.slow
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


def _pin() -> None:
    """Write tests/pinned_signals.json from this machine's runs (after a deliberate change)."""
    doc = {p: _stats(_preset(p)) for p in sorted(c.stem for c in SHIPPED_CONFIGS if not c.stem.endswith("_daq"))}
    lines = ["{"]
    for i, (preset, st) in enumerate(doc.items()):
        lines.append(f' "{preset}": {{"rows": {st["rows"]}, "signals": {{')
        sig = sorted(st["signals"].items())
        lines += [f'  "{n}": {json.dumps(v)}' + ("," if j < len(sig) - 1 else "") for j, (n, v) in enumerate(sig)]
        lines.append(" }}" + ("," if i < len(doc) - 1 else ""))
    PINNED_FILE.write_text("\n".join(lines + ["}"]) + "\n")  # (one signal a line)


if __name__ == "__main__" and sys.argv[1:] == ["--pin"]:
    _pin()
