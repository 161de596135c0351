"""Compare runs: metrics side by side, fit metrics per shared signal, and a like-for-like
re-run of a simulation on a measured run's command trace.

Fit metrics of each run against the first (the reference, e.g. the measured run), per
signal both hold, over the window (the first run's, or ``--window``), after putting the
other run on the first run's time base (linear interpolation):

    NRMSE      rms(y - y_ref) / (max(y_ref) - min(y_ref))          [1]
    max error  max |y - y_ref|                                     [signal unit]
    lag        the shift that maximises the cross-correlation of the mean-removed
               signals, with parabolic refinement; > 0 when y lags y_ref   [s]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hydrocli.analysis.runs import Run, RunError
from hydrocli import storage
from hydrocli.core import units

#: the signals compared by default, when both runs hold them
DEFAULT_SIGNALS = ("position", "load_pressure", "valve_position", "command", "force", "velocity_true")


@dataclass
class Fit:
    signal: str
    unit: str
    nrmse: float
    max_error: float
    lag: float


def on_base(ref: Run, other: Run, name: str) -> np.ndarray:
    """``other``'s signal on ``ref``'s time base (window), NaN outside its record."""
    t_ref = ref.read("t")
    t_o = other.read("t", whole_record=True)
    y = other.read(name, whole_record=True)
    return np.interp(t_ref, t_o, y, left=np.nan, right=np.nan)


def lag_seconds(a: np.ndarray, b: np.ndarray, dt: float, max_lag: int | None = None) -> float:
    """Lag of b behind a [s] by cross-correlation (FFT), parabolic peak refinement."""
    ok = np.isfinite(a) & np.isfinite(b)
    a = a[ok] - np.mean(a[ok])
    b = b[ok] - np.mean(b[ok])
    n = a.size
    if n < 8 or not np.any(a) or not np.any(b):
        return float("nan")
    m = 1 << int(np.ceil(np.log2(2 * n)))
    xc = np.fft.irfft(np.conj(np.fft.rfft(a, m)) * np.fft.rfft(b, m), m)
    max_lag = max_lag or n // 4
    lags = np.concatenate([np.arange(0, max_lag + 1), np.arange(-max_lag, 0)])
    vals = np.concatenate([xc[: max_lag + 1], xc[-max_lag:]])
    i = int(np.argmax(vals))
    k = lags[i]
    # parabolic refinement around the peak
    def at(j):
        return xc[j % m]
    y0, y1, y2 = at(k - 1), at(k), at(k + 1)
    den = y0 - 2 * y1 + y2
    frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return float((k + frac) * dt)


def fit_metrics(ref: Run, other: Run, signals: list[str] | None = None) -> list[Fit]:
    names = signals or [s for s in DEFAULT_SIGNALS if s in ref and s in other]
    out = []
    dt = 1.0 / ref.rate
    for s in names:
        if s not in ref or s not in other:
            raise RunError(f"--signal: {s!r} is not in both {ref.run_id} and {other.run_id}")
        a = ref.read(s)
        b = on_base(ref, other, s)
        ok = np.isfinite(a) & np.isfinite(b)
        if ok.sum() < 8:
            t = ref.read("t")
            raise RunError(f"runs {ref.run_id} and {other.run_id} overlap in fewer than 8 samples of the window "
                           f"{t[0]:g} ... {t[-1]:g} s" + (f" ({ref.window_note})" if ref.window_note else "")
                           + "; give one they share with --window T0:T1")
        e = b[ok] - a[ok]
        span = float(np.max(a[ok]) - np.min(a[ok]))
        nrmse = float(np.sqrt(np.mean(e * e)) / span) if span > 0 else float("nan")
        out.append(Fit(s, ref.units.get(s, ""), nrmse, float(np.max(np.abs(e))), lag_seconds(a, b, dt)))
    return out


def metrics_table(runs: list[Run]) -> tuple[list[str], dict[str, list[str]]]:
    """(metric names, {run label: formatted values}) of the stored metrics, side by side, in
    the display units of hydrocli.core.units (each metric's by its name: a valve's in µm)."""
    per = []
    for r in runs:
        try:
            per.append(storage.read_info(r.path).metrics)
        except storage.StoreError:
            per.append({})
    names = []
    for m in per:
        names += [k for k in m if k not in names]
    table = {r.label: [units.fmt(*m[k], of=k) if k in m else "-" for k in names] for r, m in zip(runs, per)}
    return names, table


def command_table(run: Run, target: Path) -> Path:
    """Write the measured run's whole command trace as a ``table`` reference CSV (time, V)."""
    if "command" not in run:
        raise RunError(f"run {run.run_id} has no 'command' signal to re-run on (import it with --map command=...)")
    t = run.read("t", whole_record=True)
    u = run.read("command", whole_record=True)
    target.parent.mkdir(parents=True, exist_ok=True)
    with open(target, "w") as fh:
        fh.write("time,value\n")
        np.savetxt(fh, np.column_stack([t, u]), delimiter=",", fmt="%.10g")
    return target


def twin_config(config: Path, run: Run, table: Path, overrides: list[str] | None = None):
    """``config`` re-targeted on the measured run's command: its plant, sensors and integration,
    driven open loop by a voltage table reference of the command, over the run's duration and
    rate, with the run's settle time.  The config's own controller and reference are replaced."""
    from hydrocli.config import ConfigError, load_config, validate_dict

    rate = run.rate
    dur = float(run.read("t", whole_record=True).size / rate)
    try:
        cfg = load_config(config, list(overrides or []))
        raw = cfg.resolved()
        raw["controller"] = {"type": "open_loop"}
        raw["reference"] = {"kind": "table", "quantity": "voltage", "file": str(table.resolve())}
        raw.update(duration=dur, rate=rate, metrics={"settle_time": run.settle_time})
        return validate_dict(raw, f"{config} (re-run on the command of {run.run_id})")
    except ConfigError as exc:
        raise RunError(str(exc)) from None


__all__ = ["Fit", "fit_metrics", "metrics_table", "lag_seconds", "on_base", "command_table", "twin_config"]
