"""Fast plots (issues 8 and 9) and the linearised prediction over a measured sweep map (issue 9).

What the speed work changed, tested for behaviour (the timings are printed by
benchmarks/bench_plot.py, never asserted): plot needs no numba and no config validation;
the friction model curve is the plant's law; the plant parameters come from the run file;
a long trace is drawn as its min/max band; figures drawn by several processes are the same
figures; the cache keeps what later figures need; a damaged file still leaves no figure.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from hydrocli.analysis import plots
from hydrocli.run import runner
from hydrocli import storage
from hydrocli.analysis import runs as R
from hydrocli.analysis import stability as S
from hydrocli.analysis.identify import model_friction_curve, slip_friction
from hydrocli.cli import app
from hydrocli.config import load_config
from hydrocli.model.friction import friction_force
from hydrocli.model.params import PARAM_SETS

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def ch4_run(root):
    cfg = load_config(CONFIGS / "rig_ch4_pressure_tracking.yaml", ["duration=1.5", "metrics.settle_time=0.5"])
    out = runner.execute(cfg, root)
    assert out.status == "complete"
    return out


def test_slip_friction_is_the_plants_law():
    P = PARAM_SETS["thesis_rig"].replace(Fk_pos=240.0, Fk_neg=210.0, f_str=-1500.0, v_str=0.08, f_v=35.0)
    v = np.concatenate([np.linspace(-0.3, -P.v_stick, 301), np.linspace(P.v_stick, 0.3, 301)])
    want = np.array([friction_force(float(x), 0.0, P.Fs_pos, P.Fs_neg, P.Fk_pos, P.Fk_neg, P.f_str, P.v_str, P.f_v,
                                    P.v_stick) for x in v])
    np.testing.assert_array_equal(slip_friction(v, P), want)
    vv, Ff = model_friction_curve(P, 0.3)
    stick = Ff[vv == 0.0]
    assert list(stick) == [-P.Fs_neg, P.Fs_pos]   # the breakaway range at v = 0


@pytest.mark.slow
def test_plot_path_imports_no_numba_nor_config(ch4_run):
    code = ("import sys; from hydrocli.analysis import plots; from hydrocli.analysis.runs import load_run; "
            f"r = load_run({str(ch4_run.path)!r}); plots.select([r]); "
            "print(sorted(m for m in ('numba', 'scipy', 'hydrocli.config', 'pydantic') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_settings_from_the_file_equal_the_validated_config(ch4_run):
    run = R.load_run(ch4_run.path)
    P, spring, settle = R._settings(run.attrs, None)            # pydantic: the stored config validated
    assert run.params == P and run.spring == spring and run.settle_time == settle == 0.5
    assert run.params.k == PARAM_SETS["thesis_rig"].k


def test_long_trace_is_drawn_as_its_band():
    n = plots.BAND_SAMPLES * plots.BUCKETS
    t = np.arange(n) * 1e-3
    y = np.sin(2 * np.pi * 3.0 * t)
    y[n // 2] = 7.0                                             # one spike: the band keeps it
    fig, (ax,) = plots.new_figure("band", [])
    proxy = plots._line(ax, t, y, color="C1", linewidth=1.2, label="long")
    assert proxy.get_xdata().size == 0 and proxy.get_label() == "long"
    (band,) = ax.collections
    top = band.get_paths()[0].vertices[:, 1].max()
    assert top == 7.0 and ax.dataLim.y1 == 7.0
    fig2, (ax2,) = plots.new_figure("line", [])
    short = plots._line(ax2, t[: n - 1000], y[: n - 1000], color="C1")
    assert short.get_xdata().size > 0 and not ax2.collections   # a short trace stays a line


@pytest.mark.slow
def test_parallel_figures_equal_serial(ch4_run, tmp_path):
    import matplotlib.image as mpimg

    a = plots.render([ch4_run.path], tmp_path / "one", "png", workers=1)
    b = plots.render([ch4_run.path], tmp_path / "two", "png", workers=2)
    assert [p.name for p in a] == [p.name for p in b] and len(a) >= 8
    for pa, pb in zip(a, b):   # the same pixels
        np.testing.assert_array_equal(mpimg.imread(pa), mpimg.imread(pb), err_msg=pa.name)


def test_cache_plan_drops_the_signal_needed_farthest_ahead(ch4_run, monkeypatch):
    run = R.load_run(ch4_run.path)
    size = run.read("command", whole_record=True).nbytes
    monkeypatch.setattr(R, "CACHE_BYTES", 2.5 * size)          # room for two signals
    run.forget()
    run.plan([{"command", "position"}, {"load_pressure"}, {"command"}])
    run.read("command"), run.read("position")
    run.at_step(1)
    run.read("load_pressure")                                   # position is needed no more: it goes
    assert {k[0] for k in run._cache} == {"command", "load_pressure"}


@pytest.mark.slow
def test_damaged_run_plots_nothing(root, ch4_run, tmp_path):
    d = root / "20990101T000000000Z_flipped"
    d.mkdir()
    (d / storage.FILENAME).write_bytes(ch4_run.path.read_bytes())
    with h5py.File(d / storage.FILENAME, "r+") as f:
        ds = f["signals/position"]
        ds[3] = ds[3] + 1e-3
    out = tmp_path / "figs"
    res = CliRunner().invoke(app, ["plot", d.name, "--runs-dir", str(root), "--out", str(out)])
    assert res.exit_code == 2
    assert "do not match their checksum" in res.output and res.output.count("\n") == 1
    assert not list(out.glob("*.png"))


# ---------------------------------------------------------------- predicted over measured


@pytest.mark.slow
def test_sweep_plot_predicted_overlays_and_reports(tmp_path):
    """k3 x rate of the ch. 4 loop with true velocity (MODEL.md §7): k3 = 500 limit-cycles at
    1 kHz and is stable at 5 kHz, k3 = 200 is stable at both; the linearisation says the same."""
    sweep = tmp_path / "tiny.yaml"
    sweep.write_text(f"""name: tiny_pred
