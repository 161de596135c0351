"""Thesis-style figures of stored runs: one quantity per axes, time in s, SI units.

``render(paths, out_dir, fmt)`` writes one file per figure into ``out_dir`` and
returns their paths; ``build_figures(runs)`` makes the same figures in memory
(tests, notebooks).  One run gives the thesis's single-run figures; several runs
are overlaid in the same axes, one line style per run (solid, dashed, dash-dot,
dotted), like the thesis's "measured: ---, modeled: - - -".

The figures are a table, ``FIGURES``: a figure is drawn when every run holds the
signals it needs, so a new figure is one ``FigureSpec`` line.

    file                 signals                                   thesis
    command              u                                         Figs. 2.6, 2.11, 6.10
    valve_position       xv                                        Figs. 2.7, 2.12, 2.16, 2.20, 4.15, 6.11
    load_pressure        PL (and r for pressure tracking)          Figs. 2.8, 2.13, 2.17, 2.21, 4.11, 4.14
    velocity             x2                                        Figs. 2.9, 2.14, 2.18, 2.22, 4.16, 6.13
    position             x1 (and r for position tracking)          Figs. 2.10, 2.15, 2.19, 2.23, 4.17, 6.14
    force                r, F, F_hat (force tracking only)         Figs. 6.3, 6.8, 6.12, 6.16
    pressure_tracking    x3d vs PL                                 Fig. 4.3
    valve_tracking       x4d vs xv                                 Figs. 4.4, 6.4, 6.9, 6.17
    lyapunov             rho3 e3^2 and rho4 e4^2 terms (or V1)     Fig. 4.5
    u_terms              the four terms of u (eq. 3.60), one axes  Fig. 4.6
    gamma_hat            gamma_hat, or gamma_hat_u and _l          Figs. 6.5-6.7, 6.18 (adaptive only)
    phase                supervisor phase, as steps                C code supervisor
    friction_velocity    estimated Ff against the model Ff(v)      Figs. 2.2, 2.5, 4.12, 6.15

Time figures show t >= ``metrics.settle_time`` of each run (the thesis plots
t in [7, 10] s of a 10 s run); with settle_time 0, or a run that ended before
it, the whole record.  The histories gamma_hat and phase always show the whole
record (thesis Fig. 6.6 starts at t = 0, before the supervisor switches).  The friction-velocity figure is drawn for ``detailed``
plants only, from the same window.

matplotlib is imported here only (``hydroservo run`` does not pay for it), on the
Agg backend; figures are ``matplotlib.figure.Figure`` objects, not pyplot's, so no
global figure state is kept.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import yaml  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import ScalarFormatter  # noqa: E402

from hydrocli import store  # noqa: E402
from hydrocli.config import ConfigError, from_yaml_text  # noqa: E402
from hydrocli.friction import friction_curve  # noqa: E402
from hydrocli.params import PARAM_SETS, PlantParams  # noqa: E402

FORMATS = ("png", "pdf", "svg")
#: one line style per overlaid run, in order (thesis: measured ---, modeled - - -)
LINE_STYLES = ("-", "--", "-.", ":")
FIG_SIZE = (6.4, 4.0)   # in
PNG_DPI = 150


class PlotError(Exception):
    """A run that cannot be plotted, or a bad request: one line for the user (exit code 2)."""


# ---------------------------------------------------------------- the figure table


@dataclass(frozen=True)
class FigureSpec:
    """One figure: a file name, the quantity on the y axis, and the signals drawn in it.

    ``signals`` are (signal name, legend label) pairs.  ``required`` are the signals
    every run must hold for the figure to be drawn (None: all of ``signals``; an
    empty tuple: at least one of them); the others are drawn when present in every
    run.  ``reference`` names the reference quantity whose r(t) is drawn too when a
    run tracks it; ``only_for`` restricts the figure to runs tracking that quantity,
    ``plant`` to runs of that plant model, ``controllers`` to runs of those
    controllers.  ``whole_record`` draws from t = 0 instead of the settled window
    (histories such as gamma_hat, thesis Figs. 6.5, 6.6).  ``varying`` skips a figure whose
    signals are constant (the supervisor phase of a run without a pre-phase).  Specs sharing a ``name``
    are alternatives: the first one that fits is drawn.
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
    kind: str = "time"          # "time" or "friction"
    varying: bool = False       # draw only when a needed signal takes more than one value

    def needed(self) -> tuple[str, ...]:
        return tuple(s for s, _ in self.signals) if self.required is None else self.required


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("command", "Control input", "control input u", (("command", "u"),), "Figs. 2.6, 2.11, 6.10"),
    FigureSpec("valve_position", "Valve position", "valve position xv", (("valve_position", "xv"),),
               "Figs. 2.7, 2.12, 2.16, 4.15, 6.11"),
    FigureSpec("load_pressure", "Load pressure", "load pressure PL", (("load_pressure", "PL"),),
               "Figs. 2.8, 2.13, 2.17, 4.11, 4.14", reference="pressure"),
    FigureSpec("velocity", "Piston velocity", "piston velocity x2",
               (("velocity_true", "x2 (true, sim)"), ("velocity_estimate", "x2_hat (controller)")),
               "Figs. 2.9, 2.14, 2.18, 4.16, 6.13", required=()),
    FigureSpec("position", "Piston position", "piston position x1", (("position", "x1"),),
               "Figs. 2.10, 2.15, 2.19, 4.17, 6.14", reference="position"),
    FigureSpec("force", "Force: desired and actual", "force F",
               (("force", "actual F = PL*A - Ff"), ("force_estimate", "estimate k*x1 + m*a")),
               "Figs. 6.3, 6.8, 6.12, 6.16", required=("force",), reference="force", only_for="force"),
    FigureSpec("pressure_tracking", "Load pressure: desired and actual", "load pressure PL",
               (("pressure_desired", "desired x3d"), ("load_pressure", "actual PL")), "Fig. 4.3"),
    FigureSpec("valve_tracking", "Valve position: desired and actual", "valve position xv",
               (("valve_desired", "desired x4d"), ("valve_position", "actual xv")), "Figs. 4.4, 6.4, 6.9"),
    FigureSpec("lyapunov", "Weighted error terms of V1", "V1 terms",
               (("lyapunov_e3_term", "(rho3/rho4)*e3^2/2"), ("lyapunov_e4_term", "e4^2/2")), "Fig. 4.5"),
    FigureSpec("lyapunov", "Lyapunov function V1", "V1", (("lyapunov", "V1"),), "Fig. 4.5"),
    FigureSpec("u_terms", "Terms of the control input u (eq. 3.60)", "terms of u",
               (("u_term_x4_tau", "(tau/K)*x4/tau"), ("u_term_x4d_dot", "(tau/K)*x4d'"),
                ("u_term_k4e4", "-(tau/K)*k4*e4"), ("u_term_cross", "-(tau/K)*(rho3/rho4)*gamma*g3'*e3")),
               "Fig. 4.6", required=()),
    FigureSpec("gamma_hat", "Adaptive estimates gamma_hat_u and gamma_hat_l", "gamma_hat",
               (("gamma_hat_upper", "gamma_hat_u (x4 >= 0)"), ("gamma_hat_lower", "gamma_hat_l (x4 < 0)")),
               "Figs. 6.6, 6.7, 6.18", required=(), controllers=("adaptive_backstepping",), whole_record=True),
    FigureSpec("gamma_hat", "Adaptive estimate gamma_hat", "gamma_hat", (("gamma_hat", "gamma_hat"),),
               "Fig. 6.5", controllers=("adaptive_backstepping",), whole_record=True),
    FigureSpec("phase", "Supervisor phase (0: position regulation, 1: tracking)", "phase",
               (("phase", "phase"),), "C code supervisor", step=True, whole_record=True, varying=True),
    FigureSpec("friction_velocity", "Friction-velocity relation", "friction Ff",
               (("velocity_true", ""), ("load_pressure", ""), ("position", "")), "Figs. 2.2, 2.5, 4.12, 6.15",
               plant="detailed", kind="friction"),
)


