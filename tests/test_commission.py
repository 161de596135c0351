"""hydroservo commission, stage by stage on small inputs (simulation: no rig process, no wall clock).

The end to end commissioning on the virtual rig, in wall-clock time, is
tests/test_commission_rig.py (slow)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import CONFIGS
from hydrocli.analysis.linearize import linearise, operating_point
from hydrocli.analysis.stability import with_overrides
from hydrocli.cli import app
from hydrocli.commission import configs, report, search
from hydrocli.commission.search import K3, K4, MEDIAN, MODEL_M, OBJECTIVE, Cell, Grid
from hydrocli.commission.timing import OnTickTimes, on_tick_times
from hydrocli.config import load_config
from hydrocli.run.runner import simulate

PLANT_A = CONFIGS / "plants" / "plant_a.yaml"
TRACKING = CONFIGS / "rig_ch6_force_tracking_1hz.yaml"


def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def plant_a():
    """The tracking config on plant_a, and the parameter file a perfect identification would give."""
    cfg = load_config(TRACKING, [f"plant.params={{file: {PLANT_A}}}"])
    P = cfg.plant.parameters()
    pfile = {"plant": {"params": {"m": P.m, "k": P.k, "Fk_pos": P.Fk_pos, "Fk_neg": P.Fk_neg}},
             "controller": {"model": {"alpha": P.alpha, "beta": P.beta, "gamma": P.gamma, "m": P.m, "k": P.k}}}
    return cfg, pfile


# ---------------------------------------------------------------- configs


def test_the_commissioned_config_carries_the_identified_model_and_the_settings(plant_a):
    cfg, pfile = plant_a
    nominal = load_config(CONFIGS / "rig_ch6_force_tracking_1hz_daq.yaml")  # (a rig: the plant section is its model)
    settings = search.settings_of({search.OPTION: "observer", K3: 4000.0, K4: 1500.0}, 31.2)
    doc = configs.commissioned(nominal, pfile, settings, "x_commissioned")
    c = configs.validated(doc, "<test>")
    P, Q = c.plant.parameters(), cfg.plant.parameters()
    # the plant section is the identified plant: its alpha, beta, gamma through Ch, Ctp, Cv
    for name in ("alpha", "beta", "gamma", "m", "k"):
        assert getattr(P, name) == pytest.approx(getattr(Q, name), rel=1e-12), name
    m = c.controller.model
    assert (m.alpha, m.gamma, m.m, m.k) == pytest.approx((Q.alpha, Q.gamma, Q.m, Q.k))
    assert (c.controller.gains.k3, c.controller.gains.k4) == (4000.0, 1500.0)
    assert c.controller.velocity.estimator == "observer" and c.controller.velocity.median is False
    assert c.duration == configs.PROOF_DURATION
    twin = configs.validated(configs.model_twin(doc), "<twin>")
    assert twin.backend.type == "sim" and twin.sensors.enabled
    assert twin.plant.parameters().alpha == pytest.approx(Q.alpha)
    # a dry run (backend sim): the plant section stays the config's own, the simulated rig the
    # proof runs on; the map's twin is on the identified plant all the same
    sim = load_config(TRACKING)  # (the thesis plant, commissioned with plant_a's identification)
    dry = configs.validated(configs.commissioned(sim, pfile, settings, "dry"), "<dry>")
    assert dry.plant.parameters() == sim.plant.parameters() and dry.controller.model.alpha == pytest.approx(Q.alpha)
    twin = configs.validated(configs.model_twin(configs.commissioned(sim, pfile, settings, "t", identified=True)), "t")
    assert twin.plant.parameters().k == pytest.approx(Q.k) and twin.plant.parameters().k != sim.plant.parameters().k


def test_a_config_that_is_no_force_tracking_proves_the_tracking_preset():
    cfg = load_config(CONFIGS / "ch2_open_loop_sine.yaml")
    assert not configs.is_force_tracking(cfg)
    doc = configs.tracking_doc(cfg)
    preset = load_config(configs.TRACKING_PRESET)
    assert doc["reference"] == preset.resolved()["reference"]
    assert doc["controller"]["type"] == "adaptive_backstepping"
    assert doc["backend"] == cfg.resolved()["backend"]


# ---------------------------------------------------------------- the grid and its options


def test_options_map_to_settings_and_back():
    g = Grid(k3=(1000.0, 2000.0), k4=(500.0,), estimators=("lpd", "observer", "load"))
    cells = g.cells()
    assert len(cells) == 6
    for c in cells:
        s = search.settings_of(c, 24.0)
        assert search.option_of(s) == c[search.OPTION]
        assert s[MODEL_M] == (search.LOAD_MASS if c[search.OPTION] == "load" else 24.0)
        assert s[MEDIAN] == (c[search.OPTION] != "observer")
    assert [search.uses_mass(o) for o in ("lpd", "observer", "load")] == [True, True, False]


def test_the_load_option_tracks_the_load_force():
    """With m negligible in F_est = k*(x1 - x_s) + m*a_hat, F_est is the load-cell force from the
    measured position: the law tracks the load force itself (sim, plant_a's own model)."""
    cfg = load_config(TRACKING, [f"plant.params={{file: {PLANT_A}}}", "controller.model=exact"])
    doc = configs.apply_settings(cfg.resolved(), {"controller.model": configs.identified_controller_model(
        {}, cfg), "duration": 6.0, "metrics.settle_time": 3.0})
    doc = configs.apply_settings(doc, search.settings_of({search.OPTION: "load", K3: 5000.0, K4: 1000.0}, 0.0))
    c = configs.validated(doc, "<load>")
    res = simulate(c)
    P = c.plant.parameters()
    w = res.signal("t") >= 3.0
    fl = P.k * (res.signal("position_true") - P.x_s)
    assert np.sqrt(np.mean((res.signal("force_estimate") - fl)[w] ** 2)) < 0.03 * 131.0


# ---------------------------------------------------------------- map and margin


@pytest.fixture(scope="module")
def twin(plant_a):
    cfg, pfile = plant_a
    doc = configs.commissioned(cfg, pfile, search.settings_of({search.OPTION: "lpd", K3: 3000.0, K4: 1000.0},
                                                                31.2), "twin")
    return configs.validated(configs.model_twin(doc), "<twin>")


@pytest.mark.slow
def test_linear_map_finds_the_valve_gain_boundary(twin):
    cells = search.linear_map(twin, Grid(k3=(3000.0,), k4=(1000.0, 20000.0), estimators=("load",)))
    assert [c.predicted for c in cells] == ["stable", "unstable"]
    assert cells[0].spectral_radius < 1.0 < cells[1].spectral_radius
    # each cell from its neighbour's operating point gives what the relaxed loop gives
    c = cells[1]
    lin = linearise(with_overrides(twin, c.settings), s_guess=operating_point(with_overrides(twin, c.settings)))
    assert lin.spectral_radius == pytest.approx(c.spectral_radius, rel=1e-6)


@pytest.mark.slow
def test_margin_holds_at_moderate_gains_and_not_at_the_edge(twin):
    ok = search.margin(twin, search.settings_of({search.OPTION: "load", K3: 3000.0, K4: 1000.0}, 31.2))
    assert len(ok) == 2 * len(search.PERTURBED) + 2
    assert search.passes(ok), [c.as_dict() for c in ok]
    # k4 = 12000 is stable, but not at twice that
    edge = search.margin(twin, search.settings_of({search.OPTION: "load", K3: 3000.0, K4: 12000.0}, 31.2))
    bad = [c.what for c in edge if c.result == "unstable"]
    assert "k4 x2" in bad and not search.passes(edge)


def _cell(option, k3, k4, predicted="stable", verdict="stable", err=10.0):
    s = search.settings_of({search.OPTION: option, K3: k3, K4: k4}, 24.0)
    return Cell(s, 0.99, predicted, verdict, {"load_force_rms_error_pct": err, "rms_error_pct": err / 2})


def test_candidates_are_stable_in_both_least_error_first():
    cells = [_cell("lpd", 1000, 1000, err=20.0), _cell("lpd", 2000, 1000, err=5.0, verdict="limit_cycle"),
             _cell("load", 3000, 1000, err=8.0), _cell("observer", 3000, 1000, predicted="unstable", err=1.0),
             _cell("load", 4000, 1000, err=6.0)]
    got = [(c.option, c.settings[K3]) for c in search.candidates(cells)]
    assert got == [("load", 4000.0), ("load", 3000.0), ("lpd", 1000.0)]


def test_choose_without_a_stable_cell_says_so(twin):
    with pytest.raises(search.CommissionError, match="no cell of the grid is stable"):
        search.choose(twin, [_cell("lpd", 1000, 1000, verdict="diverged")])


# ---------------------------------------------------------------- timing


class FakeRun:
    def __init__(self, t, late, x):
        self.s = {"t": t, "tick_lateness": late, "position": x, "command": x.copy()}
        self.run_id = "fake"

    def read(self, name):
        return self.s[name]

    def __contains__(self, name):
        return name in self.s


def test_measured_channels_are_read_at_the_tick_times():
    t = np.arange(0.0, 1.0, 1e-3)
    late = np.zeros_like(t)
    late[300:340] = np.linspace(0.04, 0.0, 40)   # a 40 ms stall, then the ticks catch up
    read_at = t + late
    x = np.sin(2 * np.pi * 3 * read_at)           # what the rig read, when it read it
    r = on_tick_times(FakeRun(t, late, x))
    assert isinstance(r, OnTickTimes) and r.run_id == "fake" and "position" in r
    truth = np.sin(2 * np.pi * 3 * t)
    assert np.max(np.abs(x - truth)) > 0.5                     # taken at t_k, the stall shifts the sine
    assert np.max(np.abs(r.read("position") - truth)) < 0.03   # read at their times: a straight line across it
    assert np.array_equal(r.read("command"), x)   # not a measured channel: as stored
    sim = FakeRun(t, late, x)
    del sim.s["tick_lateness"]
    assert on_tick_times(sim) is sim


# ---------------------------------------------------------------- report


def test_report_and_map_figure_from_a_document(tmp_path):
    cells = [c.as_dict() for c in (_cell("lpd", 1000, 1000), _cell("load", 1000, 1000, err=4.0),
                                   _cell("load", 2000, 1000, predicted="unstable"))]
    chosen = {"option": "load", **_cell("load", 1000, 1000).settings, "predicted": {"load_force_rms_error_pct": 4.0,
                                                                                     "rms_error_pct": 2.0}}
    fig = report.map_figure(cells, chosen, "test map")
    assert len(fig.axes) == 3  # one panel per option, and the colour bar of the predicted error
    assert "predicted load-force error" in fig.axes[2].get_ylabel()
    assert fig.axes[2]._colorbar.extend == "neither"  # (the errors 2 and 4 %: within 3 times the best)
    far = [{**cells[0], OBJECTIVE: 40.0}] + cells[1:]
    assert report.map_figure(far, chosen, "t").axes[2]._colorbar.extend == "max"
    doc = {"name": "t", "config": "c.yaml", "overrides": [], "backend": "daq", "wall_s": 12.0,
           "identified": {"k": {"value": 12000.0, "low": 11800.0, "high": 12200.0, "unit": "N/m", "reliable": True}},
           "chosen": chosen, "margin": {"rule": "r", "checks": [{"check": "k3 x2", "spectral_radius": 0.99,
                                                                  "result": "stable"}]},
           "proof": {"run_id": "R", "status": "complete", "verdict": "stable", "verdict_reason": "",
                     "metrics": {"rms_error_pct": {"value": 3.0, "units": "%"}}}}
    text = report.markdown(doc, [tmp_path / "map.png"])
    assert "| k | 12000 | 11800 .. 12200 | N/m | yes |" in text
    assert "Option `load`" in text and "![map](map.png)" in text
    assert "no load-cell channel" in text and "## Proof on the rig" in text
    sim = report.markdown({**doc, "backend": "sim"}, [])
    assert "## Proof in simulation" in sim and "on the rig" not in sim and "load-cell" not in sim


# ---------------------------------------------------------------- the pipeline, in simulation


@pytest.mark.slow
def test_commission_in_simulation_end_to_end(tmp_path):
    """The six stages on a sim backend (a dry run: the proof simulates the config's own plant, the
    stand-in rig, and the map the identified one), on a small grid: every file, the JSON, the tags."""
    root = tmp_path / "runs"
    res = cli("commission", TRACKING, f"plant.params={{file: {PLANT_A}}}", "--k3", "3000,6000", "--k4", "1000",
              "--options", "load", "--workers", "1", "--name", "dry", "--json", "--runs-dir", root)
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    folder = root / "commissions" / "dry"
    assert json.loads((folder / "commission.json").read_text()) == doc
    for f in ("params.yaml", "model.yaml", "commissioned.yaml", "map.json", "report.md", "map.png",
              "proof_force.png"):
        assert (folder / f).is_file(), f
    for name in ("k", "alpha", "gamma"):
        e = doc["identified"][name]
        assert set(e) >= {"value", "low", "high", "unit"} and e["low"] <= e["value"] <= e["high"]
    assert doc["chosen"]["option"] == "load" and doc["chosen"][K3] in (3000.0, 6000.0)
    assert doc["margin"]["checks"] and doc["margin"]["param_error"] == 0.2
    assert doc["proof"]["verdict"] == "stable" and "rms_error_pct" in doc["proof"]["metrics"]
    stages = [r["stage"] for r in doc["runs"]]
    assert stages == ["excite_sine", "excite_chirp", "proof"]
    listed = cli("list", "--where", "tag.commission=dry", "--json", "--runs-dir", root)
    ids = {r["id"] for r in json.loads(listed.stdout)["runs"]}
    assert {r["run_id"] for r in doc["runs"]} <= ids
    # the sweep's stable points keep their row and a preview, not a run file (MAP_KEEP); one that is
    # not stable keeps its run file, tagged with the commissioning
    cells = doc["map"]["cells"]
    assert len(cells) == 2 and all(c["point"] and c["kept"] in ("preview", "run") for c in cells)
    assert len(ids) == 3 + sum(c["kept"] == "run" for c in cells)
    sweep = Path(doc["map"]["sweep_folder"])
    assert len(list((sweep / "previews").glob("*.npz"))) == sum(c["kept"] == "preview" for c in cells)
    again = cli("run", folder / "commissioned.yaml", "--json", "--runs-dir", root)
    assert again.exit_code == 0 and json.loads(again.stdout)["verdict"] == "stable"
    pf = yaml.safe_load((folder / "params.yaml").read_text())
    assert set(pf) >= {"plant", "controller"}


def test_a_saturated_valve_ends_with_a_clear_message_and_keeps_its_runs(tmp_path):
    root = tmp_path / "runs"
    # a valve 100 times as sensitive as the config says: the spool sits at its stroke
    res = cli("commission", TRACKING, "plant.params.K=1.27e-3", "--name", "sat", "--runs-dir", root)
    assert res.exit_code == 2
    assert "identify: the excitation runs cannot identify the plant" in res.output
    assert "valve is at its stroke limit" in res.output and "runs kept:" in res.output
    doc = json.loads((root / "commissions" / "sat" / "commission.json").read_text())
    assert doc["stage"] == "identify" and len(doc["runs"]) == 2
    listed = json.loads(cli("list", "--where", "tag.commission=sat", "--json", "--runs-dir", root).stdout)["runs"]
    assert len(listed) == 2 and {r["tags"]["commission_stage"] for r in listed} == {"excite_sine", "excite_chirp"}


def test_bad_options_are_one_line(tmp_path):
    res = cli("commission", TRACKING, "--options", "lpd,kalman", "--runs-dir", tmp_path)
    assert res.exit_code == 2 and "unknown kalman" in res.output
    res = cli("commission", TRACKING, "--k3", "1000,x", "--runs-dir", tmp_path)
    assert res.exit_code == 2
    assert not (tmp_path / "commissions").exists()


def test_a_margin_check_without_an_operating_point_is_not_checked_and_the_slowest_mode_is_timed():
    from hydrocli.commission.search import Cell, Check, Choice, passes

    checks = [Check("plant k -20 %", float("nan"), "no operating point"), Check("plant k +20 %", 0.999, "stable"),
              Check("k3 x2", 0.99, "stable")]
    doc = Choice(Cell({}, 0.98, "stable"), checks, []).margin_doc(T=1e-3)
    assert doc["checks_stable"] == 2 and doc["worst_spectral_radius"] == 0.999
    assert doc["not_checked"] == ["plant k -20 %: no operating point"]
    assert doc["slowest_time_constant_s"] == pytest.approx(1e-3 / -np.log(0.999))   # about 1 s
    assert passes(checks) and not passes(checks + [Check("k4 x2", 1.01, "unstable")])


@pytest.mark.slow
def test_a_proof_the_rig_calls_not_stable_is_kept_and_the_next_cell_is_proven(tmp_path, monkeypatch):
    """The rig has the last word: the first proof, made to read limit_cycle here, is kept and
    recorded, and the next cell that keeps the margin is proven and written as commissioned.yaml."""
    from hydrocli.commission import pipeline

    real = pipeline.Commissioning.prove
    calls = []

    def prove(self, pfile, ch):
        out, path = real(self, pfile, ch)
        calls.append(dict(ch.cell.settings))
        if len(calls) == 1:                       # the rig's verdict on the first cell
            out = dataclasses.replace(out, verdict="limit_cycle")
            self.doc["proof"]["verdict"] = "limit_cycle"
        return out, path

    monkeypatch.setattr(pipeline.Commissioning, "prove", prove)
    root = tmp_path / "runs"
    res = cli("commission", TRACKING, f"plant.params={{file: {PLANT_A}}}", "--k3", "3000,6000", "--k4", "1000",
              "--options", "load", "--workers", "1", "--name", "retry", "--json", "--runs-dir", root)
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert len(calls) == 2 and calls[0][K3] != calls[1][K3]
    assert [p["verdict"] for p in doc["proofs_not_stable"]] == ["limit_cycle"]
    assert doc["proofs_not_stable"][0]["settings"][K3] == calls[0][K3]
    assert doc["proof"]["verdict"] == "stable" and doc["chosen"][K3] == calls[1][K3]
    assert [r["stage"] for r in doc["runs"]] == ["excite_sine", "excite_chirp", "proof", "proof"]
    commissioned = yaml.safe_load((root / "commissions" / "retry" / "commissioned.yaml").read_text())
    assert commissioned["controller"]["gains"]["k3"] == calls[1][K3]
    assert "the next cell that keeps the margin was proven" in (root / "commissions" / "retry" / "report.md").read_text()


@pytest.mark.slow
def test_excitation_runs_with_late_ticks_that_identify_nothing_are_kept_and_the_plant_excited_again(
        tmp_path, monkeypatch):
    """A rig on a loaded machine: the first excitation runs (made here to have late ticks and to
    identify nothing) are kept, the plant is excited once more, and the new runs identify it."""
    from hydrocli.analysis.identify import IdentifyError
    from hydrocli.commission import pipeline

    real, calls = pipeline.identify, []

    def identify(runs):
        calls.append(len(runs))
        if len(calls) == 1:
            raise IdentifyError("made to fail")
        return real(runs)

    monkeypatch.setattr(pipeline, "identify", identify)
    monkeypatch.setattr(pipeline.Commissioning, "late_ticks", lambda self: 7)
    root = tmp_path / "runs"
    res = cli("commission", TRACKING, f"plant.params={{file: {PLANT_A}}}", "--k3", "3000", "--k4", "1000",
              "--options", "load", "--workers", "1", "--name", "late", "--json", "--runs-dir", root)
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert calls == [2, 2]
    assert [r["stage"] for r in doc["runs"]] == ["excite_sine", "excite_chirp"] * 2 + ["proof"]
    assert "7 late tick(s) and cannot identify the plant: exciting again" in res.stderr


def test_late_ticks_are_named_when_the_second_excitation_cannot_identify_either(tmp_path, monkeypatch):
    from hydrocli.analysis.identify import IdentifyError
    from hydrocli.commission import pipeline

    def identify(runs):
        raise IdentifyError("made to fail")

    monkeypatch.setattr(pipeline, "identify", identify)
    monkeypatch.setattr(pipeline.Commissioning, "late_ticks", lambda self: 7)
    root = tmp_path / "runs"
    res = cli("commission", TRACKING, f"plant.params={{file: {PLANT_A}}}", "--k3", "3000", "--k4", "1000",
              "--options", "load", "--workers", "1", "--name", "late2", "--runs-dir", root)
    assert res.exit_code == 2, res.output
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("error: commission late2: identify: the excitation runs cannot identify the plant: "
                           "made to fail; their 7 late tick(s) may be why (a loaded machine)"), last
    assert last.count("excite_") == 4   # all four runs kept and named


@pytest.mark.parametrize("name", ["../escape", "a/b", ".", "x" * 77])
def test_a_commissioning_name_that_is_no_folder_name_is_refused_before_anything_runs(tmp_path, name):
    root = tmp_path / "runs"
    res = cli("commission", TRACKING, "--name", name, "--runs-dir", root)
    assert res.exit_code == 2 and res.stderr.startswith("error: --name: got ") and res.stderr.count("\n") == 1
    assert "at most 76 characters" in res.stderr and not root.exists() and list(tmp_path.iterdir()) == []


def test_a_config_that_tracks_something_else_is_commissioned_with_the_tracking_presets_controller():
    """An open-loop config (ch2_open_loop_sine) names the rig; the experiment commissioned is
    the tracking preset's (configs.tracking_doc), so is the controller whose model is identified
    (its open-loop controller has none)."""
    cfg = load_config(CONFIGS / "ch2_open_loop_sine.yaml")
    params = {"controller": {"model": {"alpha": 1.5e10, "gamma": 2.0e10}}, "plant": {"params": {"m": 20.0}}}
    model = configs.identified_controller_model(params, cfg)
    assert (model["alpha"], model["gamma"], model["m"]) == (1.5e10, 2.0e10, 20.0)
    assert model["x_s"] == cfg.plant.parameters().x_s
    doc = configs.commissioned(cfg, params, {K3: 3000.0, K4: 1000.0}, "ol_commissioned")
    assert doc["controller"]["type"] == "adaptive_backstepping" and doc["controller"]["model"]["alpha"] == 1.5e10


def test_the_proof_figures_legends_leave_the_traces_clear(tmp_path):
    """Each panel's legend sits in headroom above its traces (a sine fills the axes)."""
    from hydrocli import api
    from hydrocli.analysis.runs import load_run
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    r = api.run(CONFIGS / "sim_ch6_force_tracking_1hz.yaml", ["duration=3"], runs_dir=tmp_path)
    fig = report.tracking_figure(load_run(r.path))
    FigureCanvasAgg(fig).draw()
    for ax in fig.axes:
        top = max(float(np.nanmax(line.get_ydata())) for line in ax.get_lines())
        box = ax.get_legend().get_window_extent().transformed(ax.transData.inverted())
        assert box.y0 > top, (ax.get_ylabel(), box.y0, top)


def test_a_commissioning_that_stopped_before_its_map_leaves_its_name_free_and_one_that_got_further_does_not(
        tmp_path):
    """A rig that did not answer stops a commissioning at its first stage: the same command with
    the rig up runs in the same folder (that one's runs are kept); a folder with a map, or no
    record of a stop, still refuses the name."""
    from hydrocli.commission import pipeline
    from hydrocli.config import load_config

    cfg = load_config(CONFIGS / "rig_ch6_force_tracking_1hz.yaml", [])
    said: list[str] = []
    first = pipeline.Commissioning(cfg, CONFIGS / "x.yaml", [], tmp_path, pipeline.Options(name="again"), said.append)
    first.fail("excite", "the rig did not answer")
    again = pipeline.Commissioning(cfg, CONFIGS / "x.yaml", [], tmp_path, pipeline.Options(name="again"), said.append)
    assert again.folder == first.folder and not (again.folder / "commission.json").exists()
    assert said == [f"commission again: its folder held a commissioning that stopped at excite before any map was "
                    f"made: started again in it (that one's runs are kept)"]
    again.doc["map"] = {"sweep": "again_map"}
    again.fail("choose", "no stable cell")
    with pytest.raises(FileExistsError):
        pipeline.Commissioning(cfg, CONFIGS / "x.yaml", [], tmp_path, pipeline.Options(name="again"), said.append)
    (tmp_path / "commissions" / "running").mkdir(parents=True)  # (no commission.json: another's, or one running)
    with pytest.raises(FileExistsError):
        pipeline.Commissioning(cfg, CONFIGS / "x.yaml", [], tmp_path, pipeline.Options(name="running"), said.append)
