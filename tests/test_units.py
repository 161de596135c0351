"""hydrocli.core.units: the display units of every output (terminal, figures, maps), and
the terminal lines that use them (run/show/list metric lines, watch)."""

from __future__ import annotations

import subprocess
import sys

import pytest

import hydrocli.cli.watch as watch
from hydrocli.core import units


@pytest.mark.parametrize("si, value, text", [
    ("Pa", -1.2079e6, "-12.079 bar"),
    ("Pa/s", 2.5e7, "250 bar/s"),
    ("m", 0.016279, "16.279 mm"),
    ("m", -1.27e-5, "-0.0127 mm"),
    ("m/s", 0.052761, "52.761 mm/s"),
    ("m/s^2", 1.5, "1500 mm/s^2"),
    ("m^3/s", 1e-4, "6 L/min"),
    ("N", 169.66, "169.66 N"),
    ("N", -999.9, "-999.9 N"),
    ("N", 1000.0, "1 kN"),
    ("N", -2500.0, "-2.5 kN"),
    ("V", 0.70711, "0.70711 V"),
    ("s", 0.012, "0.012 s"),
    ("Hz", 12.0, "12 Hz"),
    ("deg", 43.162, "43.162 deg"),
    ("%", 3.7717, "3.77 %"),
    ("1", 0.70679592, "0.7068"),
    ("", 2.0, "2"),
])
def test_fmt_shows_each_si_unit_in_its_display_unit(si, value, text):
    assert units.fmt(value, si) == text


def test_the_table_factors_and_labels():
    assert units.shown("Pa") == ("bar", 1e-5)
    assert units.shown("m") == ("mm", 1e3)
    assert units.shown("m/s") == ("mm/s", 1e3)
    assert units.shown("m^3/s") == ("L/min", 6e4)
    for same in ("V", "s", "%", "Hz", "1/s", "Pa^0.5/(m s)"):
        assert units.shown(same) == (same, 1.0)
    # N or kN by magnitude: of the value, or of the largest one shown together (an axis, a column)
    assert units.shown("N") == ("N", 1.0) and units.shown("N", 999.0) == ("N", 1.0)
    assert units.shown("N", 1e3) == ("kN", 1e-3) and units.shown("N", -4e3) == ("kN", 1e-3)
    assert units.convert(2500.0, "N") == (2.5, "kN") and units.convert(2500.0, "N", magnitude=10.0) == (2500.0, "N")
    assert units.label("load pressure", "Pa") == "load pressure [bar]"
    assert units.label("force", "N", 5e3) == "force [kN]" and units.label("ratio", "1") == "ratio [-]"
    assert units.fmt(float("nan"), "Pa") == "nan"


def test_a_valve_position_is_shown_in_micrometres():
    """The spool strokes about 0.1 mm: by its name, a valve's length reads in µm, other lengths in mm."""
    assert units.fmt(1.133e-7, "m", 4, of="valve_position") == "0.1133 µm"
    assert units.fmt(1.133e-7, "m", 4) == "0.0001133 mm"
    assert units.fmt(1.27e-5, "m", of="valve_position_p2p") == "12.7 µm"
    assert units.fmt(2e-6, "m", of="valve_rms_error") == "2 µm"
    assert units.fmt(3.5, "%", of="valve_rms_error_pct") == "3.5 %"
    assert units.shown("m", of="signals.valve_desired") == ("µm", 1e6)
    assert units.shown("m", of="position") == ("mm", 1e3) and units.shown("Pa", of="valve_position") == ("bar", 1e-5)
    assert units.label("spool", "m", of="valve_position") == "spool [µm]"


@pytest.mark.parametrize("text, si, unit", [
    ("10mm", 0.01, "m"), ("10 mm", 0.01, "m"), ("25bar", 2.5e6, "Pa"), ("-3 bar", -3e5, "Pa"),
    ("5um", 5e-6, "m"), ("5\u00b5m", 5e-6, "m"), ("5\u03bcm", 5e-6, "m"), ("3MPa", 3e6, "Pa"),
    ("1.2kN", 1200.0, "N"), ("800 N", 800.0, "N"), ("5%", 5.0, "%"), ("0.01m", 0.01, "m"),
    ("20 mm/s", 0.02, "m/s"), ("6 L/min", 1e-4, "m^3/s"), ("2e-3 m", 2e-3, "m"), ("0.5 V", 0.5, "V"),
])
def test_read_gives_a_value_with_a_display_unit_in_si(text, si, unit):
    value, u = units.read(text)
    assert value == pytest.approx(si, rel=1e-12) and u == unit
    # what fmt prints reads back
    assert units.read(units.fmt(si, unit))[0] == pytest.approx(si, rel=1e-4)


@pytest.mark.parametrize("text", ["10", "abc", "10furlong", "mm", "10 m m", ""])
def test_read_refuses_a_bare_number_or_an_unknown_unit(text):
    assert units.read(text) is None


