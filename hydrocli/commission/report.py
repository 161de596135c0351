"""The commissioning's report: ``report.md`` and its figures, in the style of
``hydrocli.analysis.plots`` (display units, one quantity per axes, the run in the title).

Figures: the identification fits (``plots.identify_figures``: the residuals of each
least-squares fit and the friction curve), the map (the coarse sweep's predicted load-force
error over k3 and k4 for each estimator, the linearised verdict of each cell, the choice
marked) and the proof run (reference, F_est and the load force where the run has one, and
the errors).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from matplotlib.figure import Figure

from hydrocli.analysis import plots
from hydrocli.analysis.runs import decimate, load_run
from hydrocli.commission.search import K3, K4, LOAD_MASS, OBJECTIVE
from hydrocli.config import validate_dict
from hydrocli.core import units
from hydrocli.judge.tracking_metrics import load_force


def map_figure(cells: list[dict], chosen: dict, title: str) -> Figure:
    """The coarse sweep's predicted load-force error over (k3, k4), one panel per option; o
    stable in both (coloured and labelled with the error), x unstable in either, the choice a star."""
    ests = list(dict.fromkeys(c["option"] for c in cells))
    shown = None  # (the colours of the stable cells, for the colour bar: one scale for every panel)
    fig = Figure(figsize=(plots.FIG_SIZE[0] * (1 + 0.6 * (len(ests) - 1)), plots.FIG_SIZE[1] + 0.6),
                 layout="constrained")
    axes = [fig.add_subplot(1, len(ests), i + 1) for i in range(len(ests))]
    vals = [c.get(OBJECTIVE) for c in cells if c.get(OBJECTIVE) is not None and c["verdict"] == "stable"]
    vmax = min(max(vals), 3 * min(vals)) if vals else 1.0
    vmin = min(vals) if vals else 0.0
    for ax, est in zip(axes, ests):
        plots._style(ax)
        mine = [c for c in cells if c["option"] == est]
        ok = [c for c in mine if c["predicted"] == "stable" and c["verdict"] == "stable"]
        bad = [c for c in mine if c not in ok]
        if ok:
            shown = ax.scatter([c["k3"] for c in ok], [c["k4"] for c in ok],
                               c=[c.get(OBJECTIVE) or np.nan for c in ok], cmap="viridis", vmin=vmin, vmax=vmax,
                               s=90, edgecolors="0.2", label="stable")
            for c in ok:
                ax.annotate(f"{c.get(OBJECTIVE) or float('nan'):.1f}", (c["k3"], c["k4"]), textcoords="offset points",
                            xytext=(0, 7), ha="center", fontsize=7)
        if bad:
            ax.scatter([c["k3"] for c in bad], [c["k4"] for c in bad], marker="x", color="C3", s=60,
                       label="unstable (linearised or sweep)")
        if chosen.get("option") == est:
            ax.scatter([chosen[K3]], [chosen[K4]], marker="*", s=320, facecolors="none", edgecolors="C1",
                       linewidths=2.0, label="chosen")
        # the grid's own values as the ticks (a single k4 would get an axis of 960..1040 around it)
        ax.set_xticks(sorted({c["k3"] for c in mine}))
        ax.set_yticks(sorted({c["k4"] for c in mine}))
        ax.set_xlabel("pressure gain $k_3$ [1/s]")
        if ax is axes[0]:
            ax.set_ylabel("valve gain $k_4$ [1/s]")
        ax.set_title(f"option: {est}", fontsize=9)
        ax.legend(fontsize=7, loc="best")
    if shown is not None:  # (its scale stops at 3 times the best cell: beyond, an arrow, and the cells' labels)
        fig.colorbar(shown, ax=axes, label="predicted load-force error [% of the amplitude]", shrink=0.9,
                     extend="max" if vals and max(vals) > vmax else "neither")
    fig.suptitle(plots._wrap(title), fontsize=10)
    return fig


def tracking_figure(run) -> Figure:
    """Reference, F_est and the load force (where the run has one) over the last periods of the
    metrics window, and their errors below."""
    window = plots.default_window(run)
    t = run.read("t")
    sel = np.ones_like(t, dtype=bool) if window is None else (t >= window[0]) & (t <= window[1])
    ref, fest = run.read("reference"), run.read("force_estimate")
    sigs = {"load_force": run.read("load_force")} if "load_force" in run else {}
    if not sigs and "position_true" in run:
        cfg = validate_dict(yaml.safe_load(str(run.attrs.get("config", ""))), "<run>", check_files=False)
        sigs = {"position_true": run.read("position_true")}
        fl = load_force(sigs, cfg)
    else:
        fl = sigs.get("load_force")
    fig, (ax, ex) = plots.new_figure("Force tracking: reference, F_est and the load force", [run], panels=2)
    shown, k = plots.scale("N", plots._magnitude([ref[sel]]))
    for y, lab, kw in ((ref, "reference $F_{ref}$", {"color": "0.2", "linestyle": "--"}),
                       (fest, r"the controller's estimate $F_{est}$", {"color": "C0"}),
                       (fl, r"load force $k (x_1 - x_s)$", {"color": "C1"})):
        if y is None:
            continue
        tt, yy = decimate(t[sel], y[sel])
        ax.plot(tt, yy * k, label=lab, linewidth=1.0, **kw)
    ax.set_ylabel(f"force [{shown}]")
    plots.legend_above(ax, 3)  # (a sine fills the axes: a legend inside covered one of its peaks)
    shown_e, ke = plots.scale("N", plots._magnitude([(ref - fest)[sel]]))
    for y, lab, c in ((fest, r"$F_{ref} - F_{est}$", "C0"), (fl, r"$F_{ref} - F_{load}$", "C1")):
        if y is None:
            continue
        tt, yy = decimate(t[sel], (ref - y)[sel])
        ex.plot(tt, yy * ke, color=c, label=lab, linewidth=0.8)
    ex.set_ylabel(f"error [{shown_e}]")
    ex.set_xlabel("time $t$ [s]")
    plots.legend_above(ex, 2)
    return fig


OPTION_TEXT = {
    "lpd": "velocity from the LPD with its 3-tap median, F_est = k*(x1 - x_s) + m*a_hat: the thesis's rig law",
    "observer": "velocity from the Kalman observer, F_est = k*(x1 - x_s) + m*a_hat",
    "load": f"velocity from the LPD with its median, F_est = k*(x1 - x_s): the controller model's m is "
            f"{LOAD_MASS:g} kg, so the law tracks the load force itself",
}


def _fmt(v: float, unit: str) -> str:
    return units.fmt(float(v), unit)


def markdown(doc: dict, figures: list[Path]) -> str:
    """The report's text from the commission document."""
    lines = [f"# Commissioning {doc['name']}", "",
             f"Rig config `{doc['config']}`" + (f" with `{' '.join(doc['overrides'])}`" if doc["overrides"] else "")
             + f", backend `{doc['backend']}`; {doc.get('wall_s', 0):.0f} s wall clock.", "",
             "## Identified", "", "| parameter | value | 95 % interval | unit | determined |", "|---|---|---|---|---|"]
    for name, e in doc.get("identified", {}).items():
        lines.append(f"| {name} | {e['value']:.5g} | {e['low']:.5g} .. {e['high']:.5g} | {e['unit']} | "
                     f"{'yes' if e.get('reliable', True) else 'no'} |")
    ch = doc.get("chosen", {})
    mg = doc.get("margin", {})
    lines += ["", "## Chosen", "",
              f"Option `{ch.get('option')}` ({OPTION_TEXT.get(ch.get('option'), '')}), "
              f"k3 = {ch.get(K3, float('nan')):g} 1/s, k4 = {ch.get(K4, float('nan')):g} 1/s: the least predicted "
              f"load-force error of the coarse sweep on the identified plant "
              f"({(ch.get('predicted') or {}).get('load_force_rms_error_pct') or float('nan'):.1f} % of the amplitude; "
              f"{(ch.get('predicted') or {}).get('rms_error_pct') or float('nan'):.1f} % against F_est) among the cells "
              "stable both linearised and simulated, that keeps the margin.", "",
              f"Margin: {mg.get('rule', '')}.", "", "| check | spectral radius | result |", "|---|---|---|"]
    for c in mg.get("checks", []):
        rho = c["spectral_radius"]
        lines.append(f"| {c['check']} | {'–' if rho != rho else f'{rho:.6f}'} | "
                     f"{c['result'] if c['result'] in ('stable', 'unstable') else 'not checked: ' + c['result']} |")
    if mg.get("worst_spectral_radius") is not None:
        tau = mg.get("slowest_time_constant_s")
        lines += ["", f"{mg.get('checks_stable', '?')} checks stable; the worst spectral radius "
                      f"{mg['worst_spectral_radius']:.6f} is the slowest mode of the sampled loop"
                      + (f", which decays with a time constant of {tau:.3g} s (T/(-ln rho))" if tau else "")
                      + ": below 1 the loop is stable, the closer to 1 the slower it settles."]
    if mg.get("not_checked"):
        lines += ["", "Not checked (they count neither way): " + "; ".join(mg["not_checked"]) + "."]
    pr = doc.get("proof", {})
    m = pr.get("metrics", {})
    rig = doc.get("backend") != "sim"  # (a commissioning of a config whose backend is sim: its proof is simulated)
    lines += ["", "## Proof on the rig" if rig else "## Proof in simulation (the config's own plant stands for the rig: no rig ran)", "",
              f"Run `{pr.get('run_id')}`: {pr.get('status')}, verdict **{pr.get('verdict')}** "
              f"({units.in_text(pr.get('verdict_reason', ''))}).", "", "| metric | value |", "|---|---|"]
    for k in ("rms_error_pct", "max_error_pct", "load_force_rms_error_pct", "phase_lag", "gain_ratio",
              "tick_lateness_p99", "tick_overruns"):
        if k in m:
            lines.append(f"| {k} | {_fmt(m[k]['value'], m[k]['units'])} |")
    for bad in doc.get("proofs_not_stable", []):
        st = bad.get("settings", {})
        lines += ["", f"An earlier proof, run `{bad['run_id']}` with k3 = {st.get(K3, float('nan')):g} 1/s, "
                      f"k4 = {st.get(K4, float('nan')):g} 1/s, was **{bad['verdict']}** "
                      f"({units.in_text(bad.get('verdict_reason', ''))}): the model and its margin called it "
                      "stable, the rig did not, so the next cell that keeps the margin was proven."]
    if "load_force_rms_error_pct" not in m and rig:
        lines += ["", "The rig has no load-cell channel, so the proof has no load-force error; run "
                  "`commissioned.yaml` with `backend=sim` on the plant to see it."]
    lines += ["", "Repeat it: `hydroservo run " + str(doc.get("commissioned", "commissioned.yaml")) + "`.", "",
              "## Figures", ""]
    lines += [f"![{p.stem}]({p.name})" for p in figures]
    return "\n".join(lines) + "\n"


def write(c, proof) -> list[Path]:
    """Draw the figures and write report.md into the commissioning's folder; the figures."""
    figs: list[tuple[str, Figure]] = []
    runs = [load_run(o.path) for o in c.excitation_runs]
    if c.ident is not None and runs:
        figs += plots.identify_figures(runs[0], c.ident)
    cells = c.doc.get("map", {}).get("cells", [])
    if cells:
        figs.append(("map", map_figure(cells, c.doc.get("chosen", {}),
                                       f"Commissioning {c.name}: predicted load-force RMS error [% of the "
                                       "amplitude] on the identified plant")))
    run = load_run(proof.path)
    if "force_estimate" in run:
        figs.append(("proof_force", tracking_figure(run)))
    written = plots.save(figs, c.folder, "png")
    (c.folder / "report.md").write_text(markdown(c.doc, written), encoding="utf-8")
    return written


__all__ = ["write", "markdown", "map_figure", "tracking_figure"]
