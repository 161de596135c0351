"""hydrocli.analysis: linearised stability (analyze), frequency response (bode), identification,
import of measured data, compare, export, and parameter files a config reads.

The numbers asserted are MODEL.md's (§2.2 valve, §7 the ch. 4 loop) and the sim's own
parameters; every run here is a real simulation.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from hydrocli.run import runner
from hydrocli.analysis import identify as ident
from hydrocli.analysis import linearize, stability
from hydrocli.analysis.frf import run_frf, second_order_zoh
from hydrocli.analysis.runs import decimate, load_run
from hydrocli.cli import app
from hydrocli.config import ConfigError, load_config

from conftest import CONFIGS, ROOT

CH4_TRUE_V = ["controller.velocity.estimator=true", "controller.velocity.median=false",
              "controller.pressure_filter.enabled=false", "sensors.enabled=false"]
NOISE = ["sensors.enabled=true", "sensors.load_pressure.noise=0.002", "sensors.position.noise=0.0005",
         "metrics.settle_time=1"]
EXAMPLE_IMPORT = ["--time", "t_s", "--map", "command=u_V", "--map", "position=x_mm*1e-3",
                  "--map", "load_pressure=PL_bar*1e5", "--map", "valve_position=xv_um*1e-6"]


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("analysis_runs")


def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


# ---------------------------------------------------------------- analyze


def test_analyze_predicts_the_ch4_pair_and_the_sampled_instability():
    """MODEL.md §7: the valve and hydraulic modes merge into a pair near 842 rad/s with damping
    about 0.02 (continuous time), and the 1 kHz loop is unstable with spectral radius 1.06."""
    cfg = load_config(CONFIGS / "rig_ch4_pressure_tracking.yaml", CH4_TRUE_V)
    p = stability.analyze(cfg)
    wn, zeta, _ = max(p.modes, key=lambda m: m[0] if m[1] < 0.5 else 0.0)
    assert 830 < wn < 855 and 0.01 < zeta < 0.04
    assert all(z > 0 for _, z, _ in p.modes)              # stable in continuous time
    assert 1.03 < p.spectral_radius < 1.08 and not p.stable
    assert p.operating_point["PL"] == pytest.approx(2.61e6, rel=0.01)   # beta = 1 in the controller


def test_stability_map_matches_model_md_boundary():
    """§7: k3 <= 200 or T <= 0.2 ms makes the sampled ch. 4 loop with true velocity stable."""
    cfg = load_config(CONFIGS / "rig_ch4_pressure_tracking.yaml", CH4_TRUE_V)
    cells = stability.stability_map(cfg, {"controller.gains.k3": [200.0, 500.0], "rate": [1000.0, 5000.0]})
    verdict = {tuple(c.values.values()): c.verdict for c in cells}
    assert verdict == {(200.0, 1000.0): "stable", (200.0, 5000.0): "stable",
                       (500.0, 1000.0): "unstable", (500.0, 5000.0): "stable"}
    # a measured map is compared cell by cell
    assert stability.agreement(cells, {(200.0, 1000.0): "stable", (500.0, 1000.0): "stable"}) == (1, 2)


def test_linear_model_reproduces_the_nonlinear_loop_in_small_signal():
    """The linearised tick map, driven by a small sine, gives the sim's own response."""
    cfg = load_config(CONFIGS / "closed_loop_frf.yaml", ["reference.kind=sine", "reference.frequency=10",
                                                         "reference.amplitude=1000", "duration=4"])
    d = runner.simulate(cfg).as_dict()
    m = d["t"] >= 2
    e = np.exp(-2j * np.pi * 10 * d["t"][m])
    H = (d["load_pressure"][m] - d["load_pressure"][m].mean()) @ e / ((d["reference"][m] - 3e6) @ e)
    G = linearize.linearise(cfg).frequency_response(np.array([10.0]), "load_pressure")[0]
    assert abs(H) == pytest.approx(abs(G), rel=1e-3)
    assert np.angle(H / G) == pytest.approx(0.0, abs=1e-3)


