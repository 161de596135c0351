"""hydrocli.analysis.plots: thesis-style figures of stored runs (thesis Figs. 2.5-2.10, 4.3-4.6, 6.5).

Two short real runs (2 s, settle_time 0.5 s) are made once per module; tracking
runs are written from the open-loop run's signals plus the signals a tracking
controller logs, so the data-driven figure table is tested before those
controllers exist.
"""

from __future__ import annotations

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
from hydrocli.cli import app
from hydrocli.config import load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SHORT = ["duration=2", "metrics.settle_time=0.5"]
BASIC = ["command", "valve_position", "load_pressure", "velocity", "position"]
MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-"}


@pytest.fixture(scope="module")
def plot_root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def sine_run(plot_root):
    cfg = load_config(CONFIGS / "ch2_open_loop_sine.yaml", SHORT)
    out = runner.execute(cfg, plot_root)
    assert out.status == "complete"
    return out


@pytest.fixture(scope="module")
def reduced_run(plot_root):
    cfg = load_config(CONFIGS / "reduced_open_loop.yaml", SHORT)
    out = runner.execute(cfg, plot_root)
    assert out.status == "complete"
    return out


def _derived_run(root: Path, base: Path, name: str, extra: dict[str, tuple[np.ndarray, str]],
                 drop: tuple[str, ...] = (), ticks: int | None = None, **attrs) -> Path:
    """A run file made of ``base``'s signals (minus ``drop``, first ``ticks`` rows) plus ``extra``
    {name: (data, unit)}."""
    sig, units, a = storage.load_signals(base)
    a = dict(a, run_id=f"20990101T000000000Z_{name}", name=name, **attrs)
    rows = [(k, v[:ticks], units[k], "") for k, v in sig.items() if k not in drop]
    rows += [(k, v, u, "") for k, (v, u) in extra.items()]
    rows.sort(key=lambda r: r[0] != "t")
    d = root / a["run_id"]
    d.mkdir(parents=True)
    return storage.write_run(d, a, rows, {}, {})


def _by_name(figures):
    return {name: fig for name, fig in figures}


def _ax(fig):
    """The main axes (an error panel, when there is one, is the second)."""
    return fig.axes[0]


# ---------------------------------------------------------------- files


def test_render_writes_the_thesis_figures_as_png(sine_run, tmp_path):
    written = plots.render([sine_run.path], tmp_path / "plots", "png")
    assert [p.name for p in written] == [f"{n}.png" for n in BASIC + ["friction_velocity"]]
    for p in written:
        assert p.parent == tmp_path / "plots"
        assert p.read_bytes()[:8] == MAGIC["png"]
        assert p.stat().st_size > 10_000   # a real figure, not an empty canvas


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["pdf", "svg"])
def test_render_formats(sine_run, tmp_path, fmt):
    written = plots.render([sine_run.path], tmp_path, fmt)
    assert {p.suffix for p in written} == {f".{fmt}"}
    head = written[0].read_bytes()[:200]
    if fmt == "pdf":
        assert head.startswith(MAGIC["pdf"])
    else:
        assert b"<svg" in head or b"<?xml" in head
        assert b"<svg" in written[0].read_bytes()


# ---------------------------------------------------------------- content


def test_time_figures_show_the_settled_window_in_display_units_without_offset_text(sine_run):
    run = plots.load_run(sine_run.path)
    figs = _by_name(plots.build_figures([run]))
    ax = _ax(figs["load_pressure"])
    assert ax.get_xlabel() == "time $t$ [s]"
    assert ax.get_ylabel() == "load pressure $P_L$ [bar]"
    assert sine_run.run_id.split("_")[0] in ax.get_title()
    (line,) = ax.get_lines()
    t = line.get_xdata()
    assert t[0] == pytest.approx(0.5) and t[-1] == pytest.approx(1.999)
    assert ax.get_xlim() == pytest.approx((0.5, 1.999))
    np.testing.assert_allclose(line.get_ydata(), run.read("load_pressure") * 1e-5)   # Pa -> bar
    assert _ax(figs["velocity"]).get_ylabel() == "piston velocity $x_2$ [mm/s]"
    assert _ax(figs["position"]).get_ylabel() == "piston position $x_1$ [mm]"
    # the valve position in µm, as run/list/show print it (the spool strokes about 0.1 mm)
    valve = _ax(figs["valve_position"])
    assert valve.get_ylabel() == "valve position $x_v$ [µm]"
    np.testing.assert_allclose(valve.get_lines()[0].get_ydata(), run.read("valve_position") * 1e6)
    assert _ax(figs["command"]).get_ylabel() == "control input $u$ [V]"
    for fig in figs.values():
        fig.canvas.draw()   # the offset text ("x10^6", "+1.2e6") is set when the ticks are laid out
        for a in fig.axes:
            assert a.yaxis.get_offset_text().get_text() == "" and a.xaxis.get_offset_text().get_text() == ""
            assert not any("e" in t.get_text() or "10^" in t.get_text() for t in a.get_yticklabels())
        assert _ax(fig).xaxis.get_gridlines()[0].get_visible()