# ---------------------------------------------------------------- runs


@dataclass
class Run:
    """A stored run as the figures need it: its signals, plotting window and settings."""

    path: Path
    run_id: str
    name: str
    status: str
    plant_model: str
    controller: str
    reference_quantity: str
    params: PlantParams
    spring: str
    settle_time: float
    signals: dict[str, np.ndarray]   # the whole record
    units: dict[str, str]
    window: np.ndarray               # bool: t >= settle_time (all True if settle_time is 0)

    def data(self, name: str, whole_record: bool = False) -> np.ndarray:
        """Signal ``name`` in the plotting window (or all of it)."""
        return self.signals[name] if whole_record else self.signals[name][self.window]

    @property
    def short_id(self) -> str:
        """The run id's timestamp, e.g. 20261212T081530123Z."""
        return self.run_id.split("_", 1)[0] if "_" in self.run_id else self.run_id

    @property
    def label(self) -> str:
        tag = "" if self.status == "complete" else f" [{self.status}]"
        return f"{self.name} ({self.short_id}){tag}"


def _settings(attrs: dict) -> tuple[PlantParams, str, float]:
    """(plant params, spring mode, settle_time) from the stored resolved config.

    The config is re-validated; if that fails (e.g. a table reference whose CSV has
    moved since the run) the three settings are read from the YAML text directly.
    PlotError if neither works.
    """
    text = str(attrs.get("config", ""))
    try:
        cfg = from_yaml_text(text)
        return cfg.plant.parameters(), cfg.plant.spring, float(cfg.metrics.settle_time)
    except (ConfigError, yaml.YAMLError):
        pass
    try:
        raw = yaml.safe_load(text) or {}
        plant = raw.get("plant") or {}
        P = PARAM_SETS[plant.get("param_set", "thesis_rig")].replace(**(plant.get("params") or {}))
        return P, str(plant.get("spring", "linear")), float((raw.get("metrics") or {}).get("settle_time", 0.0))
    except (yaml.YAMLError, AttributeError, KeyError, TypeError, ValueError) as exc:
        raise PlotError(f"the stored config cannot be read ({type(exc).__name__}: {exc})".splitlines()[0]) from None


