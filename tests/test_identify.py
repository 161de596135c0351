"""``identify`` from measured channels only: bounded estimates, parameters the data do not
determine reported as such, and a parameter file the config validator always accepts."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import CONFIGS, REDUCED_OPEN_LOOP
from hydrocli.analysis import identify as ident
from hydrocli.analysis.runs import load_run
from hydrocli.cli import app
from hydrocli.config import load_config
from hydrocli.run import runner

#: a plant 30 % away from thesis_rig (mass up, spring down, friction levels apart, offset up)
PLANT_30 = ["plant.params.m=31.2", "plant.params.k=11207", "plant.params.Fk_pos=288", "plant.params.Fk_neg=176",
            "plant.params.F_offset=-36.7"]


def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _validates(pfile, tmp_path):
    cfg_file = tmp_path / "fitted.yaml"
    cfg_file.write_text("name: fitted\nduration: 0.2\nplant:\n  params: {file: %s}\n"
                        "reference: {kind: sine, quantity: pressure, offset: 3.0e6, amplitude: 1.0e5}\n"
                        "controller:\n  type: backstepping\n  model: {file: %s}\n" % (pfile.name, pfile.name))
    return load_config(cfg_file)


#: the three test plants of configs/plants (m, k, friction, Cv and Ch up to 30 % from thesis_rig)
TEST_PLANTS = {n: [f"plant.params={{file: {CONFIGS / 'plants' / n}.yaml}}"] for n in ("plant_a", "plant_b", "plant_c")}


@pytest.mark.parametrize("plant", [[], PLANT_30, TEST_PLANTS["plant_a"], TEST_PLANTS["plant_c"]],
                         ids=["thesis_rig", "30 % away", "plant_a", "plant_c"])
def test_sensors_on_open_loop_run_gives_a_file_that_validates(plant, tmp_path):
    root = tmp_path / "runs"
    out = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml", ["sensors.enabled=true"] + plant), root)
    res = cli("identify", out.run_id, "--runs-dir", root, "--out", tmp_path, "--json")
    assert res.exit_code == 0, res.output
    j = json.loads(res.stdout)
    est = j["estimates"]
    assert any("measured position" in n for n in j["notes"])     # the default: no true velocity
    doc = yaml.safe_load((tmp_path / "params.yaml").read_text())
    P = _validates(tmp_path / "params.yaml", tmp_path).plant.parameters()
    written = doc["plant"]["params"]
    # the sliding data of a 1 Hz sine pin the kinetic friction levels: within 10 %, inside their interval
    for name in ("Fk_pos", "Fk_neg"):
        assert est[name]["reliable"], est[name]
        assert written[name] == pytest.approx(est[name]["run_value"], rel=0.10), name
        assert abs(est[name]["value"] - est[name]["run_value"]) <= est[name]["ci95"]
    assert P.Fk_pos == written["Fk_pos"]
    # the offset (-28 N against +-10 N of breakaway scatter) rests on k*x1 at the starts: with k
    # not determined (one frequency) it is not determined either, and never written
    e = est["F_offset"]
    assert not e["reliable"] and "do not determine" in e["why"] and "F_offset" not in written
    # one frequency, 0.053 m/s and a 12-bit position: m, k, f_v and v_str are reported as not
    # determined, never written (the old default wrote f_v = -1698 N s/m)
    assert "f_v" not in written and "v_str" not in written and "m" not in written
    assert not est["m"]["reliable"] and "correlated" in est["m"]["why"]
    # the integrated flow equation needs no derivative: alpha, gamma within 10 % (measured: 1-2 %)
    model = doc["controller"]["model"]
    for name in ("alpha", "beta", "gamma"):
        e = est[name]
        assert e["reliable"] and model[name] == pytest.approx(e["run_value"], rel=0.10), (name, e)
        assert abs(e["value"] - e["run_value"]) <= e["ci95"] + 0.02 * e["run_value"]
    assert j["excitation"]["velocity_max"] < 0.06 and j["excitation"]["mechanics_condition"] > 1


def test_an_open_loop_run_without_rests_leaves_the_friction_levels_undetermined(tmp_path):
    # plant_b's stiff spring: the 1 V sine's reversals rest about 25 ms, less than the 50 ms the
    # breakaway needs, so F_offset and the kinetic levels are not separable: reported as such,
    # not written; the hydraulics need no rest (within 10 %) and the file validates
    root = tmp_path / "runs"
    out = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml",
                                     ["sensors.enabled=true"] + TEST_PLANTS["plant_b"]), root)
    r = ident.identify(load_run(out.path))
    for name in ("Fk_pos", "Fk_neg"):
        e = r.get(name)
        assert not e.reliable and "fewer than two starts" in e.why, e
    for name in ("alpha", "gamma"):
        e = r.get(name)
        assert e.reliable and e.value == pytest.approx(e.true, rel=0.10), e
    pfile = tmp_path / "params.yaml"
    pfile.write_text(yaml.safe_dump(r.parameter_file()))
    written = yaml.safe_load(pfile.read_text())["plant"]["params"]
    assert not {"Fk_pos", "Fk_neg", "F_offset", "m", "k"} & set(written)
    _validates(pfile, tmp_path)


def test_true_velocity_is_refused_on_a_run_without_one(tmp_path):
    root = tmp_path / "runs"
    out = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml", ["duration=3", "metrics.settle_time=0"]),
                         root)
    run = load_run(out.path)
    run.names = [n for n in run.names if n != "velocity_true"]
    with pytest.raises(ident.IdentifyError, match="no true velocity"):
        ident.identify_mechanics(run, "true")
    res = cli("identify", out.run_id, "--runs-dir", root, "--velocity", "auto")
    assert res.exit_code == 2 and "allowed: measured, true" in res.output


def test_bounded_least_squares_keeps_a_parameter_on_its_bound_and_says_so():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((500, 2))
    y = X @ np.array([2.0, -0.5]) + 0.01 * rng.standard_normal(500)
    th, ci, res, on_bound, cond = ident.ols_hac(X, y, 2, [0.0, 0.0], [np.inf, np.inf])
    assert th[1] == 0.0 and on_bound.tolist() == [False, True] and ci[1] == 0.0
    assert th[0] == pytest.approx(2.0, abs=0.05) and 1.0 <= cond < 2.0
    th, *_ = ident.ols_hac(X, y, 2)                    # unbounded: the plain least squares
    assert th[1] == pytest.approx(-0.5, abs=0.01)


def test_an_undetermined_or_unphysical_estimate_never_reaches_the_file(tmp_path):
    r = ident.Identification([ident.Estimate("m", 24.0, 1.0, "kg"), ident.Estimate("k", 16000.0, 50.0, "N/m"),
                              ident.Estimate("f_v", -1698.0, 3.0, "N s/m"),
                              ident.Estimate("Fk_pos", 240.0, 200.0, "N")], notes=[])
    ident._judge(r.estimates, r.notes)
    assert [e.reliable for e in r.estimates] == [True, True, False, False]
    doc = r.parameter_file()
    assert doc["plant"]["params"] == {"m": 24.0, "k": 16000.0}
    pfile = tmp_path / "p.yaml"
    pfile.write_text(yaml.safe_dump(doc))
    assert _validates(pfile, tmp_path).plant.parameters().m == 24.0


def test_rig_family_run_identifies_the_hydraulics_of_a_plant_30_percent_away(tmp_path):
    # the 1 kHz rig preset (sensors, noise, closed force loop), Ch and Cv 30 % off thesis_rig
    root = tmp_path / "runs"
    over = ["duration=8", "metrics.settle_time=2", "plant.params.Ch=2.6e-14", "plant.params.Cv=3.19e-4"] + PLANT_30
    out = runner.execute(load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml", over), root)
    r = ident.identify(load_run(out.path))
    for name in ("alpha", "gamma"):
        e = r.get(name)
        assert e.reliable and e.value == pytest.approx(e.true, rel=0.10), e
    doc = r.parameter_file()
    pfile = tmp_path / "params.yaml"
    pfile.write_text(yaml.safe_dump(doc))
    _validates(pfile, tmp_path)
    for e in r.estimates:      # what is written is within its interval of the truth, or 10 %
        if e.reliable and e.true is not None and e.name != "breakaway":
            assert abs(e.value - e.true) <= max(e.ci, 0.10 * abs(e.true)), e


def test_a_stacked_run_at_rest_adds_no_rows_and_breaks_nothing(tmp_path):
    # a run whose piston never leaves the stick band has no sliding samples: stacked with a
    # run that slides, the regression is that run's alone (it used to weight by the residual
    # RMS of an empty block, NaN, and end in an SVD error)
    root = tmp_path / "runs"
    moving = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml",
                                         ["sensors.enabled=true", "duration=3", "metrics.settle_time=0"]), root)
    still = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml",
                                       ["sensors.enabled=true", "duration=1", "metrics.settle_time=0",
                                        "reference.amplitude=0"]), root)
    rest = load_run(still.path)
    assert not ident._mechanics_block(rest, "measured", None, None)["slide"].any()
    one = ident.identify_mechanics(load_run(moving.path))
    both = ident.identify_mechanics([load_run(moving.path), rest])
    for name in ("m", "k"):
        assert both.get(name).value == pytest.approx(one.get(name).value, rel=1e-12), name


def test_a_run_of_the_reduced_model_is_refused_in_one_line_and_nothing_is_written(tmp_path):
    """identify fits the detailed model's friction and flow; a reduced-model run (eq. 2.3, viscous
    damping b) gave alpha, beta, gamma 3.4 times off, marked determined, and a file its own
    config refused (f_str on the reduced model)."""
    from typer.testing import CliRunner

    from hydrocli import api
    from hydrocli.cli import app

    run = api.run(REDUCED_OPEN_LOOP, ["duration=1"], runs_dir=tmp_path / "runs")
    res = CliRunner().invoke(app, ["identify", run.run_id, "--runs-dir", str(tmp_path / "runs")])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.output
    assert "is of the reduced model (eq. 2.3" in res.stderr and "plant.model=detailed" in res.stderr
    assert sorted(p.name for p in run.path.parent.iterdir()) == ["run.h5"]


def test_a_second_identification_keeps_the_earlier_parameter_file(tmp_path):
    """identify again with another window replaces params.yaml and keeps the earlier one as
    params.1.yaml (and says so); the same identification again replaces nothing."""
    root = tmp_path / "runs"
    out = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml", ["sensors.enabled=true"]), root)
    first = cli("identify", out.run_id, "--runs-dir", root, "--out", tmp_path)
    assert first.exit_code == 0 and "kept as" not in first.output, first.output
    before = (tmp_path / "params.yaml").read_text()
    again = cli("identify", out.run_id, "--runs-dir", root, "--out", tmp_path)
    assert again.exit_code == 0 and "kept as" not in again.output and not (tmp_path / "params.1.yaml").exists()
    other = cli("identify", out.run_id, "--runs-dir", root, "--out", tmp_path, "--window", "3:10")
    assert other.exit_code == 0, other.output
    assert "(the earlier one, of another identification, kept as params.1.yaml)" in other.output
    assert (tmp_path / "params.1.yaml").read_text() == before != (tmp_path / "params.yaml").read_text()
