"""Thesis-style figures of stored runs: one quantity per axes, time in s, display units (core.units).

Plots only draw: runs are read by ``hydrocli.analysis.runs`` (lazily, one signal and one
window at a time), the friction estimate comes from ``hydrocli.analysis.identify``.
``render(paths, out_dir, fmt, window)`` writes one file per figure and returns their paths;
``build_figures(runs)`` makes the same figures in memory.  One run gives the single-run
figures; several runs are overlaid, one colour per run (and one line style per run), like
the thesis's "measured: ---, modeled: - - -".

The figures are a table, ``FIGURES``: a figure is drawn when every run holds the signals
it needs, so a new figure is one ``FigureSpec`` line.

    file                 signals                                   thesis
    command              u                                         Figs. 2.6, 2.11, 6.10
    valve_position       xv (measured, and true when they differ)  Figs. 2.7, 2.12, 2.16, 4.15, 6.11
    load_pressure        PL (+ r and an error panel for pressure)  Figs. 2.8, 2.13, 2.17, 4.11, 4.14
    velocity             x2 (true), x2_hat                         Figs. 2.9, 2.14, 2.18, 4.16, 6.13
    position             x1 (+ r and an error panel for position)  Figs. 2.10, 2.15, 2.19, 4.17, 6.14
    force                r, F, F_hat + error panel (force only)    Figs. 6.3, 6.8, 6.12, 6.16
    pressure_tracking    x3d vs PL, the raw r, error panel         Fig. 4.3
    valve_tracking       x4d vs xv, error panel                    Figs. 4.4, 6.4, 6.9
    lyapunov             rho3 e3^2/2 and rho4 e4^2/2 (or V1)       Fig. 4.5
    u_terms              the four terms of u, their sum, and u     Fig. 4.6
    gamma_hat            gamma_hat (u, l), plant gamma, bounds     Figs. 6.5-6.7, 6.18 (adaptive only)
    phase                supervisor phase, as steps                C code supervisor
    friction_velocity    estimated Ff against the model Ff(v)      Figs. 2.2, 2.5, 4.12, 6.15

Under every desired-vs-actual figure an error panel shows desired - actual.  Where a sim
run with sensors on logs a measured channel that differs from its truth (``*_true``),
both are drawn, the measured one on top.  Time figures show the last ``DEFAULT_PERIODS``
periods of the first run's reference (``DEFAULT_SECONDS`` without a period) after
``metrics.settle_time``, or ``--window``; the histories gamma_hat and phase the whole record,
or the ``--window`` asked for.
Values are drawn in the display units of ``hydrocli.core.units`` (bar, mm, mm/s, N or kN,
L/min; a valve position in µm), the unit in the axis label and no offset or exponent text on the axes.  An overlay's
legend names what differs between the runs' resolved configs (``k3 = 500`` against
``k3 = 2000``); the run ids are in the title, which wraps instead of being cut.  Lines are min/max decimated
(``analysis.runs.decimate``), so a run of any length draws in bounded time and memory.

matplotlib is imported here only (``hydroservo run`` does not pay for it), on the Agg
backend; figures are ``matplotlib.figure.Figure`` objects, not pyplot's.
"""

from __future__ import annotations

import json
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from matplotlib.ticker import FixedLocator, ScalarFormatter  # noqa: E402

from hydrocli.analysis.identify import estimate_friction, friction_kinematics, model_friction_curve  # noqa: E402
from hydrocli.analysis.runs import Run, RunError, decimate, load_run  # noqa: E402
from hydrocli import storage  # noqa: E402
from hydrocli.core import units  # noqa: E402
from hydrocli.analysis.compare import on_base
from hydrocli.analysis.identify import adaptation_bounds
from hydrocli.analysis.vouch import cpu_count
from hydrocli.model.params import PlantParams

FORMATS = ("png", "pdf", "svg")
#: one line style per overlaid run, in order (thesis: measured ---, modeled - - -)
LINE_STYLES = ("-", "--", "-.", ":")
FIG_SIZE = (6.4, 4.0)   # in
PNG_DPI = 150
#: min/max buckets per line (a PNG is about 900 px wide: two points per pixel column)
BUCKETS = 1000
#: a trace with this many samples per bucket or more is drawn as its min/max band (``_line``)
BAND_SAMPLES = 16
#: at most this many points in a scatter-like (friction) line
MAX_POINTS = 30_000
#: a time figure shows, by default, this many of the last periods of a periodic reference ...
DEFAULT_PERIODS = 3
#: ... or this many of the last seconds [s] when the reference has no period
DEFAULT_SECONDS = 3.0
#: characters per title line before it wraps
TITLE_WIDTH = 76
#: at most this many differing settings, in about this many characters, name a run in an
#: overlay's legend
LEGEND_KEYS = 3
LEGEND_CHARS = 40

PlotError = RunError


# ---------------------------------------------------------------- the figure table