def test_settle_time_zero_shows_the_whole_record(tmp_path):
    cfg = load_config(CONFIGS / "ch2_open_loop_sine.yaml", ["duration=0.3", "metrics.settle_time=0"])
    out = runner.execute(cfg, tmp_path)
    (line,) = _ax(_by_name(plots.build_figures([plots.load_run(out.path)]))["position"]).get_lines()
    assert line.get_xdata()[0] == 0.0 and len(line.get_xdata()) == 300


def test_friction_estimate_recovers_the_model_friction_while_sliding(sine_run):
    sig, _, attrs = storage.load_signals(sine_run.path)
    run = plots.load_run(sine_run.path)
    Ff = plots.estimate_friction(sig["position"], np.gradient(sig["velocity_true"], sig["t"]), sig["load_pressure"],
                                 run.params, run.spring)
    sliding = np.abs(sig["velocity_true"]) > 0.01
    assert sliding.sum() > 500
    assert np.median(np.abs(Ff[sliding] - sig["friction"][sliding])) < 10.0
    # and the figure draws that estimate against the model curve of MODEL.md §2.3
    ax = _ax(_by_name(plots.build_figures([run]))["friction_velocity"])
    est, model = ax.get_lines()[:2]
    assert ax.get_xlabel() == "piston velocity $x_2$ [mm/s]" and ax.get_ylabel() == "friction $F_f$ [N]"
    np.testing.assert_allclose(est.get_xdata(), 1e3 * run.read("velocity_true"))
    assert run.read("t")[0] == pytest.approx(0.5)
    v, f = model.get_xdata() * 1e-3, model.get_ydata()
    slip = np.abs(v) > 0.02
    assert np.all(f[slip & (v > 0)] > 0) and np.all(f[slip & (v < 0)] < 0)
    # the stick band is the breakaway range at v = 0, as in thesis Fig. 2.2
    assert sorted(f[v == 0.0]) == [-run.params.Fs_neg, run.params.Fs_pos]


def test_friction_estimate_contact_spring_is_one_sided():
    from hydrocli.model.params import PlantParams

    P = PlantParams(x_s=0.01)
    t = np.linspace(0, 1, 11)
    x = np.full_like(t, 0.005)            # clear of the contact spring
    zeros = np.zeros_like(t)
    PL = np.full_like(t, 1e5)
    Ff_contact = plots.estimate_friction(x, zeros, PL, P, "contact")
    Ff_linear = plots.estimate_friction(x, zeros, PL, P, "linear")
    np.testing.assert_allclose(Ff_contact, P.A * 1e5 + P.F_offset)
    np.testing.assert_allclose(Ff_linear, P.A * 1e5 - P.k * (0.005 - 0.01) + P.F_offset)


@pytest.mark.slow
def test_overlay_draws_one_line_per_run_with_a_legend(sine_run, reduced_run, tmp_path):
    a, b = plots.load_run(sine_run.path), plots.load_run(reduced_run.path)
    figs = _by_name(plots.build_figures([a, b]))
    # friction-velocity is for detailed plants only, so the overlay leaves it out
    assert list(figs) == BASIC
    for name, fig in figs.items():
        ax = _ax(fig)
        lines = ax.get_lines()
        per_run = 2 if name == "velocity" else 1   # velocity: the true x2 (sim) and the controller's x2_hat
        assert len(lines) == 2 * per_run, name
        assert {ln.get_linestyle() for ln in lines} == {"-", "--"}
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        # the legend names what differs between the configs; the title names the runs
        names = plots.legend_names([a, b])
        assert "model = detailed" in names[0] and "model = reduced" in names[1]
        if per_run == 1:
            assert labels == names
        else:
            assert len(labels) == 4 and all(any(n in lab for lab in labels) for n in names)
        assert "ch2_open_loop_sine" in ax.get_title() and a.short_id in ax.get_title()
        assert "reduced_open_loop" in ax.get_title()
    written = plots.render([sine_run.path, reduced_run.path], tmp_path, "png")
    assert [p.stem for p in written] == BASIC


