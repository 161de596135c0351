"""Display units: what a value stored in SI is shown in, on the terminal and in figures.

Stored data stay SI (run files, indexes, tables, exports, JSON); this table only changes
what people read.  One table for all output (``run``/``show``/``list`` metric lines,
``watch``, figures, sweep maps):

    stored      shown      factor
    Pa          bar        1e-5
    Pa/s        bar/s      1e-5
    m           mm         1e3
    m/s         mm/s       1e3
    m/s^2       mm/s^2     1e3
    m^3/s       L/min      6e4
    N           N below 1 kN, kN from 1 kN up (of the value shown, or of the largest
                magnitude on a figure's axis or in a table column: one unit per axis)
    V, s, Hz, deg, %, 1 and every other unit: as stored

    by name     a quantity whose scale the unit alone does not tell (``BY_NAME``):
    valve_*  m  µm         1e6   (the spool strokes about 0.1 mm: valve_position, valve_desired,
                                 valve_rms_error, valve_position_p2p, ...)

``shown(unit, magnitude, of=name)`` gives (display unit, factor); ``fmt(value, unit, of=name)``
the text of one value with its unit (``of``: the signal's or metric's name, for ``BY_NAME``); ``label(text, unit, magnitude)`` an axis label "text [unit]"; ``name(key)``
the name people read for a metric or a config setting; ``in_text(text)`` the values a stored
text (a verdict's reason) quotes in SI, in their display units; ``powers(unit)`` a unit's powers
as a figure's superscripts; ``read(text)`` a value given in a display unit (``10mm``), in SI.

This module imports nothing but the standard library (``hydroservo list`` stays numpy-free).
"""

from __future__ import annotations

import math
import re

#: SI unit -> (display unit, factor: display value = SI value * factor)
TABLE: dict[str, tuple[str, float]] = {
    "Pa": ("bar", 1e-5),
    "Pa/s": ("bar/s", 1e-5),
    "m": ("mm", 1e3),
    "m/s": ("mm/s", 1e3),
    "m/s^2": ("mm/s^2", 1e3),
    "m^3/s": ("L/min", 6e4),
}
#: (name prefix, SI unit) -> (display unit, factor): the unit of a quantity by what it is, before
#: ``TABLE``; the prefix is matched on the last part of a signal's or metric's name
BY_NAME: dict[tuple[str, str], tuple[str, float]] = {
    ("valve_", "m"): ("µm", 1e6),
}
#: units a value may be given in (``hydroservo list --where "position_p2p>10mm"``) beyond the
#: display units above and the SI units: display unit -> (SI unit, factor), as ``TABLE``
ALSO_READ: dict[str, tuple[str, float]] = {
    "kN": ("N", 1e-3),
    "um": ("m", 1e6), "\u03bcm": ("m", 1e6),   # µm typed without the micro sign (u, Greek mu)
    "MPa": ("Pa", 1e-6), "kPa": ("Pa", 1e-3),
    "ms": ("s", 1e3), "us": ("s", 1e6), "\u00b5s": ("s", 1e6),
}
#: the signals and metrics of a tick's timing (``tick_lateness``, ``tick_compute`` and their
#: percentiles), shown in µs, or ms from 1 ms up, rather than in s
TICK_TIMES = ("tick_lateness", "tick_compute")
#: forces of this magnitude [N] and above are shown in kN, smaller ones in N
KILONEWTON_FROM = 1e3
#: significant digits of a value on the terminal (percentages: ``PCT_DIGITS``)
DIGITS = 5
PCT_DIGITS = 3


def shown(unit: str, magnitude: float | None = None, of: str | None = None) -> tuple[str, float]:
    """(display unit, factor) of a quantity stored in ``unit``; ``magnitude`` [SI] picks N or kN
    (the value itself, or the largest magnitude of the values shown together); ``of`` (the
    signal's or metric's name) picks a unit of ``BY_NAME`` (a valve position in µm)."""
    if of:
        last = of.rsplit(".", 1)[-1]
        for (prefix, si), disp in BY_NAME.items():
            if unit == si and last.startswith(prefix):
                return disp
    if unit == "N":
        big = magnitude is not None and math.isfinite(magnitude) and abs(magnitude) >= KILONEWTON_FROM
        return ("kN", 1e-3) if big else ("N", 1.0)
    if unit == "s" and of and of.rsplit(".", 1)[-1].startswith(TICK_TIMES):
        # a tick's lateness or compute time: microseconds, milliseconds from an overrun's size up
        big = magnitude is not None and math.isfinite(magnitude) and abs(magnitude) >= 1e-3
        return ("ms", 1e3) if big else ("µs", 1e6)
    return TABLE.get(unit, (unit, 1.0))


