"""Metrics of the tracking controllers (thesis chapters 3-6), listed in hydrocli.metrics.EXTRA.

On t >= settle_time:

* ``phase_lag``: lag of the tracked signal behind its desired signal at the reference
  frequency, from least-squares fitted sinusoids a*sin + b*cos + c [deg]; ``gain_ratio``
  the ratio of the fitted amplitudes (sine references only);
* ``valve_rms_error``: RMS of x4d - x4 [m];
* ``gamma_hat_final``, ``gamma_hat_ratio`` (to the plant's true gamma = Cv/Ch, sim) and
  ``gamma_hat_p2p_pct``: its peak-to-peak over the last two reference periods in % of
  its mean (the thesis: within 0.8 %); per direction too when directional;
``stability_reasons`` gives the verdict behind the ``stable`` metric (hydrocli.metrics.evaluate):
after settling every logged signal is finite, neither the stroke limit nor the supply
pressure is reached, no adaptive estimate sits on its projection bound, and (sensors on)
no channel reads at its converter's rail.
"""

from __future__ import annotations

import numpy as np

from hydrocli.signals import truth_or_measured


def fit_sinusoid(t: np.ndarray, y: np.ndarray, f: float) -> tuple[float, float, float]:
    """(amplitude, phase rad, offset) of the least-squares fit y ~ A sin(2 pi f t + phase) + c."""
    w = 2.0 * np.pi * f
    M = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (a, b, c), *_ = np.linalg.lstsq(M, y, rcond=None)
    return float(np.hypot(a, b)), float(np.arctan2(b, a)), float(c)


def tracked_pair(signals: dict, quantity: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(desired, actual) of the tracked quantity: x3d vs PL for pressure, F_ref vs F for force."""
    if quantity == "pressure":
        desired = signals.get("pressure_desired", signals.get("reference"))
        return desired, signals["load_pressure"]
    if quantity == "force" and "force" in signals:
        return signals["reference"], signals["force"]
    if quantity == "position":
        return signals["reference"], signals["position"]
    return None


def tracking(signals: dict, mask: np.ndarray, cfg) -> dict[str, tuple[float, str]]:
    out: dict[str, tuple[float, str]] = {}
    t = signals["t"][mask]
    q = cfg.reference.quantity
    pair = tracked_pair(signals, q)
    if pair is not None and cfg.reference.kind == "sine" and t.size > 10:
        des, act = pair[0][mask], pair[1][mask]
        if np.all(np.isfinite(des)) and np.all(np.isfinite(act)):
            f = cfg.reference.frequency
            a_d, p_d, _ = fit_sinusoid(t, des, f)
            a_a, p_a, _ = fit_sinusoid(t, act, f)
            lag = np.degrees(p_d - p_a)
            out["phase_lag"] = (float((lag + 180.0) % 360.0 - 180.0), "deg")
            out["gain_ratio"] = (a_a / a_d if a_d > 0 else float("nan"), "1")
    if "valve_desired" in signals:
        e = (signals["valve_desired"] - signals["valve_position"])[mask]
        e = e[np.isfinite(e)]
        if e.size:
            out["valve_rms_error"] = (float(np.sqrt(np.mean(e * e))), "m")
    P = cfg.plant.parameters()
    if "gamma_hat" in signals and cfg.controller.type == "adaptive_backstepping":
        period = 1.0 / cfg.reference.frequency if cfg.reference.kind in ("sine", "square") else 1.0
        tt = signals["t"]
        last = tt >= tt[-1] - 2.0 * period
        for name in ("gamma_hat", "gamma_hat_upper", "gamma_hat_lower"):
            if name in signals:
                g = signals[name]
                g_end = g[last][np.isfinite(g[last])]
                if g_end.size:
                    suffix = name[len("gamma_hat"):]
                    out[f"gamma_hat{suffix}_final"] = (float(g_end[-1]), "Pa^0.5/(m s)")
                    out[f"gamma_hat{suffix}_ratio"] = (float(g_end[-1] / P.gamma), "1")
                    out[f"gamma_hat{suffix}_p2p_pct"] = (float(100.0 * np.ptp(g_end) / np.mean(g_end)), "%")
    return out


def stability_reasons(signals: dict, mask: np.ndarray, cfg) -> list[str]:
    """Why a run counts as unstable after settling (empty list: stable)."""
    P = cfg.plant.parameters()
    reasons = []
    bad = [k for k, v in signals.items() if k != "phase" and not np.all(np.isfinite(v[mask]))]
    if bad:
        reasons.append(f"non-finite {', '.join(sorted(bad)[:3])}")
    x = np.abs(truth_or_measured(signals, "position")[mask])
    if np.any(x >= P.x_max * (1 - 1e-9)):
        reasons.append(f"stroke limit |x1| = {P.x_max:g} m reached")
    pl = np.abs(truth_or_measured(signals, "load_pressure")[mask])
    if np.any(pl >= P.Ps * (1 - 1e-9)):
        reasons.append(f"supply pressure |PL| = {P.Ps:g} Pa reached")
    if cfg.sensors.enabled:
        for name, ch in cfg.sensors.channels().items():
            lo, hi = ch.span
            v = signals.get(name)  # the measured channel (hydrocli.signals.MEASURED)
            if v is not None and v[mask].size:
                at = np.mean((v[mask] <= lo) | (v[mask] >= hi))
                if at > 0:
                    reasons.append(f"{name} channel at its converter's rail for {100 * at:.1f} % of the ticks "
                                   f"(span {lo:.4g}..{hi:.4g}; set sensors.{name}.offset to centre it)")
    ad = getattr(cfg.controller, "adaptation", None)
    if ad is not None:
        # imported here: `hydroservo list` reads KEY_METRICS through this module without numba
        from hydrocli.controllers.backstepping import controller_model

        gamma = controller_model(cfg.controller, P).gamma
        lo, hi = ad.gamma_min * gamma, ad.gamma_max * gamma
        for name in ("gamma_hat", "gamma_hat_upper", "gamma_hat_lower"):
            if name in signals:
                g = signals[name][mask]
                at = np.mean((g <= lo * (1 + 1e-9)) | (g >= hi * (1 - 1e-9))) if g.size else 0.0
                if at > 0:
                    reasons.append(f"{name} on its projection bound for {100 * at:.1f} % of the ticks")
    return reasons