@dataclass(frozen=True)
class FigureSpec:
    """One figure: a file name, the quantity on the y axis, and the signals drawn in it.

    ``signals`` are (signal name, legend label) pairs.  ``required`` are the signals every
    run must hold (None: all of ``signals``; an empty tuple: at least one of them).
    ``reference`` names the reference quantity whose r(t) is drawn too when a run tracks it
    (with an error panel r - actual); ``error`` = (desired, actual) adds an error panel;
    ``raw_reference`` draws the raw r as well (the desired x3d includes the friction
    feed-forward).  ``only_for``, ``plant``, ``controllers`` restrict the figure;
    ``whole_record`` draws from t = 0; ``varying`` skips constant signals; ``kind`` picks
    a special drawing ("friction", "u_terms", "gamma").  Specs sharing a ``name`` are
    alternatives: the first one that fits is drawn.
    """

    name: str
    title: str
    ylabel: str
    signals: tuple[tuple[str, str], ...]
    thesis: str = ""
    required: tuple[str, ...] | None = None
    reference: str | None = None
    only_for: str | None = None
    plant: str | None = None
    controllers: tuple[str, ...] | None = None
    whole_record: bool = False
    step: bool = False
    kind: str = "time"
    varying: bool = False
    error: tuple[str, str] | None = None
    raw_reference: str | None = None

    def needed(self) -> tuple[str, ...]:
        return tuple(s for s, _ in self.signals) if self.required is None else self.required


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("command", "Control input", "control input $u$", (("command", "$u$"),), "Figs. 2.6, 2.11, 6.10"),
    FigureSpec("valve_position", "Valve position", "valve position $x_v$", (("valve_position", "$x_v$"),),
               "Figs. 2.7, 2.12, 2.16, 4.15, 6.11"),
    FigureSpec("load_pressure", "Load pressure", "load pressure $P_L$", (("load_pressure", "$P_L$"),),
               "Figs. 2.8, 2.13, 2.17, 4.11, 4.14", reference="pressure"),
    FigureSpec("velocity", "Piston velocity", "piston velocity $x_2$",
               (("velocity_true", r"$x_2$ (true, sim)"), ("velocity_estimate", r"$\hat{x}_2$ (controller)")),
               "Figs. 2.9, 2.14, 2.18, 4.16, 6.13", required=()),
    FigureSpec("position", "Piston position", "piston position $x_1$", (("position", "$x_1$"),),
               "Figs. 2.10, 2.15, 2.19, 4.17, 6.14", reference="position"),
    FigureSpec("force", "Force: desired and actual", "force $F$",
               (("force", r"actual $F = P_L A - F_f$"), ("force_estimate", r"estimate $k (x_1 - x_s) + m\hat{a}$")),
               "Figs. 6.3, 6.8, 6.12, 6.16", required=("force",), reference="force", only_for="force"),
    # (a rig's run has no true force: the controller's estimate and, with a load cell, its channel)
    FigureSpec("force", "Force: desired and measured", "force $F$",
               (("force_estimate", r"estimate $k (x_1 - x_s) + m\hat{a}$"), ("load_force", r"load cell $F_{load}$")),
               "Figs. 6.3, 6.8, 6.12, 6.16", required=(), reference="force", only_for="force"),
    FigureSpec("pressure_tracking", "Load pressure: desired and actual", "load pressure $P_L$",
               (("pressure_desired", r"desired $x_{3d}$"), ("load_pressure", "actual $P_L$")), "Fig. 4.3",
               error=("pressure_desired", "load_pressure"), raw_reference="pressure"),
    FigureSpec("valve_tracking", "Valve position: desired and actual", "valve position $x_v$",
               (("valve_desired", r"desired $x_{4d}$"), ("valve_position", "actual $x_v$")), "Figs. 4.4, 6.4, 6.9",
               error=("valve_desired", "valve_position")),
    FigureSpec("lyapunov", "Weighted error terms of $V_1$ (divided by $\\rho_4$)", "$V_1$ terms",
               (("lyapunov_e3_term", r"$\frac{\rho_3}{\rho_4}\,e_3^2/2$"), ("lyapunov_e4_term", r"$e_4^2/2$")),
               "Fig. 4.5"),
    FigureSpec("lyapunov", "Lyapunov function $V_1$", "$V_1$", (("lyapunov", "$V_1$"),), "Fig. 4.5"),
    FigureSpec("u_terms", "Terms of the control input $u$ (eq. 3.60)", "terms of $u$",
               (("u_term_x4_tau", r"$\frac{\tau}{K}\,\frac{x_4}{\tau}$"),
                ("u_term_x4d_dot", r"$\frac{\tau}{K}\,\dot{x}_{4d}$"),
                ("u_term_k4e4", r"$-\frac{\tau}{K}\,k_4 e_4$"),
                ("u_term_cross", r"$-\frac{\tau}{K}\,\frac{\rho_3}{\rho_4}\gamma g_3' e_3$")),
               "Fig. 4.6", required=(), kind="u_terms"),
    FigureSpec("gamma_hat", r"Adaptive estimates $\hat{\gamma}_u$ and $\hat{\gamma}_l$", r"$\hat{\gamma}$",
               (("gamma_hat_upper", r"$\hat{\gamma}_u$ ($x_4 \geq 0$)"), ("gamma_hat_lower", r"$\hat{\gamma}_l$ ($x_4 < 0$)")),
               "Figs. 6.6, 6.7, 6.18", required=(), controllers=("adaptive_backstepping",), whole_record=True,
               kind="gamma"),
    FigureSpec("gamma_hat", r"Adaptive estimate $\hat{\gamma}$", r"$\hat{\gamma}$", (("gamma_hat", r"$\hat{\gamma}$"),),
               "Fig. 6.5", controllers=("adaptive_backstepping",), whole_record=True, kind="gamma"),
    FigureSpec("phase", "Supervisor phase (0: position regulation, 1: tracking)", "phase",
               (("phase", "phase"),), "C code supervisor", step=True, whole_record=True, varying=True),
    FigureSpec("friction_velocity", "Friction-velocity relation", "friction $F_f$",
               (("load_pressure", ""), ("position", "")), "Figs. 2.2, 2.5, 4.12, 6.15",
               plant="detailed", kind="friction"),
)

#: what a signal is called on an axis (the figures' own labels; others by their name)
SIGNAL_NAMES = {"command": "control input $u$", "valve_position": "valve position $x_v$",
                "load_pressure": "load pressure $P_L$", "position": "piston position $x_1$",
                "velocity_true": "piston velocity $x_2$", "velocity_estimate": r"velocity estimate $\hat{x}_2$",
                "force": "force $F$", "force_estimate": r"force estimate $\hat{F}$", "reference": "reference $r$",
                "pressure_desired": r"desired pressure $x_{3d}$", "valve_desired": r"desired valve position $x_{4d}$",
                "friction": "friction $F_f$", "flow": "flow $Q_L$"}


def signal_name(sig: str) -> str:
    if sig in SIGNAL_NAMES:
        return SIGNAL_NAMES[sig]
    if sig.endswith("_true") and sig[:-5] in SIGNAL_NAMES:
        return SIGNAL_NAMES[sig[:-5]] + " (true)"
    return sig.replace("_", " ")


#: symbols of the signals that appear in error panels
SYMBOLS = {"pressure_desired": r"x_{3d}", "load_pressure": r"P_L", "valve_desired": r"x_{4d}",
           "valve_position": r"x_v", "reference": "r", "force": "F", "position": "x_1",
           "force_estimate": r"\hat{F}", "load_force": r"F_{load}"}


# ---------------------------------------------------------------- choosing figures


def _fits(spec: FigureSpec, run: Run) -> bool:
    if spec.plant is not None and run.plant_model != spec.plant and run.kind != "measured":
        return False
    if spec.kind == "friction" and run.kind == "measured" and not run.plant_model:
        pass  # a measured run: friction from the rig's data with the default (or imported) params
    if spec.only_for is not None and run.reference_quantity != spec.only_for:
        return False
    if spec.controllers is not None and run.controller not in spec.controllers:
        return False
    if spec.kind == "friction" and run.hi - run.lo < 64:
        return False  # no acceleration from a handful of samples
    needed = spec.needed()
    if spec.varying:
        for s in needed:
            if s not in run:
                return False
            v = run.read(s, _whole(spec, [run]))
            finite = v[np.isfinite(v)]
            if finite.size < 2 or finite.min() == finite.max():
                return False
    if needed:
        return run.has(*needed)
    return any(s in run for s, _ in spec.signals)


def select(runs: list[Run]) -> list[FigureSpec]:
    """The figures every run can draw, in table order; the first fitting alternative per name."""
    chosen: dict[str, FigureSpec] = {}
    for spec in FIGURES:
        if spec.name not in chosen and all(_fits(spec, r) for r in runs):
            chosen[spec.name] = spec
    return list(chosen.values())


# ---------------------------------------------------------------- drawing helpers


def _wrap(text: str) -> str:
    return "\n".join(textwrap.wrap(text, TITLE_WIDTH, break_long_words=False, break_on_hyphens=False)) or text


#: wrapped lines of the verdict in a figure's title: its reasons are whole clauses (``; ``),
#: kept while they fit (the first always, in full); the rest are counted (``hydroservo show``)
VERDICT_LINES = 3


def _verdict(text: str) -> str:
    clauses = text.split("; ")

    def kept(n: int) -> str:
        left = len(clauses) - n
        more = f"[+{left} more in hydroservo show]".replace(" ", "\u00a0")  # one piece: never wrapped apart
        return "; ".join(clauses[:n]) + (f"; {more}" if left else "")

    for n in range(len(clauses), 1, -1):
        if len(textwrap.wrap(kept(n), TITLE_WIDTH, break_long_words=False, break_on_hyphens=False)) <= VERDICT_LINES:
            return kept(n)
    return kept(1)


def _title(title: str, runs: list[Run]) -> str:
    """The figure's title, the run(s) and a single run's verdict, each wrapped, never cut (the
    verdict to the clauses that fit in ``VERDICT_LINES``, and how many more there are)."""
    which = runs[0].label if len(runs) == 1 else " vs ".join(r.label for r in runs)
    line = f"{title}\n" + _wrap(which)
    if len(runs) == 1 and runs[0].verdict:
        line += "\n" + _wrap(_verdict("verdict: " + units.in_text(runs[0].verdict)))
    return line