def load_run(path: Path) -> Run:
    """Read a run file for plotting; PlotError if it is unreadable or holds no signals."""
    path = Path(path)
    try:
        signals, units, attrs = store.load_signals(path)
    except store.StoreError as exc:
        raise PlotError(str(exc)) from None
    t = signals.get("t")
    if t is None or t.size == 0:
        status = attrs.get("status", "?")
        reason = attrs.get("reason", "")
        raise PlotError(f"{path}: the run holds no signals to plot (status {status}"
                        + (f": {reason})" if reason else ")"))
    try:
        params, spring, settle = _settings(attrs)
    except PlotError as exc:
        raise PlotError(f"{path}: {exc}") from None
    mask = t >= settle
    if settle <= 0 or not mask.any():
        mask = np.ones(t.shape, dtype=bool)
    return Run(path=path, run_id=str(attrs.get("run_id", path.parent.name)),
               name=str(attrs.get("name", path.parent.name)), status=str(attrs.get("status", "?")),
               plant_model=str(attrs.get("plant_model", "")), controller=str(attrs.get("controller", "")),
               reference_quantity=str(attrs.get("reference_quantity", "")),
               params=params, spring=spring, settle_time=settle, signals=signals, units=units, window=mask)


# ---------------------------------------------------------------- friction estimate


def estimate_friction(t: np.ndarray, position: np.ndarray, velocity: np.ndarray,
                      load_pressure: np.ndarray, params: PlantParams, spring: str = "linear") -> np.ndarray:
    """Friction Ff [N] estimated from the data, as the thesis does for Figs. 2.5 and 6.15.

    The thesis uses Ff = PL*A - m*a (§2.2) and, in ch. 6, subtracts the spring force
    k*x too.  hydroservo's mechanics (MODEL.md §2.2 step 6) are

        m*x2' = A*PL - F_spring(x1) + F_offset - Ff,   F_spring = k*(x1 - x_s)
                                                        (k*max(x1 - x_s, 0) with spring: contact)

    so Ff_est = A*PL - F_spring(x1) + F_offset - m*a, with a = dx2/dt by central
    differences (np.gradient) on the logged samples.
    """
    d = np.asarray(position, dtype=float) - params.x_s
    if spring == "contact":
        d = np.maximum(d, 0.0)
    a = np.gradient(np.asarray(velocity, dtype=float), np.asarray(t, dtype=float))
    return params.A * np.asarray(load_pressure, dtype=float) - params.k * d + params.F_offset - params.m * a


# ---------------------------------------------------------------- building figures


