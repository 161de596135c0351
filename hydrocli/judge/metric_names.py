"""The metrics ``hydroservo list`` shows, by name, with their units: a table that imports
nothing, so that ``list`` never loads numpy (under 0.3 s whole-process).

The one definition: ``hydrocli.judge.metrics.KEY_METRICS`` is this table; the metrics themselves
are computed by hydrocli.judge.metrics, hydrocli.judge.tracking_metrics and hydrocli.backends.timing_metrics
(tests/test_fast_list.py checks that each name here is one they produce, with these units).
"""

from __future__ import annotations

#: name -> units of the metrics shown by ``hydroservo list`` when a run has them, in this order
KEY_METRICS: dict[str, str] = {
    "rms_error_pct": "%",          # RMS tracking error in % of the reference amplitude (metrics)
    "force_rms_error_pct": "%",    # against F = A*PL - Ff (tracking_metrics)
    "load_force_rms_error_pct": "%",  # against F_load = k*(x1 - x_s), the load cell's force (tracking_metrics)
    "phase_lag": "deg",            # fitted sinusoid, actual behind desired (tracking_metrics)
    "gamma_hat_ratio": "1",        # adaptive gamma estimate / true Cv/Ch (tracking_metrics)
    "stable": "1",                 # 1 if the verdict is stable (metrics, verdict)
    "position_p2p": "m",           # peak-to-peak of x1 (metrics)
    "velocity_true_max": "m/s",    # max of the true velocity, sim (metrics)
    "tick_lateness_p99": "s",      # wall-clock timing of a paced run (backends.timing_metrics)
    "tick_overruns": "1",
}

__all__ = ["KEY_METRICS"]