def convert(value: float, unit: str, magnitude: float | None = None, of: str | None = None) -> tuple[float, str]:
    """(value in its display unit, display unit); ``magnitude`` defaults to the value's own."""
    u, k = shown(unit, value if magnitude is None else magnitude, of)
    return value * k, u


def fmt(value: float, unit: str, digits: int = DIGITS, of: str | None = None) -> str:
    """One value with its display unit: ``-12.079 bar``, ``16.279 mm``, ``3.77 %``, ``1.2 kN``;
    ``of`` names the signal or metric (``fmt(1.133e-7, "m", of="valve_position")``: ``0.1133 µm``).

    Dimensionless (``1`` or no unit) values are shown with 4 digits and no unit; NaN as ``nan``."""
    if value != value:  # NaN
        return "nan"
    if unit == "%":
        return f"{value:.{PCT_DIGITS}g} %"
    if unit in ("1", ""):
        return f"{value:.4g}"
    v, u = convert(value, unit, of=of)
    return f"{v:.{digits}g} {u}"


#: SI units (and others stored as shown) a value may name as they are
_AS_STORED = ("Pa", "Pa/s", "m", "m/s", "m/s^2", "m^3/s", "N", "V", "s", "Hz", "deg", "rad", "%")
_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([^\d\s.+-][^\s]*)\s*$")


def read(text: str) -> tuple[float, str] | None:
    """(value in SI, SI unit) of a value given with a unit: a display unit of ``TABLE``,
    ``BY_NAME`` or ``ALSO_READ`` (``10mm`` -> (0.01, "m"), ``25 bar``, ``5um``, ``3MPa``, ``1.2kN``)
    or an SI unit (``0.01m``, ``5%``); None if ``text`` is not a number with a unit this table knows."""
    m = _QUANTITY.match(text)
    if not m:
        return None
    value, unit = float(m.group(1)), m.group(2)
    if unit in _AS_STORED:
        return value, unit
    read_as = {disp: (si, k) for si, (disp, k) in TABLE.items()}
    read_as.update({disp: (si, k) for (_, si), (disp, k) in BY_NAME.items()})
    read_as.update(ALSO_READ)
    if unit not in read_as:
        return None
    si, k = read_as[unit]
    return value / k, si


#: what a metric is called where people read it (maps, curves, legends); others: ``name``
METRIC_NAMES: dict[str, str] = {
    "rms_error_pct": "RMS tracking error (% of the reference amplitude)",
    "max_error_pct": "max tracking error (% of the reference amplitude)",
    "force_rms_error_pct": "force RMS error (% of the reference amplitude)",
    "force_max_error_pct": "force max error (% of the reference amplitude)",
    "valve_rms_error_pct": "valve RMS error (% of the reference amplitude)",
    "rms_error": "RMS tracking error",
    "max_error": "max tracking error",
    "force_rms_error": "force RMS error",
    "valve_rms_error": "valve position RMS error",
    "phase_lag": "phase lag",
    "gain_ratio": "gain ratio (actual / desired)",
    "overshoot_pct": "overshoot (%)",
    "saturated_fraction": "fraction of the window at the command limit",
    "oscillation_frequency": "error oscillation frequency",
    "oscillation_amplitude": "error oscillation amplitude",
    "oscillation_amplitude_pct": "error oscillation amplitude (% of the reference amplitude)",
    "oscillation_band_fraction": "error oscillation: power fraction in its band",
    "stable": "stable (1) or not (0)",
    "command_rms": "RMS command",
    "gamma_hat_ratio": r"adaptive estimate $\hat\gamma/\gamma$",
    "gamma_hat_upper_ratio": r"upper adaptive estimate $\hat\gamma_u/\gamma$",
    "gamma_hat_lower_ratio": r"lower adaptive estimate $\hat\gamma_l/\gamma$",
    "tick_lateness_p99": "tick lateness, 99th percentile",
    "tick_overruns": "tick overruns",
}
#: what a config setting is called there (the last key part of those not listed, spaces for _);
#: symbols in matplotlib's mathtext (``$k_3$``), as the figures draw them, without spaces inside
#: ``$...$`` (a title or colour-bar label is wrapped at spaces).  A setting whose unit is a multiple
#: of another quantity (``[x gamma]``) says so in its name (``$\hat\gamma(0)/\gamma$``)
SETTING_NAMES: dict[str, str] = {
    "rate": "loop rate",
    "substeps": "RK4 substeps",
    "duration": "duration",
    "controller.gains.k1": "gain $k_1$",
    "controller.gains.k2": "gain $k_2$",
    "controller.gains.k3": "pressure gain $k_3$",
    "controller.gains.k4": "valve gain $k_4$",
    "controller.gains.rho3_over_rho4": r"Lyapunov weight $\rho_3/\rho_4$",
    "controller.adaptation.gamma0": r"initial estimate $\hat\gamma(0)/\gamma$",
    "controller.adaptation.gamma_min": r"projection lower bound $\gamma_{min}/\gamma$",
    "controller.adaptation.gamma_max": r"projection upper bound $\gamma_{max}/\gamma$",
    "controller.adaptation.rho_gamma_over_rho3": r"adaptation weight $\rho_\gamma/\rho_3$",
    "controller.velocity.estimator": "velocity estimator",
    "controller.velocity.median": "median filter",
    "reference.frequency": "reference frequency",
    "reference.amplitude": "reference amplitude",
    "reference.file": "reference table",
    "plant.params.file": "plant parameter file",
    "controller.model.file": "controller model file",
}
_SUFFIXES = (("_p2p", " peak-to-peak"), ("_max", " max"), ("_min", " min"), ("_rms", " RMS"), ("_pct", " (%)"))


