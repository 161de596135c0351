"""Figures of a sweep's table: a stability map (two axes) or curves (one axis).

Map: one cell per (x, y) point; a stable run is coloured by the metric, a run that was not
stable is grey with its class hatched on top, so the boundary reads at a glance:

    stable          the metric's colour, nothing else
    unstable        grey + hatched "xx" (a stability verdict without a finer class)
    limit_cycle     grey + "///"
    saturated       grey + "\\\\"
    hit_limit       grey + "++"
    diverged        dark red, no metric (the run stopped)
    failed          black: error, timeout, worker_died, failed run
    missing         white with "?" (no result yet)

Every cell with a value prints it.  The colour scale is the stable cells' alone (a limit
cycle at 500 % does not squash the stable cells' 2 to 8 % into one colour, and a not-stable
cell is never mistaken for a stable one of the same colour); a range of more than
``LOG_RATIO`` is drawn on a log scale.  The legends of the classes (and of a prediction)
sit below the axes, in room added to the figure for them.

Curves: the metric against x, one line per value of y (or a single line), markers by
class (o stable, x diverged or failed, triangles for the others).

A sweep with more axes than that is drawn as a slice (``where``: ``--where k4=1000``, a sweep
file's ``plot.where``): the points whose other settings have the given values.

Names and units are those people read: metrics and settings by ``hydrocli.core.units.name``
(``RMS tracking error (% of the reference amplitude)``, ``pressure gain $k_3$``), values in the
display units of ``hydrocli.core.units`` (bar, mm, N or kN), the unit in the axis label with its
powers as superscripts (hydrocli.core.units.powers, as every figure: ``Pa m$^{2}$ s$^{2}$``), tick values far
from 1 as ``6.45×10⁻⁹``; the parameter's unit comes from hydrocli.sweep.table.param_unit.
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm, Normalize  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from hydrocli.core import units  # noqa: E402
from hydrocli.sweep import table as _table  # noqa: E402

HATCH = {"unstable": "xx", "limit_cycle": "///", "saturated": "\\\\\\", "hit_limit": "++"}
SOLID = {"diverged": "#8b0000", "failed": "black", "error": "black", "timeout": "black", "worker_died": "black",
         "interrupted": "0.6", "missing": "white"}
LABEL = {"failed": "failed (error, timeout, worker died)"}
#: the face of a cell that was not stable (its class hatched on top)
NOT_STABLE = "0.8"
#: stable values spanning more than this ratio are coloured on a log scale
LOG_RATIO = 10.0


class MapError(ValueError):
    """The table cannot be drawn as asked: one line for the user."""


def _label(key: str, unit: str, values=()) -> str:
    """``name [display unit]`` of a setting or metric (no brackets without a unit, nor for a
    percentage whose name says what it is a percentage of, nor for a multiple of a quantity
    (``x gamma``) whose name says so)."""
    shown, _ = _scale(unit, values)
    name = units.name(key)
    if shown in ("", "1") or shown == "%" and "%" in name or shown.startswith("x ") and key in units.SETTING_NAMES:
        return name
    if shown.startswith("x "):   # a multiple of a quantity
        return f"{name} [× {shown[2:]}]"
    return f"{name} [{_unit_text(shown)}]"


def _unit_text(shown: str) -> str:
    """A display unit as the figures write it: its powers as superscripts (``Pa m$^{2}$ s$^{2}$``)."""
    return units.powers(shown)


def _scale(unit: str, values) -> tuple[str, float]:
    """(display unit, factor) of a column: hydrocli.core.units by its largest |value|."""
    nums = [abs(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
    return units.shown(unit, max(nums) if nums else None)


def _scaled(v, k: float):
    return v * k if isinstance(v, (int, float)) and not isinstance(v, bool) and k != 1.0 else v


def _title(text: str, width: float = 6.0) -> str:
    """``text`` wrapped to a figure ``width`` [in] wide (10 characters an inch at 10 pt)."""
    return "\n".join(textwrap.wrap(text, max(50, int(10 * width)), break_long_words=False)) or text


def _order(values: list) -> list:
    try:
        uniq = list(dict.fromkeys(values))
    except TypeError:  # (a value that is a list or a mapping: one of each, by its text)
        uniq = list({repr(v): v for v in values}.values())
    try:
        return sorted(uniq)
    except TypeError:
        return uniq


def _varying(doc: dict, rows: list[dict]) -> list[str]:
    """The first key of every axis that takes more than one value (in the rows; in a definition
    whose points are not all made yet, hydrocli.sweep.making, an axis with several values)."""
    out = []
    for a in doc.get("axes", []):
        k = a["keys"][0]
        if len({repr(r.get(k)) for r in rows}) > 1 or ("made" in doc and len(a.get("values", [])) > 1):
            out.append(k)
    for k in doc.get("swept", []):
        if k not in out and not any(k in a["keys"] for a in doc.get("axes", [])) and \
                len({repr(r.get(k)) for r in rows}) > 1:
            out.append(k)
    return out


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _ticks(values) -> list[str]:
    """Tick labels of one axis's values: as ``%g`` does, or, when one of them needs an exponent,
    those below 0.01 or from 10^4 up (as hydrocli.analysis.plots.scale draws a unit) as a mantissa
    times a power of ten in mathtext (``$6.45\\times10^{-9}$``, ``$10^{-6}$``), the others as they are."""
    # (a file's path by its name: a swept parameter file, configs/plants/plant_a.yaml)
    plain = [Path(v).name if isinstance(v, str) and "/" in v else _fmt(v) for v in values]
    if not any("e" in t for t, v in zip(plain, values) if _num(v)):
        return plain
    out = []
    for t, v in zip(plain, values):
        if not _num(v) or v == 0 or 1e-2 <= abs(v) < 1e4:
            out.append(t)
            continue
        p = math.floor(math.log10(abs(v)))
        mant = f"{v / 10.0 ** p:g}"
        if mant in ("10", "-10"):   # rounding carried into the next power
            p, mant = p + 1, mant[:-1]
        out.append(f"$10^{{{p}}}$" if mant == "1" else f"$-10^{{{p}}}$" if mant == "-1"
                   else f"${mant}\\times10^{{{p}}}$")
    return out


def _cls(verdict: str) -> str:
    return "failed" if verdict in ("error", "timeout", "worker_died") else verdict


def render(t, doc: dict, *, metric: str | None = None, x: str | None = None, y: str | None = None,
           curves: bool = False, fmt: str = "png", out: Path | None = None, predicted=None,
           fixed: set | None = None) -> Path:
    fig = figure(t, doc, metric=metric, x=x, y=y, curves=curves, predicted=predicted, fixed=fixed)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format=fmt, dpi=120)
    return out


def swept_key(t, doc: dict, name: str, option: str) -> str:
    """The swept setting ``name`` means: itself, or the one whose dotted path ends with it
    (``k3``: controller.gains.k3, as the sweep's command line and ``show -c`` take it);
    MapError naming ``option`` otherwise."""
    swept = doc.get("swept", [])
    hits = _table.named(name, swept)
    if len(hits) == 1:
        return hits[0]
    if len(hits) > 1:
        raise MapError(f"{option}: {name!r}: ambiguous; it names {', '.join(hits)} (give the full name)")
    raise MapError(f"{option}: {name!r}: not a swept setting of sweep {t.name} (allowed: {', '.join(swept)})")


def where(t, doc: dict, conditions, option: str = "--where") -> tuple:
    """(the table ``t`` with only the rows whose swept settings have the given values, the keys
    so fixed): ``conditions``, ``KEY=VALUE`` texts or a mapping (a sweep file's ``plot.where``),
    keys as ``swept_key`` reads them.  A slice of a sweep with more axes than a map has."""
    pairs = list(conditions.items()) if isinstance(conditions, dict) else []
    if not isinstance(conditions, dict):
        for c in conditions or ():
            k, sep, v = str(c).partition("=")
            if not sep or not k.strip():
                raise MapError(f"{option}: {c!r}: expected KEY=VALUE, e.g. --where rate=1000")
            pairs.append((k.strip(), v.strip()))
    fixed = {}
    for k, v in pairs:
        fixed[swept_key(t, doc, str(k), option)] = v
    rows = t.rows
    for k, v in fixed.items():
        kept = _table.with_value(rows, lambda r: r.get(k), v)  # (exactly, or as printed: 740.576)
        if not kept:
            have = ", ".join(_fmt(u) for u in _values(rows, k))
            raise MapError(f"{option}: {k}={_fmt(v)}: no point of sweep {t.name} has it (its values: {have})")
        rows = kept
    if not fixed:
        return t, set()
    return dataclasses.replace(t, rows=rows), set(fixed)


def _values(rows: list[dict], k: str) -> list:
    return _order([r.get(k) for r in rows])


def figure(t, doc: dict, *, metric: str | None = None, x: str | None = None, y: str | None = None,
           curves: bool = False, predicted=None, fixed: set | None = None) -> Figure:
    """The map (or curves) of a sweep's table; ``predicted`` (hydrocli.analysis.stability.
    SweepPrediction) overlays the linearised prediction on a map; ``fixed``: the settings a
    slice of the sweep holds at one value (``where``)."""
    plot = doc.get("plot") or {}
    fixed = set(fixed or ())
    metric = metric or plot.get("metric") or "rms_error_pct"
    if metric not in t.columns:
        have = [c for c in t.columns if c in t.units and c not in doc.get("swept", [])]
        raise MapError(f"--metric: {metric!r}: not a column of sweep {t.name} "
                       f"(allowed: {', '.join(have) or 'none yet'})")
    varying = [k for k in _varying(doc, t.rows) if k not in fixed]

    def axis(given, option: str, default):
        """--x/--y as given (never one a --where holds), else the sweep file's (unless held), else ``default``."""
        if given is not None:
            k = swept_key(t, doc, given, option)
            if k in fixed:
                raise MapError(f"{option}: {k.split('.')[-1]} is held at one value by --where; "
                               f"give it one or the other")
            return k
        filed = plot.get(option[2:])
        if filed is not None and swept_key(t, doc, filed, option) not in fixed:
            return swept_key(t, doc, filed, option)
        return default

    x = axis(x, "--x", varying[0] if varying else None)
    rest = [k for k in varying if k != x]
    y = axis(y, "--y", rest[0] if rest else None)
    for name, k in (("--x", x), ("--y", y)):
        if k is not None and k not in t.columns:
            raise MapError(f"{name}: {k!r}: not a swept setting of sweep {t.name} "
                           f"(allowed: {', '.join(doc.get('swept', []))})")
    if x is None:
        if fixed:
            raise MapError(f"sweep {t.name}: --where holds every swept setting ({', '.join(sorted(fixed))}): "
                           f"one point, no map to draw; drop a --where to draw the metric against that setting")
        raise MapError(f"sweep {t.name}: nothing varies; no map to draw")
    others = [k for k in varying if k not in (x, y) and not _follows(doc, k, (x, y))]
    if others:
        first = others[0]
        values = [_fmt(v) for v in _values(t.rows, first)]
        raise MapError(f"sweep {t.name}: {', '.join(others)} also {'vary' if len(others) > 1 else 'varies'}, so "
                       f"(x, y) do not pick one point; plot a slice: --where {first.split('.')[-1]}=VALUE "
                       f"(its values: {', '.join(values[:8])}{', ...' if len(values) > 8 else ''})")
    kind = "curves" if curves or y is None or plot.get("kind") == "curves" else "map"
    if predicted is not None and kind != "map":
        raise MapError(f"--predicted: draws over a map of two swept settings; sweep {t.name} is drawn as curves "
                       "(give --x and --y, without --curves)")
    if fixed and t.rows:  # (the slice in the title: "three, rate = 500 Hz")
        held = []
        for k in sorted(fixed):
            v = t.rows[0].get(k)
            shown, factor = _scale(t.units.get(k, ""), [v])
            unit = "" if shown in ("", "1") else f" {_unit_text(shown)}"
            held.append(f"{k.split('.')[-1]} = {_fmt(_scaled(v, factor))}{unit}")
        t = dataclasses.replace(t, name=f"{t.name}, {', '.join(held)}")
    if kind == "map":
        return _map(t, metric, x, y, doc, plot, predicted)
    return _curves(t, metric, x, y, doc, plot)


def _follows(doc: dict, k: str, axes) -> bool:
    """k is a zip partner of an axis already drawn (rate with substeps)."""
    return any(k in a["keys"] and any(ax in a["keys"] for ax in axes if ax) for a in doc.get("axes", []))


def _map(t, metric, x, y, doc, plot, predicted=None) -> Figure:
    xs, ys = _order(t.column(x)), _order(t.column(y))
    cell: dict = {}
    for r in t.rows:
        cell[(xs.index(r[x]), ys.index(r[y]))] = r
    unit = t.units.get(metric, "")
    shown, k = _scale(unit, t.column(metric))
    vals = np.array([r[metric] * k for r in t.rows if _cls(r["verdict"]) == "stable" and _num(r[metric])],
                    dtype=float)
    lo, hi = (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)
    if hi == lo:
        lo, hi = (lo - 0.5, hi + 0.5) if lo == 0 else (lo * 0.9, hi * 1.1) if lo > 0 else (lo * 1.1, hi * 0.9)
    norm = LogNorm(lo, hi, clip=False) if lo > 0 and hi / lo > LOG_RATIO else Normalize(lo, hi, clip=False)
    cmap = matplotlib.colormaps["viridis"]
    fig = Figure(figsize=(2.6 + 0.85 * len(xs), 2.0 + 0.6 * len(ys)))
    ax = fig.add_subplot(1, 1, 1)
    seen: set = set()
    for i in range(len(xs)):
        for j in range(len(ys)):
            r = cell.get((i, j))
            c = "missing" if r is None else _cls(r["verdict"])
            seen.add(c)
            if c in SOLID:
                ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, facecolor=SOLID[c], edgecolor="0.7", lw=0.5))
                if c == "missing":
                    ax.text(i, j, "?", ha="center", va="center", color="0.5", fontsize=9)
                continue
            v = r[metric] * k if _num(r[metric]) else None
            if c == "stable":
                face = cmap(norm(v)) if v is not None else NOT_STABLE
                ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, facecolor=face, edgecolor="0.7", lw=0.5))
            else:   # not stable: grey, its hatch in black, the cell framed
                ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, facecolor=NOT_STABLE, edgecolor="0.7", lw=0.5))
                ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, facecolor="none", edgecolor="black", lw=0.8,
                                       hatch=HATCH.get(c, HATCH["unstable"]), alpha=0.55))
            if v is not None:
                boxed = c != "stable"   # over a hatch: on a white box to stay legible
                light = sum(matplotlib.colors.to_rgb(face)[:3]) > 1.6 if not boxed else True
                ax.text(i, j, f"{v:.3g}", ha="center", va="center", fontsize=7, color="black" if light else "white",
                        zorder=6, bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.8) if boxed else None)
    ax.set_xlim(-0.5, len(xs) - 0.5)
    ax.set_ylim(-0.5, len(ys) - 0.5)
    punits = doc.get("units", {})
    kx, ky = _scale(punits.get(x, ""), xs)[1], _scale(punits.get(y, ""), ys)[1]
    ax.set_xticks(range(len(xs)), _ticks([_scaled(v, kx) for v in xs]))
    ax.set_yticks(range(len(ys)), _ticks([_scaled(v, ky) for v in ys]))
    if any("times" in tl.get_text() for tl in ax.get_xticklabels()):   # ``6.45×10⁻⁹``: one to a cell
        ax.tick_params(axis="x", labelsize=8)
    ax.set_xlabel(_label(x, punits.get(x, ""), xs))
    ax.set_ylabel(_label(y, punits.get(y, ""), ys))
    metric_label = _label(metric, unit, t.column(metric))
    ax.set_title(_title(f"{t.name}: {metric_label}", fig.get_size_inches()[0]), fontsize=10)
    if predicted is not None:
        _overlay(ax, t, x, y, xs, ys, predicted)
    if vals.size:   # the colour bar of the stable cells (none without one)
        cb = fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, pad=0.02)
        if isinstance(norm, LogNorm):   # plain numbers (20, 50, 100), not 2x10^1
            from matplotlib.ticker import LogFormatter

            for which in ("major", "minor"):
                getattr(cb.ax.yaxis, f"set_{which}_formatter")(LogFormatter(labelOnlyBase=False,
                                                                             minor_thresholds=(2, 0.4)))
        not_stable = any(c not in ("stable", "missing") for c in seen)
        cb.set_label("\n".join(textwrap.wrap(metric_label + ("; colour: stable cells only" if not_stable else ""),
                                             40)), fontsize=8)
    legends = []
    handles = [Patch(facecolor=NOT_STABLE, edgecolor="black", hatch=HATCH[c], label=c.replace("_", " "))
               for c in HATCH if c in seen]
    handles += [Patch(facecolor=SOLID[c], edgecolor="0.3", label=LABEL.get(c, c).replace("_", " "))
                for c in ("diverged", "failed", "interrupted", "missing") if c in seen]
    if handles:
        legends.append(dict(handles=handles, ncol=min(4, len(handles)), title="not stable:"))
    if predicted is not None:
        from matplotlib.lines import Line2D

        pred = [Line2D([], [], ls="none", marker="o", mfc="white", mec="black", mew=1.2, label="predicted stable"),
                Line2D([], [], ls="none", marker="x", color="black", mew=1.5, label="predicted unstable"),
                Line2D([], [], color="red", lw=2.0, label=r"predicted boundary $\rho = 1$"),
                Patch(facecolor="none", edgecolor="magenta", lw=2.0, label="run and prediction differ")]
        legends.append(dict(handles=pred, ncol=2, title=f"linearised prediction: {predicted.agree} of "
                            f"{len(predicted.compared)} cells agree"))
    _below(fig, legends)
    return fig