config: {CONFIGS / 'rig_ch4_pressure_tracking.yaml'}
set: [controller.velocity.estimator=true, controller.velocity.median=false,
      controller.pressure_filter.enabled=false, sensors.enabled=false, duration=1.5, metrics.settle_time=0.5]
grid:
  controller.gains.k3: [200, 500]
  rate: [1000, 5000]
""")
    runs = tmp_path / "runs"
    cli = CliRunner()
    res = cli.invoke(app, ["sweep", str(sweep), "--runs-dir", str(runs), "-j", "1"])
    assert res.exit_code == 0, res.output
    res = cli.invoke(app, ["sweep", "plot", "tiny_pred", "--predicted", "--runs-dir", str(runs)])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    png = Path(lines[0])
    assert png.name == "rms_error_pct_predicted.png" and png.read_bytes()[:4] == b"\x89PNG"
    assert "4 of 4 cells agree (100 %)" in lines[1]
    rows = {(r["controller.gains.k3"], r["rate"]): r["verdict"] for r in map(json.loads, (
        runs / "sweeps" / "tiny_pred" / "table.jsonl").read_text().splitlines())}
    assert rows[(500, 1000)] == "limit_cycle" and rows[(500, 5000)] == "stable" and rows[(200, 1000)] == "stable"
    res = cli.invoke(app, ["sweep", "plot", "tiny_pred", "--predicted", "--curves", "--runs-dir", str(runs)])
    assert res.exit_code == 2 and "--predicted" in res.output


def test_prediction_lines_name_the_cells_that_differ():
    c_stable = S.MapCell({"k3": 500, "rate": 1000}, 0.98, "stable")
    c_unst = S.MapCell({"k3": 1000, "rate": 1000}, 1.2, "unstable")
    rows = [{"point": "a", "controller.gains.k3": 500, "rate": 1000, "verdict": "limit_cycle"},
            {"point": "b", "controller.gains.k3": 1000, "rate": 1000, "verdict": "hit_limit"},
            {"point": "c", "controller.gains.k3": 100, "rate": 1000, "verdict": "failed"}]
    pred = S.SweepPrediction({"a": c_stable, "b": c_unst},
                             [(rows[0], "unstable", c_stable), (rows[1], "unstable", c_unst)])
    from hydrocli.sweep.maps import prediction_lines

    lines = prediction_lines(pred, {"swept": ["controller.gains.k3", "rate"]})
    assert "1 of 2 cells agree (50 %)" in lines[0]
    assert lines[1].strip() == "differs at k3=500, rate=1000: run limit_cycle, predicted stable (rho = 0.9800)"
    assert S.measured_verdict("failed") is None and S.measured_verdict("diverged") == "unstable"


@pytest.mark.slow
def test_a_failing_figure_in_a_drawing_process_is_reported(ch4_run, tmp_path, monkeypatch):
    def boom(spec, runs):
        raise plots.PlotError("friction: cannot draw")

    monkeypatch.setitem(plots._DRAW, "friction", boom)   # the last figure: a forked drawer or this process
    with pytest.raises(plots.PlotError, match="friction: cannot draw"):
        plots.render([ch4_run.path], tmp_path / "figs", "png", workers=2)
    monkeypatch.setitem(plots._DRAW, "friction", lambda spec, runs: 1 / 0)
    with pytest.raises((RuntimeError, ZeroDivisionError), match="ZeroDivisionError|division by zero"):
        plots.render([ch4_run.path], tmp_path / "figs2", "png", workers=2)
