"""Run metrics: scalars with units, computed on t >= metrics.settle_time.

* tracking error e = r - y of the tracked quantity (position m, pressure Pa as
  ``load_pressure`` against the desired pressure x3d when logged, force N), ``rms_error``, ``max_error`` and both in % of the
  reference amplitude; not for voltage references (open loop tracks nothing);
* min, max and peak-to-peak of each state and of the command;
* ``command_rms`` and ``saturated_fraction`` (ticks at the command limit).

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


def _extras_registered() -> None:
    from hydrocli import tracking_metrics  # noqa: F401  (registers into EXTRA)


def compute(signals: dict[str, np.ndarray], cfg, status: str) -> dict[str, tuple[float, str]]:
    t = signals["t"]
    out: dict[str, tuple[float, str]] = {}
    if t.size == 0:
        return out
    mask = t >= cfg.metrics.settle_time
    if not mask.any():
        mask = np.ones_like(t, dtype=bool)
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


#: metrics shown by ``hydroservo list`` when present
KEY_METRICS = ("rms_error_pct", "phase_lag", "gamma_hat_ratio", "stable", "position_p2p", "velocity_max")