#: space [in] between the legends under a map, and below the last
LEGEND_GAP = 0.08


def _below(fig: Figure, legends: list[dict]) -> None:
    """Lay out ``fig`` with ``legends`` (keyword sets of ``Figure.legend``) stacked below its
    axes: the figure grows by their measured height, and the axes keep the room they had."""
    if not legends:
        fig.tight_layout()
        return
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()   # (measures text as savefig draws it, in points)
    made = [fig.legend(loc="upper center", fontsize=8, title_fontsize=8, frameon=False, borderpad=0.2, **kw)
            for kw in legends]
    heights = [leg.get_window_extent(renderer).height / fig.dpi for leg in made]   # [in]
    room = sum(heights) + LEGEND_GAP * len(made)
    w, h = fig.get_size_inches()
    fig.set_size_inches(w, h + room)
    top = room
    for leg, height in zip(made, heights):
        leg.set_bbox_to_anchor((0.5, top / (h + room)), transform=fig.transFigure)
        top -= height + LEGEND_GAP
    fig.tight_layout(pad=0.6, rect=(0.0, room / (h + room), 1.0, 1.0))


def _overlay(ax, t, x, y, xs, ys, predicted) -> None:
    """The linearised prediction over a map: per cell o (stable) or x (unstable) in its upper
    left corner, the boundary rho = 1 along the cell edges (``_boundary``), and a magenta frame
    where the run's class and the prediction differ."""
    Z = np.full((len(ys), len(xs)), np.nan)
    differ = {id(r) for r, _, _ in predicted.disagreements}
    for r in t.rows:
        c = predicted.cells.get(r.get("point"))
        if c is None or r.get(x) not in xs or r.get(y) not in ys:
            continue
        i, j = xs.index(r[x]), ys.index(r[y])
        Z[j, i] = c.spectral_radius
        px, py = i - 0.32, j + 0.28
        if c.verdict == "stable":
            ax.plot(px, py, "o", ms=6, mfc="white", mec="black", mew=1.2, zorder=4)
        elif c.verdict == "unstable":
            ax.plot(px, py, "x", ms=6, color="white", mew=3.0, zorder=4)
            ax.plot(px, py, "x", ms=6, color="black", mew=1.5, zorder=4)
        else:
            ax.text(px, py, "?", ha="center", va="center", fontsize=8, zorder=4)
        if id(r) in differ:
            ax.add_patch(Rectangle((i - 0.46, j - 0.46), 0.92, 0.92, facecolor="none", edgecolor="magenta", lw=2.0,
                                   zorder=5))
    for ex, ey in _boundary(Z):
        ax.plot(ex, ey, color="red", lw=2.5, solid_capstyle="projecting", zorder=5)