def _fits(spec: FigureSpec, run: Run) -> bool:
    if spec.plant is not None and run.plant_model != spec.plant:
        return False
    if spec.only_for is not None and run.reference_quantity != spec.only_for:
        return False
    if spec.controllers is not None and run.controller not in spec.controllers:
        return False
    if spec.kind == "friction" and int(run.window.sum()) < 3:
        return False  # no acceleration from fewer samples
    needed = spec.needed()
    if spec.varying:
        for s in needed:
            v = run.signals.get(s)
            if v is None or np.unique(v[np.isfinite(v)]).size < 2:
                return False
    if needed:
        return all(s in run.signals for s in needed)
    return any(s in run.signals for s, _ in spec.signals)


def select(runs: list[Run]) -> list[FigureSpec]:
    """The figures every run can draw, in table order; the first fitting alternative per name."""
    chosen: dict[str, FigureSpec] = {}
    for spec in FIGURES:
        if spec.name not in chosen and all(_fits(spec, r) for r in runs):
            chosen[spec.name] = spec
    return list(chosen.values())


def _new_axes(title: str, runs: list[Run]):
    fig = Figure(figsize=FIG_SIZE, layout="constrained")
    ax = fig.add_subplot()
    which = runs[0].label if len(runs) == 1 else " vs ".join(r.name for r in runs)
    ax.set_title(f"{title}\n" + textwrap.shorten(which, 90, placeholder=" ..."), fontsize=10, pad=12)
    ax.grid(True, linewidth=0.5, alpha=0.6)
    fmt = ScalarFormatter(useMathText=True)
    fmt.set_powerlimits((-3, 4))
    ax.yaxis.set_major_formatter(fmt)
    return fig, ax


def _unit(runs: list[Run], signal: str) -> str:
    for r in runs:
        u = r.units.get(signal, "")
        if u:
            return u
    return "-"


def _time_figure(spec: FigureSpec, runs: list[Run]) -> Figure:
    fig, ax = _new_axes(spec.title, runs)
    multi_run = len(runs) > 1
    # the traces each run draws: its reference (when it tracks this quantity), then the signals
    traces: list[tuple[str, str]] = [(s, lab) for s, lab in spec.signals if all(s in r.signals for r in runs)]
    if spec.reference is not None and any(r.reference_quantity == spec.reference for r in runs):
        # desired trajectory solid, actual dashed (thesis Figs. 2.15, 4.3, 6.3)
        traces = [("reference", "desired r")] + [(s, lab if " " in lab else f"actual {lab}") for s, lab in traces]
    multi_sig = len(traces) > 1
    drawn_refs: list[tuple[np.ndarray, np.ndarray]] = []
    t_lo, t_hi = np.inf, -np.inf
    whole = spec.whole_record
    for i, run in enumerate(runs):
        t = run.data("t", whole)
        t_lo, t_hi = min(t_lo, float(t[0])), max(t_hi, float(t[-1]))
        for j, (sig, lab) in enumerate(traces):
            if sig == "reference":
                if run.reference_quantity != spec.reference:
                    continue
                y = run.data("reference", whole)
                if any(np.array_equal(t, t0) and np.array_equal(y, y0) for t0, y0 in drawn_refs):
                    continue  # the same desired trajectory is drawn once
                drawn_refs.append((t, y))
            else:
                y = run.data(sig, whole)
            style = LINE_STYLES[(i if multi_run else j) % len(LINE_STYLES)]
            color = f"C{(j if multi_sig else i) % 10}"
            if multi_run and multi_sig:
                label = f"{lab}, {run.label}"
            elif multi_run:
                label = run.label
            else:
                label = lab
            # the first trace (the desired one) stays on top of a noisy actual one
            ax.plot(t, y, linestyle=style, color=color, linewidth=1.2, label=label,
                    drawstyle="steps-post" if spec.step else "default", zorder=2.5 - 0.1 * j)
    if t_hi > t_lo:
        ax.set_xlim(t_lo, t_hi)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(f"{spec.ylabel} [{_unit(runs, traces[-1][0])}]")
    if len(ax.get_lines()) > 1:
        # below the axes, where the thesis puts its "measured: ---, modeled: - - -" caption
        fig.legend(fontsize=8, loc="outside lower center", ncols=2 if len(ax.get_lines()) <= 4 else 3,
                   frameon=False)
    return fig


