"""Bodies of the analysis commands (import, compare, identify, bode, analyze, export); cli.py
holds only thin typer wrappers.  Each returns the lines to print (or a JSON-able dict) and
raises ``CommandError`` with one line for the user (exit code 2)."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import yaml

from hydrocli import storage
from hydrocli.core.inputs import short
from hydrocli.core import units


class CommandError(Exception):
    """One line for the user; ``code`` is the exit code."""

    def __init__(self, msg: str, code: int = 2):
        super().__init__(msg)
        self.code = code


def _guard(fn):
    """Turn the analysis errors into CommandError (one line, exit 2)."""
    import functools

    @functools.wraps(fn)
    def wrapped(*a, **kw):
        from hydrocli.analysis.identify import IdentifyError
        from hydrocli.analysis.linearize import AnalysisError
        from hydrocli.analysis.runs import RunError
        from hydrocli.config import ConfigError

        try:
            return fn(*a, **kw)
        except (RunError, AnalysisError, IdentifyError, ConfigError, storage.StoreError) as exc:
            raise CommandError(str(exc).splitlines()[0]) from None

    return wrapped


def _load(runs_dir: Path, run_id: str, window: str | None = None):
    from hydrocli.analysis.runs import load_run, parse_window

    return load_run(storage.find(runs_dir, run_id), parse_window(window))


def _out_dir(default: Path, out: Path | None) -> Path:
    return Path(out) if out is not None else default


# ---------------------------------------------------------------- import


@_guard
def do_import(data: Path, maps: list[str], runs_dir: Path, time: str | None, rate: float | None,
              name: str | None, config: Path | None) -> list[str]:
    from hydrocli.analysis.importer import import_run, parse_map

    parsed = [parse_map(m) for m in maps]
    path = import_run(data, parsed, runs_dir, time=time, rate=rate, name=name, config=config)
    return [f"run {path.parent.name}  kind measured", f"stored {path}"]


# ---------------------------------------------------------------- compare


@_guard
def do_compare(run_ids: list[str], runs_dir: Path, window: str | None, signals: list[str] | None,
               rerun: Path | None, overrides: list[str], out: Path | None, fmt: str, json_out: bool):
    from hydrocli.analysis import plots
    from hydrocli.run import runner
    from hydrocli.analysis import compare as C
    from hydrocli.analysis.runs import load_run, parse_window

    runs = [_load(runs_dir, r, window) for r in run_ids]
    lines = []
    if rerun is not None:
        meas = runs[0]
        table = C.command_table(meas, meas.path.parent / "command_table.csv")
        cfg = C.twin_config(rerun, meas, table, overrides)
        res = runner.execute(cfg, runs_dir)
        lines.append(f"re-ran {rerun} on the command of {meas.run_id}: run {res.run_id} status {res.status}")
        runs.append(load_run(res.path, parse_window(window) or (float(meas.read("t")[0]), float(meas.read("t")[-1]))))
    if len(runs) < 2:
        raise CommandError("compare needs two runs or more (or one measured run and --rerun CONFIG)")
    names, table = C.metrics_table(runs)
    fits = {r.label: C.fit_metrics(runs[0], r, signals) for r in runs[1:]}
    shared = [f.signal for f in next(iter(fits.values()))]
    target = _out_dir(plots.overlay_dir(runs_dir, [r.run_id for r in runs]), out)
    written = plots.save(plots.compare_figures(runs, shared), target, fmt) if shared else []
    if json_out:
        return {"runs": [r.run_id for r in runs], "reference": runs[0].run_id,
                "window_s": [float(runs[0].read("t")[0]), float(runs[0].read("t")[-1])],
                "window_note": runs[0].window_note,
                "metrics": {lab: dict(zip(names, vals)) for lab, vals in table.items()},
                "fit": {lab: {f.signal: {"nrmse": f.nrmse, "max_error": f.max_error, "units": f.unit,
                                         "lag_s": f.lag} for f in fl} for lab, fl in fits.items()},
                "figures": [str(p) for p in written]}
    t = runs[0].read("t")
    lines.append(f"reference: {runs[0].label}; window {t[0]:g} ... {t[-1]:g} s"
                 + (f" ({runs[0].window_note})" if runs[0].window_note else ""))
    if names:
        w = max(len(n) for n in names)
        lines.append("metrics:")
        lines.append(f"  {'':<{w}}  " + "  ".join(f"{r.short_id:>22}" for r in runs))
        for i, n in enumerate(names):
            lines.append(f"  {n:<{w}}  " + "  ".join(f"{table[r.label][i]:>22}" for r in runs))
    for lab, fl in fits.items():
        lines.append(f"fit of {lab} against the reference:")
        lines.append(f"  {'signal':<16}{'NRMSE':>10}{'max error':>16}{'lag':>12}")
        for f in fl:
            lines.append(f"  {f.signal:<16}{f.nrmse:>10.4f}{units.fmt(f.max_error, f.unit, digits=4, of=f.signal):>16}"
                         f"{f.lag * 1e3:>9.2f} ms")
    lines += [str(p) for p in written]
    return lines


# ---------------------------------------------------------------- identify


@_guard
def do_identify(run_ids, runs_dir: Path, window: str | None, what: str, source: str, out: Path | None,
                fmt: str, json_out: bool):
    from hydrocli.analysis import plots
    from hydrocli.analysis.identify import identify

    parts = {"all": ("mechanics", "hydraulics"), "mechanics": ("mechanics",), "hydraulics": ("hydraulics",)}
    if what not in parts:
        raise CommandError(f"--what {what!r}: unknown (allowed: {', '.join(parts)})")
    if source not in ("measured", "true"):
        raise CommandError(f"--velocity {source!r}: unknown (allowed: measured, true)")
    run_ids = [run_ids] if isinstance(run_ids, str) else list(run_ids)
    runs = [_load(runs_dir, r, window) for r in run_ids]
    run = runs[0]
    ident = identify(runs, parts[what], source)
    target = _out_dir(run.path.parent / "identify", out)
    written = plots.save(plots.identify_figures(run, ident), target, fmt)
    pfile = target / "params.yaml"
    doc = ident.parameter_file()
    doc["estimates"] = {e.name: {"value": float(e.value), "ci95": float(e.ci), "unit": e.unit,
                                 "determined": e.reliable, **({"why": e.why} if e.why else {})}
                        for e in ident.estimates}
    doc["excitation"] = {k: float(v) for k, v in ident.excitation.items()}
    doc["source_run"] = run.run_id if len(runs) == 1 else [r.run_id for r in runs]
    doc["notes"] = ident.notes
    header = (f"# identified by hydroservo identify from run {', '.join(r.run_id for r in runs)}\n"
              "# use it in a config:  plant: {params: {file: params.yaml}}  and/or  "
              "controller: {model: {file: params.yaml}}\n")
    text = header + yaml.safe_dump(doc, sort_keys=False)
    kept = _keep_earlier(pfile, text)
    pfile.write_text(text)
    if json_out:
        return {"run": run.run_id, "runs": [r.run_id for r in runs], "parameter_file": str(pfile),
                "earlier_parameter_file": str(kept) if kept else None,
                "figures": [str(p) for p in written], "notes": ident.notes, "excitation": ident.excitation,
                "identified": ident.to_dict(),
                "estimates": {e.name: {"value": e.value, "ci95": e.ci, "unit": e.unit, "run_value": e.true,
                                       "reliable": e.reliable, "why": e.why} for e in ident.estimates}}
    span = "; ".join(f"{r.label}, window {r.read('t')[0]:g} ... {r.read('t')[-1]:g} s" for r in runs)
    lines = [f"identified from {span} ({', '.join(f'{k}: {n} samples' for k, n in ident.samples.items())})",
             f"  {'parameter':<10}{'estimate':>14}  {'95 % CI':>12}  {'unit':<14}{'run value':>12}"]
    for e in ident.estimates:
        tv = f"{e.true:12.5g}" if e.true is not None else f"{'-':>12}"
        lines.append(f"  {e.name:<10}{e.value:>14.6g}  ±{e.ci:>11.3g}  {e.unit:<14}{tv}"
                     + ("" if e.reliable else "  (not determined: left out of the file)"))
    lines += [f"note: {n}" for n in ident.notes]
    lines.append(f"parameter file {pfile}" + (f" (the earlier one, of another identification, kept as "
                                               f"{kept.name})" if kept else ""))
    lines += [str(p) for p in written]
    return lines


def _keep_earlier(pfile: Path, text: str) -> Path | None:
    """An earlier parameter file at ``pfile`` that ``text`` would replace (another window,
    --what or runs), moved to the first free ``params.N.yaml`` beside it: never lost unasked."""
    if not pfile.exists() or pfile.read_text() == text:
        return None
    n = 1
    while (pfile.parent / f"{pfile.stem}.{n}{pfile.suffix}").exists():
        n += 1
    kept = pfile.parent / f"{pfile.stem}.{n}{pfile.suffix}"
    pfile.rename(kept)
    return kept


# ---------------------------------------------------------------- bode


@_guard
def do_bode(run_id: str, runs_dir: Path, window: str | None, input: str, output: str, fmax: float | None,
            nperseg: int | None, out: Path | None, fmt: str, json_out: bool):
    from hydrocli.analysis import plots
    from hydrocli.analysis.frf import excited_fmax, run_frf

    run = _load(runs_dir, run_id, window)
    band = ""
    if fmax is None and (fmax := excited_fmax(run)) is not None:
        band = " (the chirp's band; --fmax to change)"
    frf = run_frf(run, input, output, fmax, nperseg)
    target = _out_dir(run.path.parent / "bode", out)
    written = plots.save([(f"bode_{output}_over_{input}", plots.bode_figure(frf, run))], target, fmt)
    good = frf.coherence >= 0.9
    if json_out:
        d = {"run": run.run_id, "input": input, "output": output, "f_Hz": frf.f.tolist(),
             "magnitude": np.abs(frf.H).tolist(), "phase_deg": frf.phase_deg.tolist(),
             "coherence": frf.coherence.tolist(), "figures": [str(p) for p in written], "model_note": frf.model_note}
        if frf.model is not None:
            d["model_magnitude"] = np.abs(frf.model).tolist()
            d["model_phase_deg"] = np.degrees(np.unwrap(np.angle(frf.model))).tolist()
        return d
    lines = [f"FRF {output} / {input} of {run.label}: {frf.f.size} frequencies up to {frf.f[-1]:g} Hz{band}, "
             f"coherence >= 0.9 at {int(good.sum())}"]
    if frf.model is not None and good.any():
        ratio = np.abs(frf.H[good]) / np.abs(frf.model[good])
        dph = np.degrees(np.angle(frf.H[good] / frf.model[good]))
        lines.append(f"against the linearised model (coherent band): magnitude ratio {ratio.min():.4f} ... "
                     f"{ratio.max():.4f}, phase difference {dph.min():+.2f} ... {dph.max():+.2f} deg")
    lines.append(frf.model_note)
    lines += [str(p) for p in written]
    return lines


# ---------------------------------------------------------------- analyze


@_guard
def do_analyze(config: Path, overrides: list[str], sweeps: list[str], out: Path | None, fmt: str,
               json_out: bool, strict: bool, measured_map: Path | None):
    from hydrocli.analysis import plots
    from hydrocli.analysis import stability as S
    from hydrocli.config import load_config

    if measured_map is not None and not sweeps:
        raise CommandError("--measured: a measured map is compared with a predicted one: give the map's axes "
                           "with --sweep (e.g. --sweep k3=100,300)")
    cfg = load_config(config, overrides)
    if not sweeps:
        p = S.analyze(cfg)
        # a continuous-timing law is linearised sampled once a tick; its own loop is stable when its
        # continuous modes (T -> 0) all lie in the left half-plane: that is this config's verdict
        continuous = getattr(cfg.controller, "timing", None) == "continuous"
        own = all(lam.real < 0 for _, _, lam in p.modes) if continuous else p.stable
        if json_out:
            return {"config": str(config), **p.as_dict(), "timing": "continuous" if continuous else "sampled",
                    "config_stable": own}, (3 if strict and not own else 0)
        from hydrocli.core import units

        # in display units (bar, mm, µm for the spool): the state names say which quantity
        of = {"xv": "valve_position", "x4": "valve_position"}
        # (the piston at rest: its velocity is zero to the fixed point's precision, 1e-11 m/s)
        at_rest = {k: (0.0 if k == "x2" and abs(v) < 1e-9 else v) for k, v in p.operating_point.items()}
        lines = [f"{cfg.name}: loop linearised about its operating point "
                 + ", ".join(f"{k} = {units.fmt(v, p.operating_units.get(k, ''), of=of.get(k))}"
                             for k, v in at_rest.items())]
        lines.append("continuous-time modes (T -> 0):")
        lines.append(f"  {'wn rad/s':>10}  {'f Hz':>8}  {'zeta':>8}  eigenvalue")
        for wn, z, lam in sorted(p.modes):
            im = f"{lam.real:.4g} ± {abs(lam.imag):.4g}j" if abs(lam.imag) > 1e-9 else f"{lam.real:.4g}"
            lines.append(f"  {wn:>10.4g}  {wn / (2 * np.pi):>8.4g}  {z:>8.4f}  {im}")
        verdict = "stable" if p.stable else "UNSTABLE"
        if continuous:  # (the config's own verdict first, then what the sampled map says of its law)
            lines.append(f"continuous-timing loop (this config's controller): -> {'stable' if own else 'UNSTABLE'} "
                         f"({'every mode above in' if own else 'a mode above outside'} the left half-plane); "
                         f"the same law sampled at {1 / p.T:g} Hz: spectral radius {p.spectral_radius:.4f} "
                         f"-> {verdict}")
        else:
            lines.append(f"sampled loop at {1 / p.T:g} Hz: spectral radius {p.spectral_radius:.4f} -> {verdict}")
        lines += [f"linearised with {n}" for n in p.notes]
        return lines, (3 if strict and not own else 0)
    grid = sweep_grid(cfg, sweeps)
    if len(grid) > 2:
        raise CommandError("--sweep: at most two axes (a map)")
    cells = S.stability_map(cfg, grid)
    keys = list(grid)
    measured = _measured_map(measured_map, keys) if measured_map else None
    from hydrocli.storage import resolve_root

    target = _out_dir(resolve_root() / "analyze" / cfg.name, out)  # (the runs folder's analyze/: no run)
    title = f"Predicted stability of {cfg.name} (sampled loop, linearised)"
    written = plots.save([("stability_map", plots.stability_map_figure(cells, keys, title, measured))], target, fmt)
    agree = S.agreement(cells, measured) if measured else None
    if json_out:
        return {"config": str(config), "axes": keys, "figures": [str(p) for p in written],
                "cells": [{**c.values, "spectral_radius": c.spectral_radius, "verdict": c.verdict} for c in cells],
                **({"agreement": {"agree": agree[0], "compared": agree[1]}} if agree else {})}, 0
    lines = [f"{cfg.name}: predicted spectral radius of the sampled loop"]
    w = max(len(k) for k in keys)
    for c in cells:
        vals = "  ".join(f"{k}={v:<10g}" for k, v in c.values.items())
        lines.append(f"  {vals}  rho = {c.spectral_radius:.4f}  {c.verdict}")
    if agree:
        lines.append(f"agreement with the measured map: {agree[0]} of {agree[1]} cells")
    del w
    lines += [str(p) for p in written]
    return lines, 0


_OLD_RANGE = re.compile(r"^\s*([-+]?[\d.]+(?:[eE][-+]?\d+)?):([-+]?[\d.]+(?:[eE][-+]?\d+)?):(\d+)\s*$")


def _old_range(text: str, key: str, value) -> str | None:
    """The message for ``START:STOP:COUNT``, which is not the sweep grammar (Hydra reads it
    as a string), with the same values written in the grammar; None for any other value."""
    m = _OLD_RANGE.match(value) if isinstance(value, str) else None
    if m is None:
        return None
    a, b, n = float(m.group(1)), float(m.group(2)), int(m.group(3))
    if n < 2:
        return f"--sweep {short(text)}: START:STOP:COUNT is not the sweep grammar; list the values: {key}=A,B,C"
    log = a > 0 and b > 0 and max(a, b) / min(a, b) > 10
    vals = np.geomspace(a, b, n) if log else np.linspace(a, b, n)
    listed = ",".join(f"{v:.6g}" for v in vals)
    step = (b - a) / (n - 1)
    as_range = (f" or {key}='range({a:g},{b + (1 if step > 0 else -1):g},{step:g})'"
                if not log and all(float(v).is_integer() for v in (a, b, step)) else "")
    return (f"--sweep {short(text)}: START:STOP:COUNT is not the sweep grammar (Hydra's); write "
            f"{key}={listed}{as_range}")


def sweep_grid(cfg, sweeps: list[str]) -> dict[str, list]:
    """The ``--sweep`` axes in the sweep grammar (hydrocli.sweep.grammar: ``k3=100,500,1000``,
    ``controller.gains.k3='range(100,2001,380)'``), keys expanded to their full path."""
    from hydrocli.sweep import grammar

    resolved = cfg.resolved()
    grid: dict[str, list] = {}
    for text in sweeps:
        o = grammar.parse(text)
        where = f"--sweep {short(text)}"
        if not o.is_axis:
            raise CommandError(_old_range(text, o.key, o.value) or
                               f"{where}: one value; an axis needs several ({o.key}=100,500,1000 or "
                               f"{o.key}='range(100,2001,380)')")
        if o.op != "set":
            raise CommandError(f"{where}: {o.prefix}KEY is for a fixed override (give it as one); an axis is "
                               "KEY=V1,V2,...")
        key = grammar.resolve_key(o.key, resolved, where)
        if key in grid:
            raise CommandError(f"{where}: {key} is swept twice")
        grid[key] = list(o.values)
    return grid


def _measured_map(path: Path, keys: list[str]) -> dict:
    """A measured sweep map: a CSV with one column per axis and a ``verdict`` (or ``stable``) column."""
    import csv

    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise CommandError(f"--measured {path}: cannot read ({exc.strerror})") from None
    out = {}
    for i, r in enumerate(rows, start=2):
        try:
            key = tuple(float(r[k]) for k in keys)
        except (KeyError, ValueError):
            raise CommandError(f"--measured {path}:{i}: needs numeric columns {', '.join(keys)}") from None
        v = (r.get("verdict") or r.get("stable") or "").strip().lower()
        if v in ("stable", "true", "1", "yes"):
            out[key] = "stable"
        elif v in ("unstable", "false", "0", "no") or v.startswith("unstable"):
            out[key] = "unstable"
    return out


# ---------------------------------------------------------------- export


@_guard
def do_export(run_id: str, runs_dir: Path, fmt: str, out: Path | None, window: str | None,
              signals: list[str] | None) -> list[str]:
    from hydrocli.analysis.export import SUFFIX, export

    run = _load(runs_dir, run_id, window)
    if fmt not in SUFFIX:
        raise CommandError(f"--format {fmt!r}: unsupported (allowed: {', '.join(SUFFIX)})")
    name = _export_name(run.run_id, window, signals) + SUFFIX[fmt]
    target = Path(out) if out is not None else run.path.parent / name
    if target.is_dir():
        target = target / name
    path = export(run, fmt, target, signals)
    return [str(path)]


def _export_name(run_id: str, window: str | None, signals: list[str] | None) -> str:
    """An export's file name without its suffix: the run id, and what part of the run it holds
    (``_t1-2`` for --window 1:2, the signals' names), so that a part never overwrites the whole."""
    name = run_id
    if window and window.replace(" ", "") not in ("-inf:inf", ":"):  # (the whole run: no part named)
        name += "_t" + re.sub(r"[^0-9A-Za-z.+-]", "-", window.strip())
    if signals:
        joined = "-".join(signals)
        name += "_" + (joined if len(joined) <= 60 else hashlib.sha256(",".join(signals).encode()).hexdigest()[:12])
    return name


def dumps(obj) -> str:
    return json.dumps(obj, default=lambda o: o.item() if hasattr(o, "item") else str(o))