def test_cli_analyze_prints_the_operating_point_in_display_units():
    res = cli("analyze", CONFIGS / "rig_ch4_pressure_tracking.yaml", *CH4_TRUE_V)
    assert res.exit_code == 0, res.output
    first = res.stdout.splitlines()[0]
    op = dict(kv.split(" = ") for kv in first.split("operating point ", 1)[1].split(", "))
    assert set(op) == {"x1", "x2", "PL", "xv", "u_rl"}, first
    value, unit = op["PL"].split(" ")
    assert unit == "bar" and float(value) == pytest.approx(26.1, rel=0.01)    # 2.61e6 Pa
    assert op["x1"].endswith(" mm") and op["x2"].endswith(" mm/s") and op["u_rl"].endswith(" V")
    assert op["xv"].endswith(" µm")                                             # the spool, as run prints it
    doc = json.loads(cli("analyze", CONFIGS / "rig_ch4_pressure_tracking.yaml", *CH4_TRUE_V, "--json").stdout)
    assert doc["operating_point"]["PL"] == pytest.approx(2.61e6, rel=0.01)      # JSON: SI
    assert doc["operating_point_units"]["PL"] == "Pa"


@pytest.mark.slow
def test_cli_analyze_sweep_writes_the_map_and_strict_exits_3(tmp_path):
    res = cli("analyze", CONFIGS / "rig_ch4_pressure_tracking.yaml", *CH4_TRUE_V, "--json", "--strict")
    assert res.exit_code == 3, res.output
    doc = json.loads(res.stdout)
    assert doc["spectral_radius"] > 1 and any(830 < m["wn_rad_s"] < 855 for m in doc["continuous_modes"])
    res = cli("analyze", CONFIGS / "rig_ch4_pressure_tracking.yaml", *CH4_TRUE_V, "--sweep",
              "controller.gains.k3=100,500", "--out", tmp_path)
    assert res.exit_code == 0, res.output
    assert "unstable" in res.stdout and (tmp_path / "stability_map.png").stat().st_size > 10_000
    res = cli("analyze", CONFIGS / "rig_ch4_pressure_tracking.yaml", "--sweep", "controller.gains.k9=1,2")
    assert res.exit_code == 2 and res.output.count("\n") == 1 and "k9" in res.output


@pytest.mark.parametrize("axis, words", [
    ("k3=100:2000:6", "START:STOP:COUNT is not the sweep grammar (Hydra's); write "
                      "k3=100,182.056,331.445,603.418,1098.56,2000"),
    ("rate=1000:10000:5", "write rate=1000,3250,5500,7750,10000 or rate='range(1000,10001,2250)'"),
    ("k3=5", "one value; an axis needs several"),
    ("+k3=1,2", "+KEY is for a fixed override"),
    ("cutoff=1,2", "ambiguous; it names controller.pressure_filter.cutoff, controller.velocity.cutoff"),
    ("k3=choice(1,2", "not Hydra's override grammar"),
])
def test_cli_analyze_sweep_refusals(axis, words):
    res = cli("analyze", CONFIGS / "rig_ch4_pressure_tracking.yaml", "--sweep", axis)
    assert res.exit_code == 2 and res.output.count("\n") == 1 and words in res.output, res.output


def test_analyze_sweep_takes_the_sweep_grammar():
    """Shorthand keys, a,b,c and range(), as hydroservo sweep reads them (no linearisation here)."""
    from hydrocli.cli.analysis import sweep_grid
    from hydrocli.config import load_config

    cfg = load_config(CONFIGS / "rig_ch4_pressure_tracking.yaml")
    grid = sweep_grid(cfg, ["controller.gains.k3=range(100,2001,380)", "rate=1000,2000.0"])
    assert grid == {"controller.gains.k3": [100, 480, 860, 1240, 1620, 2000], "rate": [1000, 2000.0]}
    assert list(sweep_grid(cfg, ["k4=sort(3000,1000)"]).items()) == [("controller.gains.k4", [1000, 3000])]


# ---------------------------------------------------------------- bode


@pytest.fixture(scope="module")
def valve_run(root):
    out = runner.execute(load_config(CONFIGS / "valve_frf_chirp.yaml"), root)
    assert out.status == "complete"
    return out