def _model_curve(params: PlantParams, v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """The model Ff(v) of thesis Fig. 2.2 for |v| <= v_max: the slip branches from
    ``friction_curve`` joined through the stick band by the breakaway range
    [-Fs_neg, +Fs_pos] at v = 0 (where friction balances whatever force is applied)."""
    vs = params.v_stick
    v_neg = np.linspace(-v_max, -vs, 500)
    v_pos = np.linspace(vs, v_max, 500)
    stick = np.array([friction_curve(np.zeros(1), params, F_ext=-np.inf)[0],
                      friction_curve(np.zeros(1), params, F_ext=np.inf)[0]])
    v = np.concatenate([v_neg, [0.0, 0.0], v_pos])
    return v, np.concatenate([friction_curve(v_neg, params), stick, friction_curve(v_pos, params)])


def _friction_figure(spec: FigureSpec, runs: list[Run]) -> Figure:
    """Estimated friction against velocity, lighter, and the model curve, darker (thesis Fig. 2.5)."""
    fig, ax = _new_axes(spec.title, runs)
    multi_run = len(runs) > 1
    v_max = 0.0
    for i, run in enumerate(runs):
        t, x1, x2, PL = (run.data(n) for n in ("t", "position", "velocity_true", "load_pressure"))
        Ff = estimate_friction(t, x1, x2, PL, run.params, run.spring)
        v_max = max(v_max, float(np.nanmax(np.abs(x2))))
        ax.plot(x2, Ff, linestyle=LINE_STYLES[i % len(LINE_STYLES)], linewidth=3.0,
                color=f"C{i % 10}", alpha=0.35, solid_capstyle="round",
                label="estimated" + (f", {run.label}" if multi_run else ""))
    v_max = max(1.1 * v_max, 4.0 * max(r.params.v_stick for r in runs))
    drawn: list[tuple] = []
    for i, run in enumerate(runs):
        p = run.params
        key = (p.Fs_pos, p.Fs_neg, p.Fk_pos, p.Fk_neg, p.f_str, p.v_str, p.f_v, p.v_stick)
        if key in drawn:
            continue
        drawn.append(key)
        v, Ff_model = _model_curve(p, v_max)
        ax.plot(v, Ff_model, color="black", linewidth=1.0, linestyle=LINE_STYLES[i % len(LINE_STYLES)],
                label="model" + (f", {run.label}" if multi_run and len(drawn) > 1 else ""))
    ax.set_xlim(-v_max, v_max)
    ax.axhline(0.0, color="0.3", linewidth=0.6)
    ax.axvline(0.0, color="0.3", linewidth=0.6)
    ax.set_xlabel("piston velocity x2 [m/s]")
    ax.set_ylabel(f"{spec.ylabel} [N]")
    ax.legend(fontsize=8, loc="upper left")
    return fig


def build_figures(runs: list[Run]) -> list[tuple[str, Figure]]:
    """(file stem, figure) for every figure the runs have in common; PlotError if none."""
    if not runs:
        raise PlotError("no runs to plot")
    specs = select(runs)
    if not specs:
        names = ", ".join(r.label for r in runs)
        raise PlotError(f"runs {names} have no figure in common (different signals or plant models)")
    out = []
    for spec in specs:
        fig = _friction_figure(spec, runs) if spec.kind == "friction" else _time_figure(spec, runs)
        out.append((spec.name, fig))
    return out


def render(paths: list[Path], out_dir: Path, fmt: str) -> list[Path]:
    """Write the thesis-style figures of one run (or an overlay of several) to ``out_dir``.

    Returns the written files, ``<out_dir>/<figure>.<fmt>``, fmt one of png, pdf, svg.
    """
    if fmt not in FORMATS:
        raise PlotError(f"format {fmt!r}: unsupported (allowed: {', '.join(FORMATS)})")
    runs = [load_run(Path(p)) for p in paths]
    figures = build_figures(runs)
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PlotError(f"{out_dir}: cannot create the output folder ({exc.strerror})") from None
    written = []
    for name, fig in figures:
        target = out_dir / f"{name}.{fmt}"
        try:
            fig.savefig(target, format=fmt, dpi=PNG_DPI, bbox_inches="tight")
        except OSError as exc:
            raise PlotError(f"{target}: cannot write ({exc.strerror})") from None
        written.append(target)
    return written


__all__ = ["PlotError", "FigureSpec", "FIGURES", "FORMATS", "Run", "load_run", "estimate_friction",
           "select", "build_figures", "render"]