def _tick_formatter() -> ScalarFormatter:
    """Plain tick labels: no offset ("+1.2e6") and no exponent ("x10^6") text; the values are
    in display units (``scale``), whose unit the axis label carries."""
    f = ScalarFormatter(useOffset=False)
    f.set_scientific(False)
    return f


def _style(ax) -> None:
    ax.grid(True, linewidth=0.5, alpha=0.6)
    ax.xaxis.set_major_formatter(_tick_formatter())
    ax.yaxis.set_major_formatter(_tick_formatter())


def _magnitude(arrays) -> float:
    """The largest finite |value| of the arrays (0.0 if none)."""
    m = 0.0
    for a in arrays:
        a = np.asarray(a, dtype=np.float64)
        if a.size:
            v = np.nanmax(np.abs(np.where(np.isfinite(a), a, np.nan))) if np.isfinite(a).any() else 0.0
            m = max(m, float(v))
    return m


def scale(unit: str, magnitude: float, of: str | None = None) -> tuple[str, float]:
    """(unit text of an axis, factor from SI): the display unit of hydrocli.core.units
    (``magnitude`` [SI], the axis's largest |value|, picks N or kN; ``of``, the signal's name,
    a unit by name: a valve position in µm); a value still far from 1
    in it (below 0.01 or from 10^4 up) gets a power of ten in the unit, e.g. ``10^-6 Pa^0.5/(m s)``,
    so no tick label needs an exponent."""
    shown, k = units.shown(unit, magnitude, of)
    shown = units.powers(shown)
    m = magnitude * k
    if m > 0 and math.isfinite(m) and (m < 1e-2 or m >= 1e4):
        p = 3 * math.floor(math.log10(m) / 3)
        k *= 10.0 ** -p
        shown = f"$10^{{{p}}}$ {shown}" if shown not in ("", "-", "1") else f"$10^{{{p}}}$"
    return shown or "-", k



def new_figure(title: str, runs: list[Run], panels: int = 1, size=FIG_SIZE):
    """A figure with ``panels`` stacked axes sharing x (the first 3 times taller)."""
    fig = Figure(figsize=(size[0], size[1] + (1.4 if panels > 1 else 0.0)))
    if panels == 1:
        axes = [fig.add_subplot()]
    else:
        gs = fig.add_gridspec(panels, 1, height_ratios=[3] + [1] * (panels - 1))
        axes = [fig.add_subplot(gs[0])]
        axes += [fig.add_subplot(gs[i], sharex=axes[0]) for i in range(1, panels)]
    axes[0].set_title(_title(title, runs), fontsize=10, pad=12)
    for ax in axes:
        _style(ax)
    return fig, axes


def _unit(runs: list[Run], signal: str) -> str:
    for r in runs:
        u = r.units.get(signal, "")
        if u:
            return u
    return "-"


def _flat(doc, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for k, v in doc.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def _overrides(run: Run) -> list[str]:
    """The run's command-line overrides (``KEY=VALUE``), [] if it stored none."""
    try:
        v = json.loads(str(run.attrs.get("overrides", "[]")))
    except ValueError:
        return []
    return [str(o) for o in v] if isinstance(v, list) else []


def _value_text(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value_text(x) for x in v) + "]"
    return "-" if v is None else str(v)


def legend_names(runs: list[Run]) -> list[str]:
    """One legend entry per run: the settings of its resolved config that differ between the
    runs, ``k3 = 500, rate = 1000`` (at most ``LEGEND_KEYS``, the overridden ones first, by
    their last key part, or more where that is ambiguous; name and description left out);
    ``measured: NAME`` and ``sim: NAME`` when runs of both kinds are drawn; the run's label
    when nothing differs or for a single run."""
    if len(runs) < 2:
        return [r.label for r in runs]
    flats = [{k: v for k, v in _flat(r.config()).items() if v != {}} for r in runs]  # (an empty params: {})
    keys = list(dict.fromkeys(k for f in flats for k in f))
    for r, f in zip(runs, flats):  # a parameter one run overrode: the value the other one ran with
        for k in keys:
            name = _param_name(k)
            if name and k not in f:
                f[k] = float(getattr(r.params, name))
    differ = [k for k in keys if len({repr(f.get(k)) for f in flats}) > 1 and k not in ("name", "description")]
    given = {o.split("=", 1)[0].strip() for r in runs for o in _overrides(r)}
    named = sorted(differ, key=lambda k: not any(k == g or k.endswith("." + g) for g in given))
    shown = named[:LEGEND_KEYS]
    short = {}
    for k in shown:
        parts = k.split(".")
        n = 1
        while n < len(parts) and sum(1 for o in shown if o.split(".")[-n:] == parts[-n:]) > 1:
            n += 1
        short[k] = ".".join(parts[-n:])
    if len({r.kind for r in runs}) > 1:   # measured against sim: their configs differ everywhere
        out = [f"{r.kind}: {r.name}" for r in runs]
        return out if len(set(out)) == len(out) else [f"{r.kind}: {r.label}" for r in runs]
    out = []
    for r, f in zip(runs, flats):
        bits = [f"{short[k]} = {_value_text(f.get(k))}" + _param_unit(k) for k in shown]
        while len(bits) > 1 and len(", ".join(bits)) > LEGEND_CHARS:
            bits.pop()
        if len(bits) < len(named):
            bits.append(f"+{len(named) - len(bits)} more")
        out.append(", ".join(bits) if bits else r.label)
    if len(set(out)) < len(out):   # the configs do not tell them apart: the runs' own labels
        out = [f"{o} ({r.short_id})" if o != r.label else o for o, r in zip(out, runs)]
    return out


def _param_name(key: str) -> str:
    """The plant parameter a flattened config key sets (``plant.params.k``: ``k``), or ''."""
    name = key[len("plant.params."):] if key.startswith("plant.params.") else ""
    return name if name in PlantParams.names() else ""


def _param_unit(key: str) -> str:
    """' N/m' after a plant parameter's value in a legend (SI, as stored), '' for other keys."""
    name = _param_name(key)
    unit = PlantParams.unit(name) if name else ""
    return f" {unit}" if unit and unit != "1" else ""


def default_window(run: Run) -> tuple[float, float] | None:
    """The window a time figure of ``run`` shows without ``--window``: the last
    ``DEFAULT_PERIODS`` periods of a sine or square reference (``DEFAULT_SECONDS`` for any
    other) within the settled window; None when the settled window is no longer than that."""
    ref = run.config().get("reference") or {}
    f = ref.get("frequency") if isinstance(ref, dict) else None
    periodic = isinstance(ref, dict) and ref.get("kind") in ("sine", "square")
    span = DEFAULT_PERIODS / float(f) if periodic and isinstance(f, (int, float)) and f > 0 else DEFAULT_SECONDS
    t = run.t_all
    t0, t1 = float(t[run.lo]), float(t[run.hi - 1])
    if t1 - t0 <= 1.05 * span:
        return None
    return (t1 - span, t1)


def _line(ax, t, y, **kw):
    """A trace, min/max decimated.  A trace with ``BAND_SAMPLES`` or more samples per bucket
    (a long run) is drawn as its envelope: the band between each bucket's minimum and maximum,
    edged with the line's width, which is what the decimated zigzag would paint, at a fraction
    of the rasterising cost; an empty line of the same style is the legend's handle."""
    td, yd = decimate(t, y, BUCKETS)
    if y.size < BAND_SAMPLES * BUCKETS or kw.get("drawstyle", "default") != "default":
        return ax.plot(td, yd, **kw)[0]
    proxy = ax.plot([], [], **kw)[0]
    m = yd.size // 2 * 2
    tb = 0.5 * (td[0:m:2] + td[1:m:2])
    lo, hi = np.fmin(yd[0:m:2], yd[1:m:2]), np.fmax(yd[0:m:2], yd[1:m:2])
    color = proxy.get_color()
    ax.fill_between(tb, lo, hi, facecolor=color, edgecolor=color, linewidth=proxy.get_linewidth(),
                    alpha=kw.get("alpha"), zorder=proxy.get_zorder(), label="_band")
    return proxy


def _legend(fig, ax) -> None:
    """The legend below the axes, where the thesis puts its "measured: ---, modeled: - - -"."""
    handles = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
    if len(handles) > 1:
        fig.legend(handles=handles, fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 0.005),
                   ncols=2 if len(handles) <= 4 else 3, frameon=False)