def test_position_tracking_draws_the_reference(tmp_path):
    cfg = load_config(CONFIGS / "ch2_closed_loop_square.yaml", ["duration=1", "metrics.settle_time=0.2"])
    out = runner.execute(cfg, tmp_path)
    figs = _by_name(plots.build_figures([plots.load_run(out.path)]))
    desired, actual = _ax(figs["position"]).get_lines()
    assert desired.get_label() == "desired $r$" and actual.get_label() == "actual $x_1$"
    # and an error panel r - x1 under it
    err_ax = figs["position"].axes[1]
    np.testing.assert_allclose(err_ax.get_lines()[0].get_ydata(), desired.get_ydata() - actual.get_ydata())
    assert err_ax.get_ylabel() == "$r - x_1$ [mm]"
    assert len(_ax(figs["load_pressure"]).get_lines()) == 1   # no pressure reference here


def test_tracking_figures_appear_with_their_signals(sine_run, tmp_path):
    n = len(storage.load_signals(sine_run.path)[0]["t"])
    ramp = np.linspace(0.0, 1.0, n)
    extra = {
        "pressure_desired": (3e6 + 8e5 * ramp, "Pa"),
        "valve_desired": (1e-5 * ramp, "m"),
        "lyapunov_e3_term": (ramp, "1"), "lyapunov_e4_term": (2 * ramp, "1"),
        "u_term_x4_tau": (ramp, "V"), "u_term_x4d_dot": (ramp, "V"),
        "u_term_k4e4": (ramp, "V"), "u_term_cross": (ramp, "V"),
        "gamma_hat_upper": (1e10 * (1 + ramp), "Pa^0.5/(m s)"),
        "gamma_hat_lower": (1e10 * (1 - ramp / 2), "Pa^0.5/(m s)"),
        "phase": (np.where(ramp < 0.5, 0.0, 1.0), "1"),
    }
    path = _derived_run(tmp_path, sine_run.path, "pressure_tracking", extra, reference_quantity="pressure",
                        controller="adaptive_backstepping")
    figs = _by_name(plots.build_figures([plots.load_run(path)]))
    for name in ("pressure_tracking", "valve_tracking", "lyapunov", "u_terms", "gamma_hat", "phase"):
        assert name in figs, name
    assert "force" not in figs                      # only for force tracking
    u = _ax(figs["u_terms"])
    # the four terms, their sum (the law's u) and the command as applied (clipped)
    assert len(u.get_lines()) == 6 and u.get_ylabel() == "terms of $u$ [V]"
    np.testing.assert_allclose(u.get_lines()[4].get_ydata(), 4 * u.get_lines()[0].get_ydata())
    assert u.get_lines()[5].get_label() == r"$u$ applied (clipped)"
    assert len(figs["u_terms"].legends[0].get_texts()) == 6
    assert [ln.get_label() for ln in _ax(figs["lyapunov"]).get_lines()] == [r"$\frac{\rho_3}{\rho_4}\,e_3^2/2$",
                                                                             r"$e_4^2/2$"]
    # two estimates, the plant's gamma, and the projection bounds when the config has them
    g_lines = _ax(figs["gamma_hat"]).get_lines()
    assert len(g_lines) >= 3
    # gamma ~ 1e10 Pa^0.5/(m s): drawn in 10^9 of that unit, the power in the label, not on the axis
    assert _ax(figs["gamma_hat"]).get_ylabel() == r"$\hat{\gamma}$ [$10^{9}$ Pa$^{1/2}$/(m s)]"
    assert g_lines[2].get_ydata()[0] == pytest.approx(plots.load_run(path).params.gamma * 1e-9)
    (phase,) = _ax(figs["phase"]).get_lines()
    assert phase.get_drawstyle() == "steps-post"
    assert phase.get_xdata()[0] == 0.0   # histories show the whole record, not the settled window
    assert _ax(figs["gamma_hat"]).get_xlim()[0] == 0.0
    # ... unless a window is asked for (plot --window): then they show it too
    t = plots.load_run(path).t_all
    mid = float(t[t.size // 2])  # (the phase steps from 0 to 1 half-way)
    (windowed,) = plots.load_runs([path], (mid - 0.05, mid + 0.05))
    wfigs = _by_name(plots.build_figures([windowed]))
    assert _ax(wfigs["gamma_hat"]).get_xlim() == pytest.approx((mid - 0.05, mid + 0.05), abs=2e-3)
    assert _ax(wfigs["phase"]).get_lines()[0].get_xdata()[0] == pytest.approx(mid - 0.05, abs=2e-3)
    # desired x3d, actual PL and the raw reference r (x3d includes the friction feed-forward)
    assert [ln.get_label() for ln in _ax(figs["pressure_tracking"]).get_lines()] == [
        r"desired $x_{3d}$", "actual $P_L$", "reference $r$ (raw)"]
    assert len(figs["pressure_tracking"].axes) == 2          # the error panel x3d - PL
    assert figs["pressure_tracking"].axes[1].get_ylabel() == "$x_{3d} - P_L$ [bar]"
    assert _ax(figs["valve_tracking"]).get_ylabel().endswith("[µm]")
    assert figs["valve_tracking"].axes[1].get_ylabel() == "$x_{4d} - x_v$ [µm]"
    # pressure tracking: the load pressure figure shows the reference too
    assert [ln.get_label() for ln in _ax(figs["load_pressure"]).get_lines()] == ["desired $r$", "actual $P_L$"]


def test_lyapunov_falls_back_to_v1_and_force_tracking_draws_force(sine_run, tmp_path):
    n = len(storage.load_signals(sine_run.path)[0]["t"])
    extra = {"lyapunov": (np.ones(n), "1"), "force_estimate": (np.zeros(n), "N"),
             "gamma_hat": (np.full(n, 1e10), "Pa^0.5/(m s)")}
    path = _derived_run(tmp_path, sine_run.path, "force_tracking", extra, reference_quantity="force",
                        controller="adaptive_backstepping")
    figs = _by_name(plots.build_figures([plots.load_run(path)]))
    assert [ln.get_label() for ln in _ax(figs["lyapunov"]).get_lines()] == ["$V_1$"]
    force = _ax(figs["force"])
    assert [ln.get_label() for ln in force.get_lines()] == ["desired $r$", r"actual $F = P_L A - F_f$",
                                                             r"estimate $k (x_1 - x_s) + m\hat{a}$"]
    assert force.get_ylabel() == "force $F$ [N]"
    assert _ax(figs["gamma_hat"]).get_lines()[0].get_label() == r"$\hat{\gamma}$"
    # a non-adaptive controller logs a constant gamma: no gamma_hat history for it
    plain = _derived_run(tmp_path, sine_run.path, "plain_backstepping", extra, reference_quantity="pressure",
                         controller="backstepping")
    assert "gamma_hat" not in _by_name(plots.build_figures([plots.load_run(plain)]))


@pytest.mark.slow
def test_failed_run_still_plots_with_its_status_in_the_title(sine_run, tmp_path):
    path = _derived_run(tmp_path, sine_run.path, "broken", {}, status="failed",
                        reason="plant state became non-finite (diverged) at t = 1.0000 s")
    written = plots.render([path], tmp_path / "out", "png")
    assert len(written) == 6
    fig = _by_name(plots.build_figures([plots.load_run(path)]))["velocity"]
    assert "[failed]" in _ax(fig).get_title()
    # one logged row (failed at the first tick): the time figures, but no friction estimate
    short = _derived_run(tmp_path, sine_run.path, "one_tick", {}, ticks=1, status="failed")
    assert [p.stem for p in plots.render([short], tmp_path / "one", "png")] == BASIC


def test_unreadable_stored_config_is_a_plot_error(sine_run, tmp_path):
    path = _derived_run(tmp_path, sine_run.path, "bad_config", {}, config="plant: [unclosed")
    with pytest.raises(plots.PlotError, match="stored config cannot be read"):
        plots.load_run(path)


# ---------------------------------------------------------------- errors


def test_unknown_format_is_a_plot_error(sine_run, tmp_path):
    with pytest.raises(plots.PlotError, match="format 'jpg'.*png, pdf, svg"):
        plots.render([sine_run.path], tmp_path, "jpg")
    assert not any(tmp_path.iterdir())


def test_run_without_signals_is_a_plot_error(tmp_path):
    d = tmp_path / "20990101T000000000Z_empty"
    d.mkdir()
    path = storage.write_run(d, {"run_id": d.name, "name": "empty", "status": "interrupted",
                               "reason": "interrupted by the user at t = 0.0000 s"}, [], {}, {})
    with pytest.raises(plots.PlotError, match="no signals") as exc:
        plots.render([path], tmp_path / "out", "png")
    assert "\n" not in str(exc.value)


def test_unreadable_file_is_a_plot_error(tmp_path):
    bogus = tmp_path / "run.h5"
    bogus.write_text("not hdf5")
    with pytest.raises(plots.PlotError, match="not a readable hydroservo run"):
        plots.render([bogus], tmp_path / "out", "png")
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.create_dataset("x", data=[1.0])
    with pytest.raises(plots.PlotError, match="not a readable hydroservo run"):
        plots.render([other], tmp_path / "out", "png")


def test_overlay_without_a_common_figure_is_a_plot_error(sine_run, tmp_path):
    sig, _, _ = storage.load_signals(sine_run.path)
    keep = ("t",)
    path = _derived_run(tmp_path, sine_run.path, "bare", {"something": (np.zeros(len(sig["t"])), "1")},
                        drop=tuple(k for k in sig if k not in keep))
    with pytest.raises(plots.PlotError, match="no figure in common"):
        plots.render([sine_run.path, path], tmp_path / "out", "png")
    with pytest.raises(plots.PlotError):
        plots.render([], tmp_path / "out", "png")


# ---------------------------------------------------------------- CLI


@pytest.mark.slow
def test_cli_plot_svg(sine_run, plot_root, tmp_path):
    out_dir = tmp_path / "figs"
    res = CliRunner().invoke(app, ["plot", sine_run.run_id, "--runs-dir", str(plot_root), "--format", "svg",
                                   "--out", str(out_dir)])
    assert res.exit_code == 0, res.output
    printed = [Path(line) for line in res.output.splitlines()]
    assert printed == [out_dir / f"{n}.svg" for n in BASIC + ["friction_velocity"]]
    assert all(p.is_file() and b"<svg" in p.read_bytes() for p in printed)


def test_cli_plot_bad_run_is_one_line(plot_root, tmp_path):
    res = CliRunner().invoke(app, ["plot", "no_such_run", "--runs-dir", str(plot_root), "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "no such run" in res.output and len(res.output.strip().splitlines()) == 1


@pytest.mark.slow
def test_cli_plot_out_on_an_existing_file_is_one_line_and_exit_2(sine_run, plot_root, tmp_path):
    f = tmp_path / "figures.png"
    f.write_bytes(b"not a folder")
    for out in (f, f / "sub"):
        res = subprocess.run([sys.executable, "-m", "hydrocli", "plot", sine_run.run_id, "--runs-dir", str(plot_root),
                              "--out", str(out)], capture_output=True, text=True)
        assert res.returncode == 2, res.stderr
        assert res.stderr.startswith("error: ") and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert str(f) in res.stderr and "Traceback" not in res.stderr and res.stdout == ""
    assert f.read_bytes() == b"not a folder"


def test_overlay_legend_names_the_differing_parameter(tmp_path):
    """Two runs of one config that differ in one override: the legend says what differs
    (``amplitude = 0.5`` against ``amplitude = 1``), not the run ids."""
    outs = [runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml",
                                       ["duration=0.3", "metrics.settle_time=0", f"reference.amplitude={a}"]),
                           tmp_path) for a in ("0.5", "1.0")]
    runs = [plots.load_run(o.path) for o in outs]
    assert plots.legend_names(runs) == ["amplitude = 0.5", "amplitude = 1"]
    fig = _by_name(plots.build_figures(runs))["command"]
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["amplitude = 0.5", "amplitude = 1"]
    assert all(o.run_id.split("_")[0] in _ax(fig).get_title() for o in outs)
    # one run overlaid with itself: nothing differs, the runs' own labels
    assert plots.legend_names(runs[:1] * 2) == [runs[0].label] * 2


def test_an_overlay_of_runs_of_other_lengths_shares_one_window_and_names_the_values(tmp_path):
    """A 10-s run beside a 5-s run with another spring rate: both drawn over the window the
    shorter one holds (each in its own default window they did not meet), and the legend gives
    the spring rate each ran with, in its unit (the first run's was '-', an empty params '{}')."""
    a = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml", []), tmp_path)
    b = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml", ["plant.params.k=20000", "duration=5"]),
                       tmp_path)
    drawn = plots.load_runs([a.path, b.path])
    spans = [(float(r.read("t")[0]), float(r.read("t")[-1])) for r in drawn]
    assert spans[0] == pytest.approx(spans[1]) and spans[0][1] <= 5.0, spans
    assert plots.legend_names(drawn) == ["duration = 10, k = 16010 N/m", "duration = 5, k = 20000 N/m"]


def test_default_window_shows_the_last_three_periods(tmp_path):
    out = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml",
                                     ["duration=3", "metrics.settle_time=0.5", "reference.frequency=4"]), tmp_path)
    run = plots.load_run(out.path)
    assert plots.default_window(run) == pytest.approx((2.999 - 0.75, 2.999))   # 3 periods of 4 Hz
    (drawn,) = plots.load_runs([out.path])
    assert drawn.read("t")[0] == pytest.approx(2.249) and drawn.read("t")[-1] == pytest.approx(2.999)
    (line,) = _ax(_by_name(plots.build_figures([drawn]))["position"]).get_lines()
    assert line.get_xdata()[0] == pytest.approx(2.249)
    # an explicit window wins; a settled window no longer than 3 periods is shown whole
    assert plots.load_runs([out.path], (1.0, 2.0))[0].read("t")[0] == pytest.approx(1.0)
    short = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml", ["duration=2", "metrics.settle_time=0.5"]),
                           tmp_path)
    assert plots.default_window(plots.load_run(short.path)) is None   # 1.5 s settled, 3 periods of 1 Hz = 3 s