def name(key: str) -> str:
    """The name people read for a metric or a config setting in a figure (``rms_error_pct`` ->
    ``RMS tracking error (% of the reference amplitude)``, ``controller.gains.k3`` ->
    ``pressure gain $k_3$``, ``load_pressure_p2p`` -> ``load pressure peak-to-peak``)."""
    if key in METRIC_NAMES:
        return METRIC_NAMES[key]
    if key in SETTING_NAMES:
        return SETTING_NAMES[key]
    last = key.rsplit(".", 1)[-1]
    for suffix, text in _SUFFIXES:
        if last.endswith(suffix) and len(last) > len(suffix):
            return last[: -len(suffix)].replace("_", " ") + text
    return last.replace("_", " ")


_QUOTED = re.compile(r"(?<![\w.])([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?) (Pa/s|Pa|m/s\^2|m/s|m\^3/s|m|N)(?![\w^/])")


#: a length quoted in text below this [m] is shown in µm (a spool's travel), not in a fraction of a mm
MICROMETRES_BELOW = 1e-4


def in_text(text: str) -> str:
    """``text`` with every value it quotes in an SI unit of the table (``3.06e+04 Pa``,
    ``0.05 m``) shown in its display unit (``0.306 bar``, ``50 mm``; a length under 0.1 mm in µm,
    ``1.17e-07 m``: ``0.117 µm``), 4 digits: for stored free text (a verdict's reason, an error
    message) printed where people read it."""
    def shown(m) -> str:
        v, u = float(m.group(1)), m.group(2)
        if u == "m" and 0.0 < abs(v) < MICROMETRES_BELOW:
            return f"{v * 1e6:.4g} µm"
        return fmt(v, u, digits=4)

    return _QUOTED.sub(shown, text)


#: a power in a unit's text (``Pa^0.5``, ``mm/s^2``), drawn as a superscript
_POWER = re.compile(r"\^(-?\d+(?:\.\d+)?)")


def powers(unit: str) -> str:
    """A unit's text as a figure writes it (matplotlib mathtext): its powers as superscripts,
    ``Pa^0.5/(m s)`` -> ``Pa$^{1/2}$/(m s)``, ``Pa m^2 s^2`` -> ``Pa m$^{2}$ s$^{2}$``."""
    return _POWER.sub(lambda g: "$^{1/2}$" if g.group(1) == "0.5" else f"$^{{{g.group(1)}}}$", unit)


def label(text: str, unit: str, magnitude: float | None = None, of: str | None = None) -> str:
    """An axis label ``text [display unit]`` (``[-]`` for a dimensionless quantity)."""
    u, _ = shown(unit, magnitude, of)
    return f"{text} [{u if u not in ('', '1') else '-'}]"


__all__ = ["TABLE", "BY_NAME", "ALSO_READ", "KILONEWTON_FROM", "read", "METRIC_NAMES", "SETTING_NAMES", "shown", "convert", "fmt", "name", "label", "powers", "in_text"]