def _one_axes(spec: FigureSpec, runs: list[Run]):
    """(figure, its one axes, the runs' legend names) of a one-axes figure of ``spec``."""
    fig, (ax,) = new_figure(spec.title, runs)
    return fig, ax, legend_names(runs)


def _time_labels(fig, ax, ylabel: str) -> Figure:
    """A one-axes time figure finished: time on x, ``ylabel`` (with its unit) on y, the legend."""
    ax.set_xlabel("time $t$ [s]")
    ax.set_ylabel(ylabel)
    _legend(fig, ax)
    return fig


def _layout(fig) -> None:
    """Fixed margins from what the figure holds (title lines, legend rows, stacked panels):
    constrained layout measures every text on each save and costs more than the lines do."""
    if fig.get_layout_engine() is not None:
        return
    h = fig.get_figheight()
    axes = fig.axes
    title = axes[0].get_title() if axes else ""
    lines = title.count("\n") + 1 if title else 0
    rows = 0
    for leg in fig.legends:
        n = len(leg.get_texts())
        rows += -(-n // max(leg._ncols, 1))
    top_in = 0.25 + 0.19 * lines
    bottom_in = 0.55 + (0.2 * rows + 0.1 if rows else 0.0)
    fig.subplots_adjust(left=0.14, right=0.96, top=1 - top_in / h, bottom=bottom_in / h,
                        hspace=0.12 if len(axes) > 1 else 0.2)


def _with_truth(run: Run, sig: str) -> bool:
    """Draw ``sig``'s truth next to it: a sim run whose measured channel differs from the truth."""
    true = f"{sig}_true"
    if run.origins.get(sig) != "measured" or true not in run:
        return False
    # ideal sensors log the truth itself, sample for sample; quantisation shows at once
    return not np.array_equal(run.head(sig), run.head(true))


# ---------------------------------------------------------------- time figures


def _traces(spec: FigureSpec, runs: list[Run]) -> list[tuple[str, str]]:
    traces = [(s, lab) for s, lab in spec.signals if all(s in r for r in runs)]
    if spec.reference is not None and any(r.reference_quantity == spec.reference for r in runs):
        traces = [("reference", "desired $r$")] + [(s, lab if " " in lab else f"actual {lab}") for s, lab in traces]
    if spec.raw_reference is not None and any(r.reference_quantity == spec.raw_reference for r in runs):
        traces = traces + [("reference", "reference $r$ (raw)")]
    return traces


def _error_pair(spec: FigureSpec, runs: list[Run]) -> tuple[str, str] | None:
    if spec.error is not None:
        return spec.error
    if spec.reference is not None and all(r.reference_quantity == spec.reference for r in runs):
        actual = next((s for s, _ in spec.signals if all(s in r for r in runs)), None)
        return ("reference", actual) if actual else None
    return None


def _time_figure(spec: FigureSpec, runs: list[Run]) -> Figure:
    err = _error_pair(spec, runs)
    fig, axes = new_figure(spec.title, runs, panels=2 if err else 1)
    ax = axes[0]
    multi_run = len(runs) > 1
    names = legend_names(runs)
    traces = _traces(spec, runs)
    multi_sig = len(traces) > 1
    whole = _whole(spec, runs)

    def drawn(run: Run, sig: str) -> bool:
        return sig != "reference" or run.reference_quantity in (spec.reference, spec.raw_reference)

    named = traces[-1][0] if traces[-1][0] != "reference" else traces[0][0]
    unit = _unit(runs, named)
    shown, k = scale(unit, _magnitude(run.read(sig, whole) for run in runs for sig, _ in traces
                                      if sig in run and drawn(run, sig)), of=named)
    t_lo, t_hi = np.inf, -np.inf
    for i, run in enumerate(runs):
        t = run.read("t", whole)
        t_lo, t_hi = min(t_lo, float(t[0])), max(t_hi, float(t[-1]))
        for j, (sig, lab) in enumerate(traces):
            if not drawn(run, sig):
                continue
            y = run.read(sig, whole)
            raw = sig == "reference" and "raw" in lab
            style = ":" if raw else LINE_STYLES[(i if multi_run else j) % len(LINE_STYLES)]
            color = f"C{i % 10}" if multi_run else f"C{j % 10}"
            label = f"{lab}, {names[i]}" if multi_run and multi_sig else (names[i] if multi_run else lab)
            truth = sig != "reference" and _with_truth(run, sig)
            if truth:
                label += " (measured)"
            _line(ax, t, y * k, linestyle=style, color=color, linewidth=1.0 if raw else 1.2, label=label,
                  drawstyle="steps-post" if spec.step else "default", zorder=2.5 - 0.1 * j)
            if truth:
                # the truth wide and light underneath, the measured trace on top of it
                _line(ax, t, run.read(f"{sig}_true", whole) * k, linestyle="-", color="0.55", linewidth=2.4,
                      alpha=0.6, label=f"{lab.replace('actual ', '')} true (sim)" + (f", {names[i]}" if multi_run
                                                                                      else ""), zorder=1.9)
    if t_hi > t_lo:
        ax.set_xlim(t_lo, t_hi)
    ax.set_ylabel(f"{spec.ylabel} [{shown}]")
    if err:
        d, a = err
        eax = axes[1]
        errors = [(i, run, run.read(d, whole) - run.read(a, whole)) for i, run in enumerate(runs) if run.has(d, a)]
        eunit, ek = scale(_unit(runs, a), _magnitude(e for _, _, e in errors), of=a)
        for i, run, e in errors:
            _line(eax, run.read("t", whole), e * ek, color=f"C{i % 10}" if multi_run else "C3",
                  linewidth=1.0, linestyle=LINE_STYLES[i % len(LINE_STYLES)], label="_error")
        eax.axhline(0.0, color="0.3", linewidth=0.6)
        eax.set_ylabel(f"${SYMBOLS.get(d, d)} - {SYMBOLS.get(a, a)}$ [{eunit}]", fontsize=9)
        eax.set_xlabel("time $t$ [s]")
        ax.tick_params(labelbottom=False)
    else:
        ax.set_xlabel("time $t$ [s]")
    _legend(fig, ax)
    return fig


def _u_terms_figure(spec: FigureSpec, runs: list[Run]) -> Figure:
    """The terms of u (eq. 3.60), their sum (the unclipped law) and the command u as applied
    (clipped to the command limit), one axes (thesis Fig. 4.6)."""
    fig, ax, names = _one_axes(spec, runs)
    for i, run in enumerate(runs):
        t = run.read("t")
        ls = LINE_STYLES[i % len(LINE_STYLES)]
        suffix = f", {names[i]}" if len(runs) > 1 else ""
        total = None
        for j, (sig, lab) in enumerate(spec.signals):
            if sig in run:
                y = run.read(sig)
                total = y.copy() if total is None else total + y
                _line(ax, t, y, color=f"C{j}", linestyle=ls, linewidth=1.0, label=lab + suffix, zorder=3)
        if total is not None and run.has(*(s for s, _ in spec.signals)):
            _line(ax, t, total, color="0.55", linestyle=ls, linewidth=2.6, alpha=0.7,
                  label=r"sum: the law's $u$" + suffix, zorder=2)
        if "command" in run:
            _line(ax, t, run.read("command"), color="black", linestyle=(0, (3, 2)), linewidth=0.9,
                  label=r"$u$ applied (clipped)" + suffix, zorder=2.5)
        ax.set_xlim(float(t[0]), float(t[-1]))
    return _time_labels(fig, ax, f"{spec.ylabel} [V]")


def _whole(spec: FigureSpec, runs: list[Run]) -> bool:
    """Whether a figure draws the whole record: a history (``whole_record``), unless a window
    was asked for (``plot --window``)."""
    return spec.whole_record and not any(r.window_given for r in runs)


def _gamma_figure(spec: FigureSpec, runs: list[Run]) -> Figure:
    """gamma_hat histories with the plant's own gamma = Cv/Ch and the projection bounds."""

    fig, ax, names = _one_axes(spec, runs)
    whole = _whole(spec, runs)
    shown, k = scale(_unit(runs, spec.signals[0][0]),
                     _magnitude([[r.params.gamma for r in runs]] + [run.read(sig, whole) for run in runs
                                                                     for sig, _ in spec.signals if sig in run]))
    for i, run in enumerate(runs):
        t = run.read("t", whole)
        ls = LINE_STYLES[i % len(LINE_STYLES)]
        suffix = f", {names[i]}" if len(runs) > 1 else ""
        for j, (sig, lab) in enumerate(spec.signals):
            if sig in run:
                _line(ax, t, run.read(sig, whole) * k, color=f"C{(i if len(runs) > 1 else j) % 10}", linestyle=ls,
                      linewidth=1.2, label=lab + suffix)
        g = run.params.gamma * k
        ax.axhline(g, color="black", linewidth=0.9, linestyle=ls, label=r"plant $\gamma = C_v/C_h$" + suffix)
        ax.set_xlim(float(t[0]), float(t[-1]))
    # the scale of the estimates and gamma; a projection bound far off it is named, not drawn
    lo, hi = ax.dataLim.y0, ax.dataLim.y1
    pad = 0.1 * (hi - lo) if hi > lo else 0.05 * abs(hi) + 1.0
    ax.set_ylim(lo - pad, hi + pad)
    for i, run in enumerate(runs):
        bounds = adaptation_bounds(run)
        if bounds is None:
            continue
        bounds = [b * k for b in bounds]
        inside = [b for b in bounds if lo - pad <= b <= hi + pad]
        for b in inside:
            ax.axhline(b, color="0.5", linewidth=0.8, linestyle=(0, (4, 2)),
                       label=("projection bound" + ("s " if len(inside) > 1 else " ")
                              + " and ".join(f"{v:.3g}" for v in inside)) if b == inside[0] else "_bound")
        off = [b for b in bounds if b not in inside]
        if off:
            ax.plot([], [], color="0.5", linewidth=0.8, linestyle=(0, (4, 2)),
                    label="projection bound" + ("s " if len(off) > 1 else " ")
                    + " and ".join(f"{b:.3g}" for b in off) + " (off scale)")
    return _time_labels(fig, ax, f"{spec.ylabel} [{shown}]")


def _friction_figure(spec: FigureSpec, runs: list[Run]) -> Figure:
    """Estimated friction against velocity, lighter, and the model curve, darker (thesis Fig. 2.5)."""
    fig, ax, names = _one_axes(spec, runs)
    multi_run = len(runs) > 1
    v_max = 0.0
    data = []
    for run in runs:
        t, x1, v, a, source = friction_kinematics(run, "true" if "velocity_true" in run else "measured")
        data.append((v, estimate_friction(x1, a, run.read("load_pressure"), run.params, run.spring), source))
    v_unit, kv = units.shown("m/s")
    f_unit, kf = scale("N", max(_magnitude([Ff]) for _, Ff, _ in data))
    for i, (v, Ff, source) in enumerate(data):
        step = max(1, v.size // MAX_POINTS)
        v_max = max(v_max, float(np.nanmax(np.abs(v))))
        label = f"estimated ({source})" + (f", {names[i]}" if multi_run else "")
        v, Ff = v * kv, Ff * kf
        if step == 1:
            ax.plot(v, Ff, linestyle=LINE_STYLES[i % len(LINE_STYLES)], linewidth=3.0,
                    color=f"C{i % 10}", alpha=0.35, solid_capstyle="round", label=label)
        else:  # a long record: every step-th sample as a point (a line would join far-apart samples)
            ax.plot(v[::step], Ff[::step], linestyle="none", marker=".", markersize=2.5, color=f"C{i % 10}",
                    alpha=0.35, label=label + f", every {step}th sample")
    v_max = max(1.1 * v_max, 4.0 * max(r.params.v_stick for r in runs))
    drawn: list[tuple] = []
    for i, run in enumerate(runs):
        p = run.params
        key = (p.Fs_pos, p.Fs_neg, p.Fk_pos, p.Fk_neg, p.f_str, p.v_str, p.f_v, p.v_stick)
        if key in drawn:
            continue
        drawn.append(key)
        vv, Ff_model = model_friction_curve(p, v_max)
        ax.plot(vv * kv, Ff_model * kf, color="black", linewidth=1.0, linestyle=LINE_STYLES[i % len(LINE_STYLES)],
                label="model" + (f", {names[i]}" if multi_run and len(drawn) > 1 else ""))
    ax.set_xlim(-v_max * kv, v_max * kv)
    ax.axhline(0.0, color="0.3", linewidth=0.6)
    ax.axvline(0.0, color="0.3", linewidth=0.6)
    ax.set_xlabel(f"piston velocity $x_2$ [{v_unit}]")
    ax.set_ylabel(f"{spec.ylabel} [{f_unit}]")
    ax.legend(fontsize=8, loc="upper left")
    return fig


_DRAW = {"time": _time_figure, "friction": _friction_figure, "u_terms": _u_terms_figure, "gamma": _gamma_figure}


def _common(runs: list[Run]) -> list[FigureSpec]:
    """The figures every run can draw; PlotError if there are no runs or no such figure."""
    if not runs:
        raise PlotError("no runs to plot")
    specs = select(runs)
    if not specs:
        names = ", ".join(r.label for r in runs)
        raise PlotError(f"runs {names} have no figure in common (different signals or plant models)")
    return specs


def build_figures(runs: list[Run]) -> list[tuple[str, Figure]]:
    """(file stem, figure) for every figure the runs have in common; PlotError if none."""
    return [(spec.name, _DRAW[spec.kind](spec, runs)) for spec in _common(runs)]


def save(figures: list[tuple[str, Figure]], out_dir: Path, fmt: str) -> list[Path]:
    """Write (stem, figure) pairs as ``<out_dir>/<stem>.<fmt>``; returns the files."""
    if fmt not in FORMATS:
        raise PlotError(f"format {fmt!r}: unsupported (allowed: {', '.join(FORMATS)})")
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PlotError(f"{out_dir}: cannot create the output folder ({exc.strerror})") from None
    written = []
    for name, fig in figures:
        target = out_dir / f"{name}.{fmt}"
        _layout(fig)
        try:
            # fixed margins (_layout): no second, tight-bbox draw; PNG at zlib level 1 (the
            # default 6 costs a quarter of a figure's time for 15 % smaller files)
            fig.savefig(target, format=fmt, dpi=PNG_DPI,
                        **({"pil_kwargs": {"compress_level": 1}} if fmt == "png" else {}))
        except OSError as exc:
            raise PlotError(f"{target}: cannot write ({exc.strerror})") from None
        written.append(target)
    return written


#: a run this long (samples in its window) or longer is drawn by one process (its signals
#: are read once, while a second core checks the file's checksum); a shorter one by up to
#: ``WORKERS`` processes, each taking the next figure
LONG_SAMPLES = 1_000_000
WORKERS = 2
#: fewer figures than this are drawn in the calling process only (a fork would not pay)
MIN_PARALLEL_FIGURES = 4


def _reads(spec: FigureSpec) -> set[str]:
    """The signals a figure may read (for the cache's plan; a name too many costs nothing)."""
    names = {s for s, _ in spec.signals} | {f"{s}_true" for s, _ in spec.signals} | {"reference"}
    names |= set(spec.error or ())
    if spec.kind == "u_terms":
        names.add("command")
    if spec.kind == "friction":
        names |= {"position", "load_pressure", "velocity_true"}
    return names


def _draw_and_save(spec: FigureSpec, runs: list[Run], out_dir: Path, fmt: str) -> Path:
    return save([(spec.name, _DRAW[spec.kind](spec, runs))], out_dir, fmt)[0]


def _take(counter, n: int):
    """The indices of the figures this process draws: each the next one nobody has taken."""
    while True:
        with counter.get_lock():
            i = counter.value
            counter.value += 1
        if i >= n:
            return
        yield i


def _worker(specs, runs, out_dir, fmt, counter, conn) -> None:
    """A forked drawer: takes the next undrawn figure until none is left; sends (index, path)
    or ("error", message) and, last, None."""
    try:
        for i in _take(counter, len(specs)):
            conn.send((i, str(_draw_and_save(specs[i], runs, out_dir, fmt))))
    except PlotError as exc:
        conn.send(("error", str(exc)))
    except BaseException as exc:  # noqa: BLE001 - reported by the parent, which raises
        import traceback

        conn.send(("crash", "".join(traceback.format_exception(exc)).strip()))
    finally:
        conn.send(None)
        conn.close()


def _draw_parallel(specs, runs, out_dir, fmt, n) -> list[Path]:
    """Draw ``specs`` in this process and ``n - 1`` forked ones, each taking the next figure."""
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    counter = ctx.Value("i", 0)
    try:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PlotError(f"{out_dir}: cannot create the output folder ({exc.strerror})") from None
    kids = []
    for _ in range(n - 1):
        recv, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_worker, args=(specs, runs, out_dir, fmt, counter, send), daemon=True)
        proc.start()
        send.close()
        kids.append((proc, recv))
    done: dict[int, Path] = {}
    problem: tuple[str, str] | None = None
    try:
        for i in _take(counter, len(specs)):
            done[i] = _draw_and_save(specs[i], runs, out_dir, fmt)
    finally:
        for proc, recv in kids:
            try:
                while (msg := recv.recv()) is not None:
                    if msg[0] in ("error", "crash"):
                        problem = problem or msg
                    else:
                        done[msg[0]] = Path(msg[1])
            except (EOFError, OSError):
                problem = problem or ("crash", f"a drawing process died (exit code {proc.exitcode})")
            proc.join()
            recv.close()
    if problem is not None:
        if problem[0] == "error":
            raise PlotError(problem[1])
        raise RuntimeError(problem[1])
    missing = [specs[i].name for i in range(len(specs)) if i not in done]
    if missing:
        raise RuntimeError(f"figures not drawn: {', '.join(missing)}")
    return [done[i] for i in range(len(specs))]


def check_out_dir(out_dir: Path) -> None:
    """PlotError (one line) if ``out_dir`` exists and is not a folder."""
    p = Path(out_dir)
    if p.exists() and not p.is_dir():
        raise PlotError(f"--out {p}: exists and is not a folder (figures go into a folder; give a new "
                        "or existing folder)")


def load_runs(paths: list[Path], window: tuple[float, float] | None = None) -> list[Run]:
    """The runs to draw, over ``window`` [s], or by default over the ``default_window`` (the last
    periods of the reference; a run too short for one: its settled window) that ends first
    among the runs', which every run shares where it holds it (the first run's own: a 5-s run
    beside a 10-s one was drawn over 0-5 s, the other over 7-10 s, and the curves did not meet)."""
    runs = [load_run(Path(p), window) for p in paths]
    for r in runs:
        r.window_given = window is not None
    if window is None and runs:
        wins = [default_window(r) for r in runs]
        # (each run's default window, or its whole settled window when it is too short for one)
        spans = [wn or (float(r.t_all[r.lo]), float(r.t_all[r.hi - 1])) for wn, r in zip(wins, runs)]
        w = wins[0] if len(runs) == 1 else min(spans, key=lambda e: e[1])
        if w is not None:
            narrowed = []
            for p, r in zip(paths, runs):
                try:
                    narrowed.append(load_run(Path(p), w))
                except RunError:   # a run that does not reach the first one's window: its own
                    narrowed.append(r)
            runs = narrowed
    return runs


def render(paths: list[Path], out_dir: Path, fmt: str, window: tuple[float, float] | None = None,
           workers: int | None = None, vouch=None) -> list[Path]:
    """Write the figures of one run (or an overlay of several) to ``out_dir``.

    ``vouch`` (``analysis.vouch.Vouch``, started) checks the files meanwhile: its metadata
    step is awaited before a file is opened, its checksum step before the figures are
    reported; a damaged file removes the figures drawn and raises PlotError.

    A short run is drawn by up to ``WORKERS`` processes (fork; each takes the next figure),
    a long one (``LONG_SAMPLES``) by this process alone, each signal read once and kept up to
    ``analysis.runs.CACHE_BYTES``; ``workers`` overrides the choice.  Without ``window`` the
    time figures show ``load_runs``'s default (the last ``DEFAULT_PERIODS`` periods)."""

    if fmt not in FORMATS:
        raise PlotError(f"format {fmt!r}: unsupported (allowed: {', '.join(FORMATS)})")
    check_out_dir(out_dir)
    try:
        if vouch is not None:
            vouch.metadata()
        runs = load_runs(paths, window)
        specs = _common(runs)
        if workers is None:
            long = max(r.hi - r.lo for r in runs) >= LONG_SAMPLES
            workers = 1 if long or len(specs) < MIN_PARALLEL_FIGURES else min(WORKERS, cpu_count())
        n = max(1, min(workers, len(specs)))
        if n > 1:
            written = _draw_parallel(specs, runs, out_dir, fmt, n)
        else:
            # one figure at a time: a long run's signals are read per figure and kept only up to
            # analysis.runs.CACHE_BYTES
            uses = [_reads(spec) for spec in specs]
            for r in runs:
                r.plan(uses)
            written = []
            for i, spec in enumerate(specs):
                for r in runs:
                    r.at_step(i)
                written.append(_draw_and_save(spec, runs, out_dir, fmt))
        if vouch is not None:
            try:
                vouch.signals()
            except storage.StoreError:
                for p in written:
                    Path(p).unlink(missing_ok=True)
                raise
    except storage.StoreError as exc:
        raise PlotError(str(exc)) from None
    finally:
        if vouch is not None:
            vouch.close()
    return written


# ---------------------------------------------------------------- analysis figures


def compare_figures(runs: list[Run], signals: list[str],
                    shown_window: tuple[float, float] | None = None) -> list[tuple[str, Figure]]:
    """Per signal: every run in its own colour over the first run's window, and below it the
    difference of each run from the first (on the first run's time base).  The figures show
    ``shown_window`` [s] of it, by default ``default_window`` of the first run."""

    out = []
    ref = runs[0]
    names = legend_names(runs)
    t = ref.read("t")
    w = default_window(ref) if shown_window is None else shown_window
    sel = slice(None) if w is None else slice(int(np.searchsorted(t, w[0], "left")),
                                              int(np.searchsorted(t, w[1], "right")))
    if t[sel].size < 2:
        sel = slice(None)
    t = t[sel]
    for s in signals:
        title = signal_name(s)
        fig, (ax, dax) = new_figure(f"{title[:1].upper()}{title[1:]}: runs compared", runs, panels=2)
        ys = [(ref.read(s) if i == 0 else on_base(ref, run, s))[sel] for i, run in enumerate(runs)]
        unit = _unit(runs, s)
        shown, k = scale(unit, _magnitude(ys), of=s)
        dshown, dk = scale(unit, _magnitude(y - ys[0] for y in ys[1:]), of=s)
        for i, y in enumerate(ys):
            _line(ax, t, y * k, color=f"C{i % 10}", linestyle=LINE_STYLES[i % len(LINE_STYLES)], linewidth=1.1,
                  label=names[i], zorder=2.5 + 0.1 * i)
            if i > 0:
                _line(dax, t, (y - ys[0]) * dk, color=f"C{i % 10}", linestyle=LINE_STYLES[i % len(LINE_STYLES)],
                      linewidth=1.0, label="_diff")
        dax.axhline(0.0, color="0.3", linewidth=0.6)
        ax.set_xlim(float(t[0]), float(t[-1]))
        ax.set_ylabel(f"{signal_name(s)} [{shown}]")
        # the difference panel names the run it is taken from (the legend's name of the first)
        dax.set_ylabel("\n".join(textwrap.wrap(f"minus {names[0]} [{dshown}]", 26, break_long_words=False)),
                       fontsize=8)
        dax.set_xlabel("time $t$ [s]")
        ax.tick_params(labelbottom=False)
        _legend(fig, ax)
        out.append((f"compare_{s}", fig))
    return out


def bode_figure(frf, run: Run, coherence_min: float = 0.9) -> Figure:
    """Magnitude, phase and coherence of a measured FRF, the linearised model's dashed; the
    magnitude in dB re the display units (``hydrocli.core.units``: mm/V, bar/V, ...)."""
    fig, (am, ap, ac) = new_figure(f"Frequency response: {signal_name(frf.output)} / {signal_name(frf.input)}",
                                   [run], panels=3, size=(6.4, 5.6))
    good = frf.coherence >= coherence_min
    u_in, u_out = frf.units
    (s_in, k_in), (s_out, k_out) = units.shown(u_in or "", 1.0), units.shown(u_out or "", 1.0)
    gain = k_out / k_in
    mag = np.abs(frf.H) * gain
    ph = np.degrees(np.unwrap(np.angle(frf.H)))
    am.semilogx(frf.f, 20 * np.log10(mag), color="C0", linewidth=0.6, alpha=0.4, label="_all")
    am.semilogx(np.where(good, frf.f, np.nan), 20 * np.log10(mag), color="C0", linewidth=1.3,
                label=f"from the run (coherence >= {coherence_min:g})")
    ap.semilogx(np.where(good, frf.f, np.nan), ph, color="C0", linewidth=1.3)
    if frf.model is not None:
        am.semilogx(frf.f, 20 * np.log10(np.abs(frf.model) * gain), color="black", linestyle="--", linewidth=1.1,
                    label="linearised model (sampled)")
        mph = np.degrees(np.unwrap(np.angle(frf.model)))
        ap.semilogx(frf.f, mph, color="black", linestyle="--", linewidth=1.1)
        # the data's phase on the model's branch, point by point
        ph = mph + np.degrees(np.angle(frf.H / frf.model))
        ap.lines[0].set_ydata(ph)
    ac.semilogx(frf.f, frf.coherence, color="C2", linewidth=1.0)
    ac.axhline(coherence_min, color="0.4", linewidth=0.6, linestyle=":")
    ac.set_ylim(0, 1.05)
    am.set_ylabel(f"$|H|$ [dB re {s_out or '-'}/{s_in or '-'}]", fontsize=9)
    ap.set_ylabel(r"$\angle H$ [deg]", fontsize=9)
    ac.set_ylabel(r"coherence $\gamma^2$", fontsize=9)
    ac.set_xlabel("frequency $f$ [Hz]")
    for a in (am, ap):
        a.tick_params(labelbottom=False)
    am.legend(fontsize=8, loc="lower left")
    return fig


#: axis labels of common sweep keys
SWEEP_LABELS = {"rate": "loop rate [Hz]", "controller.gains.k3": "pressure gain $k_3$ [1/s]",
                "controller.gains.k4": "valve gain $k_4$ [1/s]", "substeps": "RK4 substeps N"}


def _sweep_label(key: str) -> str:
    return SWEEP_LABELS.get(key) or units.name(key)


def stability_map_figure(cells, keys: list[str], title: str, measured: dict | None = None) -> Figure:
    """The predicted spectral radius over a 1-D or 2-D grid, the boundary rho = 1, and the
    verdict per cell (o stable, x unstable); a measured verdict per cell is boxed when given
    (blue: agrees, magenta: differs)."""
    fig = Figure(figsize=(6.4, 4.6), layout="constrained")
    ax = fig.add_subplot()
    _style(ax)
    ax.set_title(title, fontsize=10, pad=10)
    xs = sorted({c.values[keys[0]] for c in cells})
    if len(keys) == 1:
        rho = [next(c.spectral_radius for c in cells if c.values[keys[0]] == x) for x in xs]
        ax.plot(xs, rho, "o-", color="C0", label="predicted spectral radius")
        ax.axhline(1.0, color="C3", linewidth=1.0, linestyle="--", label=r"$\rho = 1$ (stability boundary)")
        ax.set_xlabel(_sweep_label(keys[0]))
        ax.set_ylabel(r"spectral radius $\rho$ of the sampled loop")
        ax.legend(fontsize=8)
        return fig
    ys = sorted({c.values[keys[1]] for c in cells})
    Z = np.full((len(ys), len(xs)), np.nan)
    for c in cells:
        Z[ys.index(c.values[keys[1]]), xs.index(c.values[keys[0]])] = c.spectral_radius
    from matplotlib.colors import TwoSlopeNorm

    finite = Z[np.isfinite(Z)]
    lo = min(float(finite.min()), 0.99) if finite.size else 0.9
    hi = max(float(finite.max()), 1.01) if finite.size else 1.1
    # one square per grid point, the axes' values as tick labels: an uneven grid (rates 1, 2, 5,
    # 10 kHz) keeps every cell whole and centred on its marker, and no cell reaches past the grid
    ix, iy = np.arange(len(xs)), np.arange(len(ys))
    pc = ax.pcolormesh(np.arange(len(xs) + 1) - 0.5, np.arange(len(ys) + 1) - 0.5, Z, cmap="RdYlGn_r",
                       norm=TwoSlopeNorm(1.0, lo, hi))
    ax.grid(False)
    cb = fig.colorbar(pc, ax=ax, label=r"spectral radius $\rho$ (green: stable, red: unstable)")
    # ticks on both slopes (the default locator sees only the longer one)
    ticks = [v for v in np.round(np.r_[np.linspace(lo, 1.0, 3), np.linspace(1.0, hi, 4)[1:]], 3) if lo <= v <= hi]
    cb.ax.yaxis.set_major_locator(FixedLocator(ticks))
    # the boundary rho = 1 along the cell edges that part a stable cell from an unstable one
    side = np.where(np.isfinite(Z), Z < 1.0, np.nan)
    edges = [([i + 0.5, i + 0.5], [j - 0.5, j + 0.5]) for j in iy for i in ix[:-1]
             if np.isfinite(side[j, i] + side[j, i + 1]) and side[j, i] != side[j, i + 1]]
    edges += [([i - 0.5, i + 0.5], [j + 0.5, j + 0.5]) for j in iy[:-1] for i in ix
              if np.isfinite(side[j, i] + side[j + 1, i]) and side[j, i] != side[j + 1, i]]
    for ex, ey in edges:
        ax.plot(ex, ey, color="black", linewidth=2.0, solid_capstyle="projecting")
    for c in cells:
        x, y = c.values[keys[0]], c.values[keys[1]]
        i, j = xs.index(x), ys.index(y)
        mk = {"stable": "o", "unstable": "x"}.get(c.verdict, "?")
        if mk == "?":
            ax.text(i, j + 0.12, "?", ha="center", va="center", fontsize=9)
        else:
            ax.plot(i, j + 0.12, mk, color="black", markersize=6, markerfacecolor="none")
        if np.isfinite(c.spectral_radius):
            ax.text(i, j - 0.2, f"{c.spectral_radius:.4f}", ha="center", va="center", fontsize=7)
        if measured and (x, y) in measured:
            agree = measured[(x, y)] == c.verdict
            ax.add_patch(Rectangle((i - 0.45, j - 0.45), 0.9, 0.9, fill=False, linewidth=1.5,
                                   edgecolor="C0" if agree else "C6"))
    ax.set_xticks(ix, [f"{v:g}" for v in xs])
    ax.set_yticks(iy, [f"{v:g}" for v in ys])
    ax.set_xlim(-0.5, len(xs) - 0.5)
    ax.set_ylim(-0.5, len(ys) - 0.5)
    ax.set_xlabel(_sweep_label(keys[0]))
    ax.set_ylabel(_sweep_label(keys[1]))
    ax.plot([], [], "o", color="black", markerfacecolor="none", label=r"predicted stable ($\rho < 1$)")
    ax.plot([], [], "x", color="black", label="predicted unstable")
    if edges:
        ax.plot([], [], color="black", linewidth=2.0, label=r"boundary $\rho = 1$")
    if measured:
        ax.plot([], [], "s", color="C0", markerfacecolor="none", markeredgewidth=1.5, label="measured agrees")
        ax.plot([], [], "s", color="C6", markerfacecolor="none", markeredgewidth=1.5, label="measured disagrees")
    fig.legend(*ax.get_legend_handles_labels(), fontsize=8, loc="outside lower center", ncols=3, frameon=False)
    return fig


def legend_above(ax, ncol: int) -> None:
    """The legend in one row at the top of ``ax``, in headroom added above its curves (a trace
    that fills the axes, a sine, leaves no corner for it)."""
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + 0.3 * (hi - lo))
    ax.legend(fontsize=7, loc="upper center", ncol=ncol, frameon=False)