def test_measured_trace_is_drawn_on_top_of_the_true_one(tmp_path):
    out = runner.execute(load_config(CONFIGS / "ch2_open_loop_sine.yaml",
                                     ["duration=0.5", "metrics.settle_time=0", "sensors.enabled=true"]), tmp_path)
    ax = _ax(_by_name(plots.build_figures([plots.load_run(out.path)]))["load_pressure"])
    measured, true = ax.get_lines()
    assert "true" in true.get_label() and "true" not in measured.get_label()
    assert measured.get_zorder() > true.get_zorder() and true.get_linewidth() > measured.get_linewidth()


def test_long_titles_wrap_instead_of_being_cut(sine_run):
    run = plots.load_run(sine_run.path)
    run.attrs["verdict_reason"] = "word " * 60 + "END"
    title = plots.new_figure("Load pressure", [run])[1][0].get_title()
    assert title.endswith("END") and "..." not in title
    assert max(len(line) for line in title.splitlines()) <= plots.TITLE_WIDTH


def test_a_verdict_of_many_clauses_keeps_whole_clauses_in_two_lines_and_counts_the_rest(sine_run):
    run = plots.load_run(sine_run.path)
    run.attrs["verdict_reason"] = "; ".join(f"reason {i} " + "word " * 6 + f"end{i}" for i in range(6))
    title = plots.new_figure("Load pressure", [run])[1][0].get_title()
    verdict = title[title.index("verdict:"):]
    assert len(verdict.splitlines()) <= plots.VERDICT_LINES
    kept = [i for i in range(6) if f"reason {i} " in verdict]
    assert kept == list(range(len(kept))) and 1 <= len(kept) < 6
    assert all(f"end{i}" in verdict for i in kept)            # whole clauses, none cut
    assert verdict.replace("\u00a0", " ").endswith(f"; [+{6 - len(kept)} more in hydroservo show]")