def test_bode_of_the_valve_chirp_matches_the_second_order_valve(valve_run):
    """thesis p. 21: wn = 506.7 rad/s, zeta = 0.617 (behind the loop's ZOH), up to 200 Hz."""
    frf = run_frf(load_run(valve_run.path), "command", "valve_position", fmax=200)
    band = (frf.f >= 5) & (frf.f <= 200)
    ref = second_order_zoh(frf.f[band], 506.7, 0.617, 1e-3, gain=1.27e-5)
    ratio = np.abs(frf.H[band]) / np.abs(ref)
    dphase = np.degrees(np.angle(frf.H[band] / ref))
    assert np.all(np.abs(ratio - 1) < 0.03) and np.all(np.abs(dphase) < 2.0)
    assert np.all(frf.coherence[band] > 0.99)
    # the model curve is the loop's own linearisation: the same valve
    assert np.all(np.abs(np.abs(frf.model[band]) / np.abs(ref) - 1) < 1e-3)


def test_cli_bode_prints_the_agreement_and_draws(valve_run, root, tmp_path):
    res = cli("bode", valve_run.run_id, "--runs-dir", root, "--fmax", 200, "--out", tmp_path)
    assert res.exit_code == 0, res.output
    assert "magnitude ratio" in res.stdout
    assert (tmp_path / "bode_valve_position_over_command.png").stat().st_size > 10_000
    res = cli("bode", valve_run.run_id, "--runs-dir", root, "--output", "nope")
    assert res.exit_code == 2 and "nope" in res.output and res.output.count("\n") == 1
    # without --fmax: the chirp's band (2-250 Hz), not the coherent noise beyond it
    res = cli("bode", valve_run.run_id, "--runs-dir", root, "--out", tmp_path, "--json")
    f = np.array(json.loads(res.stdout)["f_Hz"])
    assert res.exit_code == 0 and 249.0 < f.max() <= 250.0, f.max()
    res = cli("bode", valve_run.run_id, "--runs-dir", root, "--out", tmp_path)
    assert "Hz (the chirp's band; --fmax to change)" in res.stdout.splitlines()[0], res.stdout
    ratio = re.search(r"magnitude ratio ([\d.]+) \.\.\. ([\d.]+)", res.stdout)
    assert ratio and 0.95 < float(ratio.group(1)) and float(ratio.group(2)) < 1.1, res.stdout


# ---------------------------------------------------------------- identify


@pytest.fixture(scope="module")
def noisy_ch2(root):
    out = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml", NOISE), root)
    assert out.status == "complete"
    return out


def test_identify_recovers_the_mechanics_within_its_intervals(noisy_ch2):
    r = ident.identify_mechanics(load_run(noisy_ch2.path), "true")  # the method, on the sim's truth
    for name in ("m", "k", "F_offset", "Fk_pos", "Fk_neg", "f_str"):
        e = r.get(name)
        assert e.contains_truth(), (name, e)
        assert e.ci < 0.05 * abs(e.true) + 5.0, (name, e)   # and the interval says something


def test_identify_recovers_alpha_beta_gamma_within_their_intervals(noisy_ch2):
    r = ident.identify_hydraulics(load_run(noisy_ch2.path), "true")
    for name in ("alpha", "beta", "gamma"):
        e = r.get(name)
        assert e.contains_truth() and e.reliable and e.ci < 0.05 * e.true, (name, e)


def test_friction_estimate_of_the_ch2_run_lies_on_the_model_curve(noisy_ch2):
    """thesis Fig. 2.5: the estimate from the data against the model Ff(v), both directions."""
    run = load_run(noisy_ch2.path)
    t, x1, v, a, _ = ident.friction_kinematics(run, "true")
    Ff = ident.estimate_friction(x1, a, run.read("load_pressure"), run.params, run.spring)
    vv, Fm = ident.model_friction_curve(run.params, 0.06)
    for sliding, branch in ((v > 0.01, vv > run.params.v_stick / 2), (v < -0.01, vv < -run.params.v_stick / 2)):
        assert sliding.sum() > 300
        model = np.interp(v[sliding], vv[branch], Fm[branch])
        assert np.median(np.abs(Ff[sliding] - model)) < 15.0   # N, against 220-240 N of friction