def _boundary(Z: np.ndarray) -> list[tuple[list[float], list[float]]]:
    """The predicted boundary rho = 1 as the cell edges (x pair, y pair) that part a cell
    predicted stable (``Z`` < 1) from a neighbour predicted unstable; a cell without a
    prediction (NaN) parts nothing."""
    side = np.where(np.isfinite(Z), Z < 1.0, np.nan)
    ny, nx = Z.shape
    out = [([i + 0.5, i + 0.5], [j - 0.5, j + 0.5]) for j in range(ny) for i in range(nx - 1)
           if np.isfinite(side[j, i] + side[j, i + 1]) and side[j, i] != side[j, i + 1]]
    out += [([i - 0.5, i + 0.5], [j + 0.5, j + 0.5]) for j in range(ny - 1) for i in range(nx)
            if np.isfinite(side[j, i] + side[j + 1, i]) and side[j, i] != side[j + 1, i]]
    return out


#: a predicted spectral radius this close to 1 is called marginal in the report
MARGINAL = 1e-3


def prediction_lines(pred, doc: dict) -> list[str]:
    """The agreement of a sweep's runs with the linearised prediction, and the cells that differ."""
    swept = doc.get("swept", [])
    n = len(pred.compared)
    out = [f"predicted (linearised, spectral radius of the sampled loop) against the runs: {pred.agree} of {n} "
           f"cells agree" + (f" ({100.0 * pred.agree / n:.0f} %)" if n else "")]
    for r, m, c in pred.disagreements:
        where = ", ".join(f"{k.split('.')[-1]}={_fmt(r.get(k))}" for k in swept)
        out.append(f"  differs at {where}: run {r.get('verdict')}, predicted {c.verdict} "
                   f"(rho = {c.spectral_radius:.4f})")
    marginal = [c for _, _, c in pred.disagreements if abs(c.spectral_radius - 1.0) < MARGINAL]
    if marginal:
        out.append(f"  {len(marginal)} of the {len(pred.disagreements)} that differ have |rho - 1| < {MARGINAL:g}: "
                   "a margin the linearisation (friction as viscous, no saturation) cannot settle")
    left = len([c for c in pred.cells.values() if c.verdict not in ("stable", "unstable")])
    if left:
        out.append(f"  {left} point(s) without an operating point: not compared")
    return out


