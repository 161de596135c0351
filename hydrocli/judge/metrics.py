"""Run metrics: scalars with units, computed on the metrics window (``window``).

* tracking error e = desired - actual of the tracked quantity (position m; pressure Pa,
  ``load_pressure`` against the desired pressure x3d when logged; force N, against the
  force estimate F_est that the thesis plots; hydrocli.judge.tracking_metrics adds the errors
  against F = A*PL - Ff where the run has it),
  ``rms_error``, ``max_error`` and both in % of the amplitude the reference has
  (``reference_amplitude``: |amplitude| of a sine, square or chirp, half the peak-to-peak
  of a table over the window, none for a constant); not for voltage references (open loop
  tracks nothing);
* min, max and peak-to-peak of each state and of the command;
* ``command_rms`` and ``saturated_fraction`` (ticks at the command limit);
* the tracking metrics of hydrocli.judge.tracking_metrics, listed in ``EXTRA`` (a new family
  of metrics joins with one line);
* the verdict (hydrocli.judge.verdict: stable, limit_cycle, saturated, hit_limit, diverged, failed), its
  evidence and ``stable`` (1/0) (``evaluate``).

The window is t >= settle_time, restricted to the tracking phase when a supervisor ran
first; when that leaves nothing (a run shortened below its preset's settle time, or
stopped early) the whole run is used and ``window_note`` says so.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from hydrocli.judge import tracking_metrics, verdict
from hydrocli.judge.failure import failure
from hydrocli.backends import timing_metrics
from hydrocli.judge.metric_names import KEY_METRICS  # noqa: F401 (the table of list's metrics, re-exported)

TRACKED = {"position": "position", "pressure": "load_pressure", "force": "force_estimate"}
UNITS = {"position": "m", "pressure": "Pa", "force": "N"}
#: signals summarised by min/max/p2p, where the run has them (hydrocli.model.signals): the measured
#: channels on every backend, the true velocity and force in sim, the estimate everywhere
STATES = (("position", "m"), ("velocity_true", "m/s"), ("velocity_estimate", "m/s"), ("load_pressure", "Pa"),
          ("valve_position", "m"), ("command", "V"), ("force", "N"))

def substeps(signals: dict[str, np.ndarray], mask: np.ndarray, cfg) -> dict[str, tuple[float, str]]:
    """``substeps_mean``: RK4 substeps per period over the whole run (substeps: auto; compare
    with a fixed N, whose cost is N per period)."""
    s = signals.get("substeps_used")
    return {"substeps_mean": (float(np.nanmean(s)), "1")} if s is not None and s.size else {}


#: extra metric functions: f(signals, mask, cfg) -> {name: (value, unit)}
EXTRA: list[Callable] = [tracking_metrics.tracking, tracking_metrics.observer_gains, timing_metrics.timing,
                         substeps]

#: metrics shown by ``hydroservo list`` when present: ``KEY_METRICS`` (name -> units), imported
#: above from hydrocli.judge.metric_names, where ``list`` reads it without numpy


def window(signals: dict[str, np.ndarray], cfg) -> np.ndarray:
    """Boolean mask of the ticks the metrics use (see the module docstring)."""
    t = signals["t"]
    phase = signals.get("phase")
    base = phase == 1.0 if phase is not None else np.ones_like(t, dtype=bool)
    if not base.any():
        base = np.ones_like(t, dtype=bool)
    mask = base & (t >= cfg.metrics.settle_time)
    return mask if mask.any() else base


def as_index(mask: np.ndarray):
    """``mask`` as a ``slice`` when its ticks are one run (t >= settle_time within one phase: the
    usual case), else ``mask`` itself.  Indexing by either gives the same elements in the same
    order (so the same metrics, bit for bit); the slice gives views, not copies, of the signals
    (a 10-s run has ~40 signals of 10 000 samples, indexed several times each)."""
    idx = np.flatnonzero(mask)
    if idx.size and int(idx[-1]) - int(idx[0]) + 1 == idx.size:
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return mask


def window_note(cfg, t_end: float) -> str:
    """'' or a one-line note that the metrics fell back to the whole run."""
    if cfg.metrics.settle_time > t_end:
        return (f"metrics.settle_time ({cfg.metrics.settle_time:g} s) is past the end of the run "
                f"({t_end:g} s): metrics use the whole run")
    return ""


def reference_amplitude(r: np.ndarray, cfg) -> float:
    """The amplitude the reference actually has, the base of the % errors: ``|amplitude|``
    for sine, square and chirp; half the peak-to-peak of r over the window for a table;
    0 (no % errors) for a constant, which has none."""
    kind = cfg.reference.kind
    if kind in ("sine", "square", "chirp"):
        return abs(cfg.reference.amplitude)
    if kind == "table" and r.size:
        return float(np.max(r) - np.min(r)) / 2.0
    return 0.0


def compute(signals: dict[str, np.ndarray], cfg, mask=None) -> dict[str, tuple[float, str]]:
    """Every metric but the stability verdict (see ``evaluate``); ``mask``: the window
    (``window``, or ``as_index`` of it), made here when not given.  A consumer of ``mask`` only
    indexes with it and never writes into what it gets (a slice gives views)."""
    t = signals["t"]
    out: dict[str, tuple[float, str]] = {}
    if t.size == 0:
        return out
    if mask is None:
        mask = as_index(window(signals, cfg))
    q = cfg.reference.quantity
    if q in TRACKED and TRACKED[q] in signals:
        desired = signals.get("pressure_desired", signals["reference"]) if q == "pressure" else signals["reference"]
        e = desired[mask] - signals[TRACKED[q]][mask]
        rms, mx = float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))
        out["rms_error"] = (rms, UNITS[q])
        out["max_error"] = (mx, UNITS[q])
        amp = reference_amplitude(signals["reference"][mask], cfg)
        if amp > 0:
            out["rms_error_pct"] = (100.0 * rms / amp, "%")
            out["max_error_pct"] = (100.0 * mx / amp, "%")
    for name, unit in STATES:
        if name in signals:
            v = signals[name][mask]
            if not v.size:
                continue
            lo, hi = v.min(), v.max()
            if not (np.isfinite(lo) and np.isfinite(hi)):  # (a NaN or inf in v: over its finite values)
                v = v[np.isfinite(v)]
                if not v.size:
                    continue
                lo, hi = v.min(), v.max()
            out[f"{name}_min"] = (float(lo), unit)
            out[f"{name}_max"] = (float(hi), unit)
            out[f"{name}_p2p"] = (float(hi - lo), unit)
    u = signals["command"][mask]
    if u.size:
        out["command_rms"] = (float(np.sqrt(np.mean(u * u))), "V")
        out["saturated_fraction"] = (float(np.mean(np.abs(u) >= cfg.command_limit * (1 - 1e-12))), "1")
    for f in EXTRA:
        out.update(f(signals, mask, cfg))
    return out


def judge(signals: dict[str, np.ndarray], cfg, status: str = "complete", reason: str = "") -> tuple[
        dict[str, tuple[float, str]], verdict.Verdict]:
    """(every metric with the verdict's evidence and ``stable``, the verdict) of a run; ``status``
    and ``reason`` are the run's (a failed run is never stable)."""
    mask = as_index(window(signals, cfg)) if signals["t"].size else None
    with tracking_metrics.designs_shared():  # (the fits of the metrics and of the verdict share their designs)
        out = compute(signals, cfg, mask)
        if mask is None:
            # nothing to judge, so nothing is shown to be stable
            v = verdict.Verdict(failure(reason) if status == "failed" else "diverged",
                                f"no ticks were run{': ' + reason if reason else ''}")
        else:
            v = verdict.judge(signals, mask, cfg, status, reason)
    out.update(v.evidence)
    out["stable"] = (1.0 if v.stable else 0.0, "1")
    return out, v


def evaluate(signals: dict[str, np.ndarray], cfg, status: str = "complete", reason: str = "") -> tuple[
        dict[str, tuple[float, str]], str]:
    """(metrics with ``stable``, 'stable' or '<verdict>: <reason>') of a run (see ``judge``)."""
    out, v = judge(signals, cfg, status, reason)
    return out, v.summary()
