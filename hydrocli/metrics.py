"""Run metrics: scalars with units, computed on t >= metrics.settle_time.

* tracking error e = r - y of the tracked quantity (position m, pressure Pa as
  ``load_pressure`` against the desired pressure x3d when logged, force N), ``rms_error``, ``max_error`` and both in % of the
  reference amplitude; not for voltage references (open loop tracks nothing);
* min, max and peak-to-peak of each state and of the command;
* ``command_rms`` and ``saturated_fraction`` (ticks at the command limit).

When the settle time is past the end of the run, the whole run is used (``window``).

Metric functions take the signal dict and return {name: (value, unit)}; more
can be registered in ``EXTRA`` (the nonlinear controllers add theirs).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

TRACKED = {"position": "position", "pressure": "load_pressure", "force": "force"}
STATES = (("position", "m"), ("velocity", "m/s"), ("load_pressure", "Pa"), ("valve_position", "m"),
          ("command", "V"), ("force", "N"))

#: extra metric functions: f(signals, mask, cfg) -> {name: (value, unit)}
EXTRA: list[Callable] = []


def window(t: np.ndarray, cfg) -> np.ndarray:
    """Ticks the metrics use: t >= settle_time, or the whole run when nothing is left
    (a run shortened below its preset's settle time, or stopped early)."""
    mask = t >= cfg.metrics.settle_time
    return mask if mask.any() else np.ones_like(t, dtype=bool)


def window_note(cfg, t_end: float) -> str:
    """'' or a one-line note that the metrics fell back to the whole run."""
    if cfg.metrics.settle_time > t_end:
        return (f"metrics.settle_time ({cfg.metrics.settle_time:g} s) is past the end of the run "
                f"({t_end:g} s): metrics use the whole run")
    return ""


def _extras_registered() -> None:
    from hydrocli import tracking_metrics  # noqa: F401  (registers into EXTRA)


def compute(signals: dict[str, np.ndarray], cfg, status: str) -> dict[str, tuple[float, str]]:
    t = signals["t"]
    out: dict[str, tuple[float, str]] = {}
    if t.size == 0:
        return out
    mask = window(t, cfg)
    q = cfg.reference.quantity
    if q in TRACKED and TRACKED[q] in signals:
        unit = {"position": "m", "pressure": "Pa", "force": "N"}[q]
        # pressure: against the desired pressure x3d (reference + friction feed-forward)
        desired = signals.get("pressure_desired", signals["reference"]) if q == "pressure" else signals["reference"]
        e = desired[mask] - signals[TRACKED[q]][mask]
        rms, mx = float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))
        out["rms_error"] = (rms, unit)
        out["max_error"] = (mx, unit)
        amp = abs(cfg.reference.amplitude)
        if amp > 0:
            out["rms_error_pct"] = (100.0 * rms / amp, "%")
            out["max_error_pct"] = (100.0 * mx / amp, "%")
    for name, unit in STATES:
        if name in signals:
            v = signals[name][mask]
            v = v[np.isfinite(v)]
            if v.size:
                out[f"{name}_min"] = (float(v.min()), unit)
                out[f"{name}_max"] = (float(v.max()), unit)
                out[f"{name}_p2p"] = (float(v.max() - v.min()), unit)
    u = signals["command"][mask]
    if u.size:
        out["command_rms"] = (float(np.sqrt(np.mean(u * u))), "V")
        out["saturated_fraction"] = (float(np.mean(np.abs(u) >= cfg.command_limit * (1 - 1e-12))), "1")
    _extras_registered()
    for f in EXTRA:
        out.update(f(signals, mask, cfg))
    return out


def stability(signals: dict[str, np.ndarray], cfg) -> str:
    """'stable', or 'unstable: <reasons>' after the settle time (see tracking_metrics)."""
    from hydrocli.tracking_metrics import stability_reasons

    t = signals["t"]
    if t.size == 0:
        return "unknown: no ticks"
    mask = window(t, cfg)
    reasons = stability_reasons(signals, mask, cfg)
    return "unstable: " + "; ".join(reasons) if reasons else "stable"


#: metrics shown by ``hydroservo list`` when present
KEY_METRICS = ("rms_error_pct", "phase_lag", "gamma_hat_ratio", "stable", "position_p2p", "velocity_max")