def test_a_units_powers_are_superscripts_in_a_figure():
    assert units.powers("Pa m^2 s^2") == "Pa m$^{2}$ s$^{2}$"
    assert units.powers("Pa^0.5/(m s)") == "Pa$^{1/2}$/(m s)" and units.powers("mm/s^2") == "mm/s$^{2}$"
    assert units.powers("m^-1") == "m$^{-1}$" and units.powers("bar") == "bar"


def test_human_names_of_metrics_and_settings():
    assert units.name("rms_error_pct") == "RMS tracking error (% of the reference amplitude)"
    assert units.name("controller.gains.k3") == "pressure gain $k_3$"   # figures' mathtext
    assert units.name("controller.adaptation.rho_gamma_over_rho3") == r"adaptation weight $\rho_\gamma/\rho_3$"
    for key, text in units.SETTING_NAMES.items():   # wrapped at spaces: none inside a symbol
        assert all(" " not in sym for sym in text.split("$")[1::2]), key
    assert units.name("load_pressure_p2p") == "load pressure peak-to-peak"
    assert units.name("plant.params.m") == "m"
    assert units.name("rate") == "loop rate"


def test_a_small_length_quoted_in_text_is_shown_in_micrometres():
    assert units.in_text("valve_position_true oscillates at 75.0 Hz, amplitude 1.17e-07 m (0.0 % of the spool stroke)") \
        == "valve_position_true oscillates at 75.0 Hz, amplitude 0.117 µm (0.0 % of the spool stroke)"
    assert units.in_text("amplitude 5e-05 m; stroke 0.0001 m; 0 m") == "amplitude 50 µm; stroke 0.1 mm; 0 mm"


def test_values_quoted_in_text_are_shown_in_display_units():
    assert units.in_text("error oscillation 112.0 Hz, amplitude 3.06e+04 Pa (4 % of the reference amplitude)") == \
        "error oscillation 112.0 Hz, amplitude 0.306 bar (4 % of the reference amplitude)"
    assert units.in_text("stroke limit |x1| = 0.05 m reached; x2 = 0.05 m/s; 2.5e3 N") == \
        "stroke limit |x1| = 50 mm reached; x2 = 50 mm/s; 2.5 kN"
    # other units, and numbers without one, as they are
    assert units.in_text("span -0.1..0.1; 12 ms, 3 mm, 5 Pa^2, 4 N/m, 7 V") == "span -0.1..0.1; 12 ms, 3 mm, 5 Pa^2, 4 N/m, 7 V"


def test_the_units_module_imports_nothing_heavy():
    code = ("import sys, hydrocli.core.units; "
            "sys.exit(sorted(m for m in ('numpy', 'h5py', 'yaml', 'numba', 'pydantic', 'matplotlib') "
            "if m in sys.modules) != [])")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_watch_line_uses_the_display_units():
    snap = watch.Snapshot("running", 500, 1000, 0.5, {"position": 0.0123, "load_pressure": 1.2345e6,
                                                     "force": 169.66, "command": -0.5}, None)
    line = watch.line(snap)
    assert "x1 12.3 mm" in line and "PL 12.35 bar" in line and "F 169.7 N" in line and "u -0.5 V" in line
    assert "MPa" not in line and "kN" not in line
    assert "F 2.5 kN" in watch.line(watch.Snapshot("running", 1, 2, 0.0, {"force": 2500.0}, None))


def test_run_and_list_print_metrics_in_display_units(tmp_path):
    from typer.testing import CliRunner

    from conftest import OPEN_LOOP_SINE
    from hydrocli.cli import app

    res = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), "duration=0.3", "metrics.settle_time=0",
                                   "--runs-dir", str(tmp_path)])
    assert res.exit_code == 0, res.output
    lines = {ln.split()[0]: ln.split()[1:] for ln in res.stdout.splitlines() if ln.startswith("  ")}
    assert lines["load_pressure_max"][1] == "bar" and lines["position_p2p"][1] == "mm"
    assert lines["velocity_true_max"][1] == "mm/s" and lines["command_max"][1] == "V"
    assert "e+0" not in res.stdout and " Pa" not in res.stdout
    listed = CliRunner().invoke(app, ["list", "--runs-dir", str(tmp_path)])
    assert "position_p2p=" in listed.stdout and " mm" in listed.stdout and " m/s" not in listed.stdout
    shown = CliRunner().invoke(app, ["show", listed.stdout.splitlines()[1].split()[0], "--runs-dir", str(tmp_path)])
    assert "bar" in shown.stdout.split("\nmetrics:\n")[1] and "e+0" not in shown.stdout.split("\nmetrics:\n")[1]


def test_a_ticks_timing_is_shown_in_microseconds_or_milliseconds_and_read_in_them():
    from hydrocli.core import units

    assert units.fmt(4.3585e-06, "s", of="tick_lateness_p50") == "4.3585 µs"
    assert units.fmt(0.045, "s", of="tick_lateness_max") == "45 ms"  # (an overrun)
    assert units.fmt(2.5e-5, "s", of="signals.tick_compute") == "25 µs"
    assert units.fmt(2.5, "s", of="settle_time") == "2.5 s"  # (other times as they are)
    assert units.read("50us") == units.read("50µs") == (5e-05, "s")
