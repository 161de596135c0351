"""Excitation designed for identification (hydrocli.analysis.excitation) and identification from
several runs at once: the designed runs stay inside the config's limits, and the stacked
identification recovers the plant from measured channels only."""

from __future__ import annotations

import json

import pytest
import yaml
from typer.testing import CliRunner

from conftest import CONFIGS
from hydrocli.analysis import excitation
from hydrocli.analysis import identify as ident
from hydrocli.analysis.runs import load_run
from hydrocli.cli import app
from hydrocli.config import load_config, validate_dict
from hydrocli.run import runner


def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_design_gives_runs_that_validate_inside_the_config_limits():
    cfg = load_config(CONFIGS / "rig_ch6_force_tracking_1hz_daq.yaml")
    runs = excitation.design(cfg)
    assert [r.name for r in runs] == ["sine", "chirp"]
    L = excitation.limits(cfg)
    lo, hi = cfg.backend.safety.position
    assert lo < L.position[0] < L.centre - L.a_sine and L.centre + L.a_sine < L.position[1] < hi
    for name, doc in runs:
        c = validate_dict(doc)
        assert c.backend.type == "daq" and c.controller.type == "position_p"
        assert c.reference.quantity == "position"
        # the largest command the loop may ask for the whole swing stays within the limit
        assert c.controller.gains.Kp * 2 * L.a_sine <= excitation.COMMAND_SHARE * 9.95 + 1e-6


def test_the_shipped_presets_are_the_design_of_the_rig_preset():
    L = excitation.limits(load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml"))
    sine = load_config(CONFIGS / "ident_excite_sine.yaml")
    chirp = load_config(CONFIGS / "ident_excite_chirp.yaml")
    assert sine.reference.offset == pytest.approx(L.centre, rel=1e-3)
    assert sine.reference.amplitude == pytest.approx(L.a_sine, rel=1e-3)
    assert chirp.reference.amplitude == pytest.approx(L.a_chirp, rel=1e-3)
    assert chirp.reference.frequency_end == pytest.approx(L.f_end, rel=1e-3)
    assert sine.controller.gains.Kp == pytest.approx(L.Kp, rel=1e-3) == chirp.controller.gains.Kp


@pytest.mark.slow
def test_identify_takes_several_runs_and_reports_a_dict(tmp_path):
    root = tmp_path / "runs"
    ids = [runner.execute(load_config(CONFIGS / f"ident_excite_{n}.yaml"), root).run_id for n in ("sine", "chirp")]
    res = cli("identify", *ids, "--runs-dir", root, "--out", tmp_path, "--json")
    assert res.exit_code == 0, res.output
    j = json.loads(res.stdout)
    assert j["runs"] == ids
    d = j["identified"]
    for name in ("m", "k", "Fk_pos", "Fk_neg", "alpha", "beta", "gamma"):
        e = d[name]
        assert set(e) == {"value", "low", "high", "unit", "reliable"}
        assert e["low"] <= e["value"] <= e["high"]
    doc = yaml.safe_load((tmp_path / "params.yaml").read_text())
    assert doc["source_run"] == ids
    r = ident.identify([load_run(p) for p in sorted(root.glob("*/run.h5"))])
    assert r.to_dict()["k"]["value"] == pytest.approx(d["k"]["value"])
    for name in ("k", "Fk_pos", "Fk_neg", "alpha", "gamma"):
        e = r.get(name)
        assert e.value == pytest.approx(e.true, rel=0.10), e


def test_a_saturated_valve_ends_with_a_clear_message(tmp_path):
    root = tmp_path / "runs"
    # the command far beyond the amplifier's range: the spool sits at its stroke throughout
    out = runner.execute(load_config(CONFIGS / "ch2_open_loop_square.yaml",
                                     ["reference.amplitude=40", "duration=2", "metrics.settle_time=0"]), root)
    with pytest.raises(ident.IdentifyError, match="valve is at its stroke limit in .* of the samples"):
        ident.identify(load_run(out.path))
    res = cli("identify", out.run_id, "--runs-dir", root)
    assert res.exit_code == 2 and "valve is at its stroke limit" in res.output


PLANTS = CONFIGS / "plants"


@pytest.mark.slow  # six 8-12 s runs at 1 kHz with sensors (about 1 s a plant)
@pytest.mark.parametrize("plant", ["plant_a", "plant_b", "plant_c"])
def test_the_designed_runs_identify_a_plant_the_design_does_not_know(plant, tmp_path):
    """The rig family (the 1 kHz rig preset: 12-bit noisy sensors, measured channels only): the
    runs designed from the nominal config, run on a plant up to 30 % away from it (as a rig
    would be), identify its m, k, kinetic friction, alpha and gamma within 10 % and write a
    file that a config reads.  F_offset (-28 N) rests on the breakaway forces, fitted to the
    start the pressure sees (the force ramps at 10-80 N/ms there): within 10 % (measured
    0.1-0.9 N, 0.4-3.2 %), inside its interval, and written exactly when it is determined."""
    root = tmp_path / "runs"
    truth = yaml.safe_load((PLANTS / f"{plant}.yaml").read_text())["plant"]["params"]
    runs = []
    for _, doc in excitation.design(load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml")):
        doc["plant"]["params"] = {**doc["plant"].get("params", {}), **truth}
        runs.append(load_run(runner.execute(validate_dict(doc, check_files=False), root).path))
    r = ident.identify(runs)
    P = runs[0].params
    assert P.m == truth["m"] and P.Cv == truth["Cv"]            # the runs' truth is the plant's
    for name in ("m", "k", "Fk_pos", "Fk_neg", "alpha", "gamma"):
        e = r.get(name)
        assert e.reliable and e.value == pytest.approx(e.true, rel=0.10), e
    assert r.get("k").value == pytest.approx(P.k, rel=0.01)     # the load force's scale (docs/commission.md)
    e = r.get("F_offset")
    assert abs(e.value - P.F_offset) <= 0.10 * abs(P.F_offset) and e.contains_truth(), e
    doc = r.parameter_file()
    pfile = tmp_path / "params.yaml"
    pfile.write_text(yaml.safe_dump(doc))
    cfg = load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml",
                      [f"plant.params={{file: {pfile}}}", f"controller.model={{file: {pfile}}}"])
    Q = cfg.plant.parameters()
    assert Q.k == doc["plant"]["params"]["k"] and cfg.controller.model.gamma == doc["controller"]["model"]["gamma"]
    assert ("F_offset" in doc["plant"]["params"]) == e.reliable


def test_noise_free_designed_runs_find_the_short_rests_of_a_stiff_plant(tmp_path):
    """plant_b without sensor noise: its slow sine rests only 27-32 ms at the reversals.  Each
    start's fit needs the flow velocity's Gaussian radius and 12 samples at rest, so every
    reversal counts (F_offset within 10 %, inside its interval); with one start upward the
    offset would come from the late reading of the position instead (25 N off)."""
    root = tmp_path / "runs"
    truth = yaml.safe_load((PLANTS / "plant_b.yaml").read_text())["plant"]["params"]
    runs = []
    for _, doc in excitation.design(load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml", ["sensors.enabled=false"])):
        doc["plant"]["params"] = {**doc["plant"].get("params", {}), **truth}
        runs.append(load_run(runner.execute(validate_dict(doc, check_files=False), root).path))
    r = ident.identify(runs)
    assert any("flow equation" in n and n.startswith("breakaway:") for n in r.notes), r.notes
    e = r.get("F_offset")
    assert abs(e.value - e.true) <= 0.10 * abs(e.true) and e.contains_truth(), e
