"""Timing metrics of a run in wall-clock time (a ``daq`` run), listed in hydrocli.judge.metrics.EXTRA.

Keyed on the signals, not the backend: a run that logged ``tick_lateness`` gets, over
every tick (timing matters in the pre-phase too, so not only the metrics window):

* ``tick_lateness_p50``, ``_p99``, ``_max`` [s]: start of tick k minus its deadline t0 + k*T;
* ``tick_compute_p50``, ``_p99``, ``_max`` [s]: I/O + controller time per tick;
* ``tick_overruns`` [1]: ticks later than ``backend.timing.overrun.threshold`` (one period
  when null).
"""

from __future__ import annotations

import numpy as np


def timing(signals: dict, mask: np.ndarray, cfg) -> dict[str, tuple[float, str]]:
    out: dict[str, tuple[float, str]] = {}
    if "tick_lateness" not in signals:
        return out
    for name in ("tick_lateness", "tick_compute"):
        v = signals.get(name)
        if v is None:
            continue
        v = v[np.isfinite(v)]
        if v.size:
            p50, p99 = np.percentile(v, [50, 99])
            out[f"{name}_p50"] = (float(p50), "s")
            out[f"{name}_p99"] = (float(p99), "s")
            out[f"{name}_max"] = (float(v.max()), "s")
    thr = getattr(getattr(getattr(cfg.backend, "timing", None), "overrun", None), "threshold", None)
    thr = thr if thr is not None else cfg.T
    late = signals["tick_lateness"]
    out["tick_overruns"] = (float(np.sum(late[np.isfinite(late)] > thr)), "1")
    return out