def identify_figures(run: Run, ident) -> list[tuple[str, Figure]]:
    """Residuals of each least-squares fit against time, and the friction curve: the estimate
    from the data, the run's model curve and the identified curve."""

    out = []
    for part, (t, r) in ident.residuals.items():
        fig, (ax,) = new_figure(f"Identification residuals: {part}", [run])
        # (the mechanics' residual is a force; the hydraulics' the displaced volume A*(x1(b) - x1(a))
        # of each window, the integrated compressibility equation's left side: in mm^3)
        shown, k = scale("N", _magnitude([r])) if part == "mechanics" else ("mm$^3$", 1e9)
        ax.plot(t, np.asarray(r) * k, ".", markersize=1.5, color="C0", label="_r")
        ax.axhline(0.0, color="0.3", linewidth=0.6)
        ax.set_xlabel("time $t$ [s]")
        ax.set_ylabel(f"residual [{shown}]" if part == "mechanics" else
                      f"residual of the displaced volume $A \\Delta x_1$ [{shown}]")
        out.append((f"identify_residuals_{part}", fig))
    if "position" in run and "load_pressure" in run:
        by = {e.name: e.value for e in ident.estimates}
        fitted = {k: by[k] for k in ("m", "k", "F_offset", "Fk_pos", "Fk_neg", "f_str", "v_str", "f_v") if k in by}
        if "v_str" not in fitted and "f_str" in fitted:
            fitted["v_str"] = 10.0   # one slope over the whole speed range seen
        try:
            P_fit = run.params.replace(**fitted)
        except (ValueError, TypeError):
            P_fit = None
        fig, (ax,) = new_figure("Friction-velocity: data, model and identified", [run])
        t, x1, v, a, src = friction_kinematics(run)
        Ff = estimate_friction(x1, a, run.read("load_pressure"), run.params, run.spring)
        step = max(1, v.size // MAX_POINTS)
        v_unit, kv = units.shown("m/s")
        f_unit, kf = scale("N", _magnitude([Ff]))
        ax.plot(v[::step] * kv, Ff[::step] * kf, color="C0", linewidth=3.0, alpha=0.35,
                label=f"estimated from the data ({src})")
        v_max = max(1.1 * float(np.nanmax(np.abs(v))), 4 * run.params.v_stick)
        vv, Fm = model_friction_curve(run.params, v_max)
        ax.plot(vv * kv, Fm * kf, color="black", linewidth=1.0, label="the run's model")
        if P_fit is not None and isinstance(P_fit, PlantParams):
            vv, Fi = model_friction_curve(P_fit, v_max)
            ax.plot(vv * kv, Fi * kf, color="C3", linewidth=1.0, linestyle="--", label="identified")
        ax.set_xlim(-v_max * kv, v_max * kv)
        ax.set_xlabel(f"piston velocity $x_2$ [{v_unit}]")
        ax.set_ylabel(f"friction $F_f$ [{f_unit}]")
        # (the data's estimate fills the quadrants: a legend in one of them covered the breakaway
        # near v = 0 when the velocities are small)
        legend_above(ax, 3)
        out.append(("identify_friction", fig))
    return out


def overlay_dir(runs_root: Path, run_ids: list[str]) -> Path:
    """Default folder of an overlay: ``<runs>/overlays/<short id>_vs_<short id>...``, never a run's own."""
    stems = [r.split("_", 1)[0] if "_" in r else r for r in run_ids]
    return Path(runs_root) / "overlays" / "_vs_".join(stems)


__all__ = ["PlotError", "FigureSpec", "FIGURES", "FORMATS", "Run", "load_run", "load_runs", "estimate_friction",
           "select", "build_figures", "render", "save", "new_figure", "overlay_dir", "legend_names", "default_window",
           "scale", "signal_name", "check_out_dir", "legend_above"]