MARK = {"stable": "o", "diverged": "X", "failed": "X", "limit_cycle": "^", "saturated": "v", "hit_limit": "s",
        "unstable": "D", "interrupted": "+", "missing": "."}


def _curves(t, metric, x, y, doc, plot) -> Figure:
    xs = _order(t.column(x))
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs)
    groups = _order(t.column(y)) if y else [None]
    punits = doc.get("units", {})
    kx = _scale(punits.get(x, ""), xs)[1]
    gshown, ky = _scale(punits.get(y, ""), groups) if y else ("", 1.0)
    gtext = _ticks([_scaled(g, ky) for g in groups])
    unit = t.units.get(metric, "")
    shown, km = _scale(unit, t.column(metric))
    fig = Figure(figsize=(7.0, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    seen: set = set()
    for g in groups:
        rows = sorted((r for r in t.rows if y is None or r[y] == g), key=lambda r: xs.index(r[x]))
        px = [r[x] * kx if numeric else xs.index(r[x]) for r in rows]
        py = [np.nan if r[metric] is None or _cls(r["verdict"]) in SOLID else r[metric] * km for r in rows]
        label = None if y is None else f"{units.name(y)} = {gtext[groups.index(g)]}" + (
            f" {_unit_text(gshown)}" if gshown not in ("", "1") else "")
        line, = ax.plot(px, py, "-", lw=1.2, label=label)
        for xv, r in zip(px, rows):
            c = _cls(r["verdict"])
            seen.add(c)
            yv = r[metric] * km if r[metric] is not None and c not in SOLID else None
            if yv is None:
                ax.plot([xv], [0], MARK.get(c, "*"), color=line.get_color(), ms=8, mfc="none", clip_on=False,
                        transform=ax.get_xaxis_transform())
            else:
                ax.plot([xv], [yv], MARK.get(c, "*"), color=line.get_color(), ms=6)
    ax.set_xlabel(_label(x, punits.get(x, ""), xs))
    metric_label = _label(metric, unit, t.column(metric))
    ax.set_ylabel("\n".join(textwrap.wrap(metric_label, 45)))
    if numeric and plot.get("log_x") or numeric and min(xs) > 0 and max(xs) / min(xs) > 30:
        ax.set_xscale("log")
        # label the swept values themselves, not powers of ten, when they are few and apart
        # (random values, close together, had their labels print over each other)
        lx = np.log10(sorted(xs))
        if len(xs) <= 12 and (len(xs) < 2 or float(np.min(np.diff(lx))) >= (lx[-1] - lx[0]) / 15):
            ax.set_xticks([v * kx for v in xs], _ticks([_scaled(v, kx) for v in xs]))
            ax.minorticks_off()
    if not numeric:
        ax.set_xticks(range(len(xs)), _ticks(xs))
    if plot.get("log_y"):
        ax.set_yscale("log")
    ax.set_title(_title(f"{t.name}: {units.name(metric)} against {units.name(x)}", fig.get_size_inches()[0]),
                 fontsize=10)
    ax.grid(True, alpha=0.3)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], ls="none", marker=MARK.get(c, "*"), color="0.3", label=c.replace("_", " ") +
                      (" (at the axis, no value)" if c in SOLID else "")) for c in MARK if c in seen]
    if y is not None:
        handles = ax.get_legend_handles_labels()[0] + handles
    ax.legend(handles=handles, fontsize=8, loc="best")
    fig.tight_layout()
    return fig