def test_the_identification_figures_name_their_residuals_units_and_keep_the_legend_off_the_curves(noisy_ch2):
    """The hydraulics' residual is the displaced volume A*dx1 of each window (mm^3; it read
    '10^-15 bar/s'); the friction figure's legend sits in headroom above its curves."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from hydrocli.analysis import plots

    run = load_run(noisy_ch2.path)
    figs = dict(plots.identify_figures(run, ident.identify(run, source="true")))
    ylabel = figs["identify_residuals_hydraulics"].axes[0].get_ylabel()
    assert "displaced volume" in ylabel and "mm$^3$" in ylabel and "bar" not in ylabel
    assert figs["identify_residuals_mechanics"].axes[0].get_ylabel().endswith("N]")
    fig = figs["identify_friction"]
    FigureCanvasAgg(fig).draw()
    ax = fig.axes[0]
    top = max(float(np.nanmax(line.get_ydata())) for line in ax.get_lines())
    assert ax.get_legend().get_window_extent().transformed(ax.transData.inverted()).y0 > top


def test_identify_writes_a_parameter_file_a_config_reads(noisy_ch2, root, tmp_path):
    res = cli("identify", noisy_ch2.run_id, "--runs-dir", root, "--out", tmp_path, "--velocity", "true")
    assert res.exit_code == 0, res.output
    pfile = tmp_path / "params.yaml"
    doc = yaml.safe_load(pfile.read_text())
    assert {"m", "k", "F_offset", "Fk_pos"} <= set(doc["plant"]["params"])
    assert {"alpha", "beta", "gamma"} <= set(doc["controller"]["model"])
    for f in ("identify_residuals_mechanics.png", "identify_residuals_hydraulics.png", "identify_friction.png"):
        assert (tmp_path / f).stat().st_size > 10_000
    cfg_file = tmp_path / "fitted.yaml"
    cfg_file.write_text(
        "name: fitted\nduration: 0.5\nplant:\n  params: {file: params.yaml, Fs_pos: 230}\n"
        "reference: {kind: sine, quantity: pressure, offset: 3.0e6, amplitude: 1.0e5}\n"
        "controller:\n  type: backstepping\n  model: {file: params.yaml, tau: 0.002}\n")
    cfg = load_config(cfg_file)
    P = cfg.plant.parameters()
    assert P.k == pytest.approx(doc["plant"]["params"]["k"]) and P.Fs_pos == 230
    assert cfg.controller.model.alpha == pytest.approx(doc["controller"]["model"]["alpha"])
    assert cfg.controller.model.tau == 0.002
    out = runner.execute(cfg, tmp_path / "runs")            # and it runs
    assert out.status == "complete"
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nplant:\n  params: {file: missing.yaml}\n")
    with pytest.raises(ConfigError, match=r"plant\.params\.file: cannot read 'missing.yaml'") as ei:
        load_config(bad)
    # (the path it read: relative paths are read from the config's folder, not the working one)
    assert f": {tmp_path / 'missing.yaml'} (a relative path is read from the config's folder; give it whole)" \
        in str(ei.value)
    assert str(ei.value).startswith(f"{bad}:3: ")  # (its line)
    with pytest.raises(ConfigError) as ei:  # given by an override: the override is named, not the file
        load_config(cfg_file, [f"plant.params={{file: {tmp_path / 'gone.yaml'}}}"])
    assert str(ei.value).startswith("override 'plant.params={file: ") and \
        "plant.params.file: cannot read" in str(ei.value), str(ei.value)  # (a long override: shortened)


# ---------------------------------------------------------------- import, compare, export


@pytest.mark.slow
def test_import_the_example_data_and_compare_with_its_sim_twin(tmp_path):
    runs = tmp_path / "runs"
    res = cli("import", ROOT / "docs" / "example_rig_data.csv", *EXAMPLE_IMPORT, "--runs-dir", runs)
    assert res.exit_code == 0, res.output
    (run_dir,) = [d for d in runs.iterdir() if d.is_dir()]
    with h5py.File(run_dir / "run.h5") as f:
        assert f.attrs["kind"] == "measured"
        assert set(f["signals"]) == {"t", "command", "position", "load_pressure", "valve_position"}
        assert f["signals/position"].attrs["origin"] == "measured" and f["signals/position"].attrs["units"] == "m"
        assert f["signals"]["t"].shape == (10000,)
    assert cli("list", "--runs-dir", runs).exit_code == 0
    assert cli("show", run_dir.name, "--runs-dir", runs).exit_code == 0
    from hydrocli.analysis import plots

    stems = {spec.name for spec in plots.select([load_run(run_dir / "run.h5", (7.0, 10.0))])}
    assert {"position", "load_pressure", "friction_velocity"} <= stems and "velocity" not in stems  # no truth
    res = cli("compare", run_dir.name, "--runs-dir", runs, "--rerun", CONFIGS / "ch2_open_loop_sine.yaml",
              "--window", "7:10", "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout.splitlines()[-1]) if res.stdout.lstrip()[0] != "{" else json.loads(res.stdout)
    (fit,) = doc["fit"].values()
    # the example was made from this config with sensor noise: the twin fits to the noise
    assert fit["position"]["nrmse"] < 0.005 and fit["load_pressure"]["nrmse"] < 0.01
    assert abs(fit["position"]["lag_s"]) < 1e-3
    figs = [Path(p) for p in doc["figures"]]
    assert figs and all(p.parent.parent.name == "overlays" and p.is_file() for p in figs)
    # the table people read: display units, the valve spool (about 0.1 mm of stroke) in µm
    twin = doc["runs"][1]
    res = cli("compare", run_dir.name, twin, "--runs-dir", runs, "--window", "7:10")
    assert res.exit_code == 0, res.output
    rows = {ln.split()[0]: ln.split()[1:] for ln in res.stdout.splitlines() if ln.startswith("  ")}
    nrmse, err, unit = rows["valve_position"][:3]
    assert unit == "µm" and 0.01 < float(err) < 10.0, rows["valve_position"]
    assert float(err) == pytest.approx(fit["valve_position"]["max_error"] * 1e6, rel=1e-3)
    assert rows["position"][2] == "mm" and rows["load_pressure"][2] == "bar"
    assert rows["valve_position_p2p"][-1] == "µm" and rows["position_p2p"][-1] == "mm"
    assert " m " not in res.stdout and "e-0" not in res.stdout


def test_import_errors_are_one_line(tmp_path):
    data = ROOT / "docs" / "example_rig_data.csv"
    for args, text in ((["--map", "position=nope", "--time", "t_s"], "no column 'nope'"),
                       (["--map", "velocity_true=x_mm", "--time", "t_s"], "sim-only truths cannot be imported"),
                       (["--map", "position=x_mm", "--rate", "1000", "--time", "t_s"], "exactly one of"),
                       (["--map", "position=x_mm", "--time", "t_s"],  # (mm read as m: a unit mistake)
                        "--map position: reaches 1.274e+04 mm, 127 times x_max = 100 mm of the default plant"),
                       (["--map", "valve_position=xv_um", "--time", "t_s"], "is column 'xv_um' in another unit?")):
        res = cli("import", data, *args, "--runs-dir", tmp_path / "r")
        assert res.exit_code == 2 and text in res.output and res.output.count("\n") == 1, res.output
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())


def test_compare_says_its_window_when_the_settle_time_is_past_a_runs_end(tmp_path):
    runs = tmp_path / "runs"
    ids = []
    for extra in ([], ["plant.params.k=21000"]):  # (ch2_open_loop_sine settles for 7 s: past a 1-s run's end)
        out = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml", ["duration=1", *extra]), runs)
        ids.append(out.run_id)
    res = cli("compare", *ids, "--runs-dir", runs)
    assert res.exit_code == 0, res.output
    assert f"window 0 ... 0.999 s (settle time past the run's end: the whole record)" in res.stdout, res.stdout
    doc = json.loads(cli("compare", *ids, "--runs-dir", runs, "--json").stdout)
    assert doc["window_note"] == "settle time past the run's end: the whole record"
    res = cli("compare", *ids, "--runs-dir", runs, "--window", "0.995:0.999")
    assert res.exit_code == 2 and res.stderr.strip().endswith(
        "overlap in fewer than 8 samples of the window 0.995 ... 0.999 s; give one they share with --window T0:T1"), \
        res.stderr


@pytest.mark.parametrize("fmt", ["csv", "mat", "netcdf"])
def test_export_round_trips(noisy_ch2, root, tmp_path, fmt):
    res = cli("export", noisy_ch2.run_id, "--runs-dir", root, "--format", fmt, "--out", tmp_path,
              "--signal", "position", "--signal", "load_pressure")
    assert res.exit_code == 0, res.output
    path = Path(res.stdout.strip())
    x = load_run(noisy_ch2.path, (-np.inf, np.inf)).read("position")
    if fmt == "csv":
        data = np.loadtxt(path, delimiter=",", skiprows=2)
        assert path.read_text().splitlines()[1] == "t [s],position [m],load_pressure [Pa]"
        np.testing.assert_array_equal(data[:, 1], x)   # %.17g: every double reads back exactly
        assert "full float64 precision" in path.read_text().splitlines()[0]
        every = cli("export", noisy_ch2.run_id, "--runs-dir", root, "--out", tmp_path / "all.csv")
        header = (tmp_path / "all.csv").read_text().splitlines()[1].split(",")
        assert every.exit_code == 0 and header[0] == "t [s]" and header[1:] == sorted(header[1:]), header
    elif fmt == "mat":
        from scipy.io import loadmat

        d = loadmat(path, squeeze_me=True)
        np.testing.assert_array_equal(d["position"], x)
        assert d["units"]["position"].item() == "m"
    else:
        from scipy.io import netcdf_file

        with netcdf_file(str(path), "r", mmap=False) as nc:
            np.testing.assert_array_equal(nc.variables["position"][:], x)
            assert nc.variables["position"].units == b"m"


# ---------------------------------------------------------------- plot options


@pytest.mark.slow
def test_plot_window_and_overlays_into_their_own_folder(noisy_ch2, valve_run, root):
    from hydrocli.analysis import plots

    figs = dict(plots.build_figures([load_run(noisy_ch2.path, (2.0, 3.0))]))
    t = figs["position"].axes[0].get_lines()[0].get_xdata()
    assert t[0] == pytest.approx(2.0) and t[-1] == pytest.approx(3.0)
    res = cli("plot", noisy_ch2.run_id, valve_run.run_id, "--runs-dir", root, "--format", "svg")
    assert res.exit_code == 0, res.output
    written = [Path(p) for p in res.stdout.split()]
    assert written and all(p.parent.parent == root / "overlays" for p in written)
    assert not (noisy_ch2.path.parent / "plots").exists()      # never into a run's own folder
    res = cli("plot", noisy_ch2.run_id, "--runs-dir", root, "--window", "20:30")
    assert res.exit_code == 2 and "holds 0 samples" in res.output


def test_measured_channels_are_drawn_next_to_the_truth(noisy_ch2):
    from hydrocli.analysis import plots

    figs = dict(plots.build_figures([load_run(noisy_ch2.path)]))
    labels = [ln.get_label() for ln in figs["load_pressure"].axes[0].get_lines()]
    assert labels == ["$P_L$ (measured)", "$P_L$ true (sim)"]


def test_min_max_decimation_keeps_every_extreme():
    t = np.arange(1_000_000) * 1e-3
    y = np.sin(t) + (np.arange(t.size) == 123_457) * 5.0
    td, yd = decimate(t, y, 1000)
    assert td.size <= 2002 and yd.max() == y.max() and yd.min() == y.min()
    assert np.all(np.diff(td) >= 0)


@pytest.mark.slow
def test_figures_drawn_by_two_processes_are_the_same_files(noisy_ch2, tmp_path):
    from hydrocli.analysis import plots

    one = plots.render([noisy_ch2.path], tmp_path / "one", "svg", workers=1)
    two = plots.render([noisy_ch2.path], tmp_path / "two", "svg", workers=2)
    assert [p.name for p in one] == [p.name for p in two] and all(p.stat().st_size > 10_000 for p in two)


def test_analyze_maps_go_to_the_runs_folders_analyze_which_holds_no_run(tmp_path, monkeypatch):
    """Without --out the map goes to <runs folder>/analyze/<config name>/ (the nearest runs/, as
    every command finds it), a folder ``hydroservo list`` does not take for a run."""
    (tmp_path / "runs").mkdir()
    (tmp_path / "sub").mkdir()
    monkeypatch.delenv("HYDROSERVO_RUNS", raising=False)
    monkeypatch.chdir(tmp_path / "sub")
    res = cli("analyze", CONFIGS / "rig_ch4_pressure_tracking.yaml", "--sweep", "controller.gains.k3=100,300")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "runs" / "analyze" / "rig_ch4_pressure_tracking" / "stability_map.png").is_file()
    assert not (tmp_path / "sub" / "runs").exists()
    listed = cli("list", "--json")
    assert listed.exit_code == 0 and json.loads(listed.stdout)["runs"] == []


def test_analyze_measured_without_a_sweep_is_refused(tmp_path):
    res = cli("analyze", CONFIGS / "rig_ch4_pressure_tracking.yaml", "--measured", tmp_path / "nofile.csv")
    assert res.exit_code == 2 and res.output.count("\n") == 1
    assert "--measured: a measured map is compared with a predicted one: give the map's axes with --sweep" in res.output
