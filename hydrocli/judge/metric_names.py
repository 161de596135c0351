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

#: the signals whose min, max and peak-to-peak are metrics (``hydrocli.judge.metrics.STATES``'s
#: names: tests/test_fast_list.py checks that the two agree)
STATE_NAMES = ("position", "velocity_true", "velocity_estimate", "load_pressure", "valve_position", "command",
               "force")


def _all() -> frozenset:
    names = {"rms_error", "max_error", "rms_error_pct", "max_error_pct", "command_rms", "saturated_fraction",
             "stable", "substeps_mean",
             # the verdict's evidence (hydrocli.judge.verdict)
             "oscillation_frequency", "oscillation_amplitude", "oscillation_amplitude_pct",
             "oscillation_band_fraction", "plant_oscillation_frequency", "plant_oscillation_amplitude_pct",
             "plant_oscillation_band_fraction",
             # the tracking metrics (hydrocli.judge.tracking_metrics)
             "phase_lag", "gain_ratio", "overshoot_pct", "valve_rms_error", "valve_rms_error_pct",
             "gamma_hat_direction_gap_pct", "observer_pole_max", "observer_output_cutoff",
             "observer_acceleration_cutoff", "tick_overruns"}
    names |= {f"{s}_{x}" for s in STATE_NAMES for x in ("min", "max", "p2p")}
    names |= {f"{f}_{e}" for f in ("force", "load_force") for e in ("rms_error", "max_error", "rms_error_pct",
                                                                     "max_error_pct")}
    names |= {f"gamma_hat{s}_{x}" for s in ("", "_upper", "_lower") for x in ("final", "ratio", "p2p_pct")}
    names |= {f"observer_gain_{n}" for n in ("position", "velocity", "force")}
    names |= {f"{t}_{q}" for t in ("tick_lateness", "tick_compute") for q in ("p50", "p99", "max")}
    return frozenset(names)


#: every metric a run can have (the table's columns a sweep file's ``metrics:`` may name;
#: tests/test_fast_list.py checks that every shipped preset's metrics are among them)
ALL_METRICS: frozenset = _all()

__all__ = ["KEY_METRICS", "ALL_METRICS", "STATE_NAMES"]
