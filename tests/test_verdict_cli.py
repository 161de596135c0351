"""The verdict in the run file and on the command line: ``run --strict``, ``verdict`` and
``verdict_reason`` attributes, the evidence metrics, ``params`` listing the sets."""

from __future__ import annotations

import json

from conftest import CONFIGS
from test_cli import cli  # noqa: F401  (the CliRunner fixture)

from hydrocli.storage import load_signals


def test_strict_exits_3_for_a_limit_cycle_and_stores_the_verdict(cli, runs_dir):
    r = cli("run", "--strict", CONFIGS / "sim_ch4_k3_2000.yaml", "duration=4", "--runs-dir", runs_dir, "--json")
    assert r.exit_code == 3, r.output
    out = json.loads(r.stdout)
    assert out["status"] == "complete" and out["verdict"] == "limit_cycle"
    assert "Hz" in out["verdict_reason"]
    assert out["metrics"]["stable"]["value"] == 0.0
    assert out["metrics"]["oscillation_frequency"]["units"] == "Hz"
    _, _, attrs = load_signals(out["path"])
    assert (attrs["verdict"], attrs["verdict_reason"]) == ("limit_cycle", out["verdict_reason"])
    # without --strict the same run exits 0, with the verdict on stdout and a warning
    r = cli("run", CONFIGS / "sim_ch4_k3_2000.yaml", "duration=4", "--runs-dir", runs_dir)
    assert r.exit_code == 0
    assert "verdict limit_cycle:" in r.stdout


def test_strict_exits_0_for_a_stable_run(cli, runs_dir):
    r = cli("run", "--strict", CONFIGS / "reduced_backstepping.yaml", "duration=3", "--runs-dir", runs_dir, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["verdict"] == "stable" and out["metrics"]["stable"]["value"] == 1.0
    _, _, attrs = load_signals(out["path"])
    assert attrs["verdict"] == "stable" and attrs["verdict_reason"].startswith("no limit reached")


def test_a_numerically_zero_oscillation_is_not_cited(cli, runs_dir):
    """Open loop, the tracking error is the command, an exact sine: its residual after the
    fitted harmonics is rounding error (about 1e-18 V), which the reason must not quote."""
    r = cli("run", CONFIGS / "ch2_open_loop_sine.yaml", "duration=2", "metrics.settle_time=0.5", "--runs-dir",
            runs_dir, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["verdict"] == "stable"
    assert out["metrics"]["oscillation_amplitude"]["value"] < 1e-12   # the evidence stays as computed
    (clause,) = [c for c in out["verdict_reason"].split(";") if "error oscillation" in c]
    assert "numerically zero" in clause and "amplitude" not in clause  # (the plant's own peak may follow)


def test_a_failed_run_is_diverged_and_exits_1_even_under_strict(cli, runs_dir):
    r = cli("run", "--strict", CONFIGS / "reduced_open_loop.yaml", "duration=0.5", "metrics.settle_time=0",
            "plant.params.m=1e-6", "--runs-dir", runs_dir, "--json")
    assert r.exit_code == 1
    out = json.loads(r.stdout)
    assert out["status"] == "failed" and out["verdict"] == "diverged"
    _, _, attrs = load_signals(out["path"])
    assert attrs["verdict"] == "diverged" and attrs["verdict_reason"].startswith("the run failed:")


def test_force_runs_store_both_force_errors_and_observer_gains(cli, runs_dir):
    r = cli("run", CONFIGS / "rig_ch6_force_tracking_observer.yaml", "duration=3", "metrics.settle_time=1",
            "--runs-dir", runs_dir, "--json")
    assert r.exit_code == 0, r.output
    m = json.loads(r.stdout)["metrics"]
    assert m["rms_error_pct"]["units"] == "%" and m["force_rms_error_pct"]["units"] == "%"
    assert m["observer_gain_position"]["units"] == "1" and 0 < m["observer_gain_position"]["value"] < 1
    assert m["observer_gain_velocity"]["units"] == "1/s" and m["observer_gain_velocity"]["value"] > 0
    assert m["observer_gain_force"]["units"] == "N/m"
    assert m["observer_pole_max"]["value"] < 1.0
    # the preset's roll-off defaults to the LPD's corner (velocity.cutoff: 70 rad/s)
    assert m["observer_output_cutoff"] == {"value": 70.0, "units": "rad/s"}
    assert m["observer_acceleration_cutoff"] == {"value": 20.0, "units": "rad/s"}
    sig, units, _ = load_signals(json.loads(r.stdout)["path"])
    assert units["force_estimate"] == "N" and units["force"] == "N"


def test_params_command_lists_the_sets(cli):
    out = cli("params", "thesis_ch4_sim").stdout
    assert "Fk_pos     200" in out and "thesis_ch6_sim" in out
    assert cli("params", "nope").exit_code == 2


def test_an_open_loop_driven_by_a_table_is_judged_on_what_the_table_does_not_drive(tmp_path):
    """A table reference: the frequencies it drives (and the first harmonics of its strongest)
    are left out of the peak search, as a periodic reference's harmonics are fitted out.  The
    ch2 open loop driven by a table of its own 1-Hz sine is stable (it was a limit cycle of the
    valve at 1 Hz: the forced response); an oscillation at a frequency the table does not drive
    is still found."""
    import numpy as np

    from hydrocli import api
    from hydrocli.config import load_config
    from hydrocli.judge import verdict

    t = np.arange(0.0, 10.0, 1e-3)
    (tmp_path / "ref.csv").write_text("time,value\n" + "\n".join(f"{x:.3f},{np.sin(2 * np.pi * x):.9f}" for x in t))
    table = ["reference.kind=table", f"reference.file={tmp_path / 'ref.csv'}"]
    cfg = load_config(CONFIGS / "ch2_open_loop_sine.yaml", table)
    run = api.run(CONFIGS / "ch2_open_loop_sine.yaml", table, runs_dir=tmp_path / "runs")
    assert run.attrs["verdict"] == "stable", run.attrs["verdict_reason"]
    drive = np.sin(2 * np.pi * t)
    series = [drive + 0.5 * np.sin(2 * np.pi * 37.0 * t), 0.3 * np.sin(2 * np.pi * 3.0 * t)]
    (f1, a1, _), (f3, a3, _) = verdict.oscillations(t, series, cfg, drive)
    assert abs(f1 - 37.0) < 0.2 and abs(a1 - 0.5) < 0.02  # not the driven 1 Hz
    assert a3 < 1e-3  # the third harmonic of the drive is left out too
    (g1, b1, _), _ = verdict.oscillations(t, series, cfg)  # without the drive: the 1 Hz dominates
    assert abs(g1 - 1.0) < 0.2 and b1 > 0.9