@pytest.mark.slow
def test_running_does_not_import_matplotlib():
    code = ("import sys, hydrocli.cli, hydrocli.run.runner, hydrocli.storage.writer, hydrocli.storage.readers; "
            "sys.exit(1 if 'matplotlib' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_a_force_run_without_the_true_force_draws_the_estimate_and_the_load_cell():
    """A rig's force run logs the controller's estimate and, with a load cell, load_force, but
    no true force: its force figure is drawn from those (a sim run keeps the figure with F)."""
    from hydrocli.analysis import plots

    class Logged:
        plant_model, kind, reference_quantity, controller, lo, hi = "detailed", "sim", "force", \
            "adaptive_backstepping", 0, 1000

        def __init__(self, names):
            self.names = set(names)

        def __contains__(self, name):
            return name in self.names

        def has(self, *names):
            return all(n in self.names for n in names)

    rig = plots.select([Logged({"reference", "force_estimate", "load_force", "command"})])
    force = [s for s in rig if s.name == "force"]
    assert len(force) == 1 and [n for n, _ in force[0].signals] == ["force_estimate", "load_force"]
    sim = [s for s in plots.select([Logged({"reference", "force", "force_estimate"})]) if s.name == "force"]
    assert [n for n, _ in sim[0].signals] == ["force", "force_estimate"]
    assert not [s for s in plots.select([Logged({"reference", "command"})]) if s.name == "force"]
