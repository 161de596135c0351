"""One verdict per run: ``stable``, ``limit_cycle``, ``saturated``, ``hit_limit``, ``diverged`` or
``failed``.

Judged on the metrics window (t >= settle_time, tracking phase), first match wins:

1. ``diverged``: the run failed because the loop diverged (a non-finite state or command,
   beyond the divergence bounds, a rig's safety limit: hydrocli.judge.failure), or a logged signal is
   non-finite in the window; ``failed``: the run failed for any other reason (an exception, a
   DAQ error, an overrun), which says nothing of the loop.  A failed run is never ``stable``.
2. ``hit_limit``: the stroke limit |x1| = x_max or the supply pressure |PL| = Ps is reached,
   a sensor channel reads at its converter's rail, or an adaptive estimate sits on its
   projection bound.
3. ``saturated``: the command is at its limit for at least ``SATURATED_FRACTION`` of the
   window (the loop is open: it only pushes one way, or bangs between the limits).
4. ``limit_cycle``: a sustained oscillation that no limit stops.  The tracking error (desired
   minus actual of the tracked quantity: x3d - PL, F_ref - F_est (or F), r - x1; r - u for
   voltage references, an open loop, whose plant is judged by its health signals below)
   minus its least-squares fit at the reference frequency and its first ``HARMONICS``
   harmonics leaves a residual; its Hann-windowed spectrum above the
   fitted harmonics has a peak at ``oscillation_frequency`` with sinusoid amplitude
   ``oscillation_amplitude``.  A limit cycle is a peak of at least ``CYCLE_AMPLITUDE`` of the
   reference amplitude that holds at least ``CYCLE_BAND_FRACTION`` of the residual's power
   within +/-5 % of its frequency (narrow band: chaotic stick-slip and sensor noise are broad).
   The same test runs on every signal the run has that shows the plant's health
   (``plant_signals``), not only on the tracked one: a tracked estimate (F_est, a filtered
   pressure) can look fine while the plant oscillates.  In sim these are the true states
   (``position_true``, ``load_pressure_true``, ``valve_position_true``), on a rig the measured
   channels (``position``, ``load_pressure``, ``valve_position``), each against its physical
   full scale (x_max, Ps, the spool stroke xv_max): a narrow-band peak of at least
   ``PLANT_CYCLE_AMPLITUDE`` of the full scale, or a nearly pure tone (at least
   ``PLANT_TONE_BAND_FRACTION`` of the residual power in its band) of at least
   ``PLANT_TONE_AMPLITUDE``, is a limit cycle of the plant.  Force runs add the
   load-force error F_ref - F_load (hydrocli.judge.tracking_metrics.load_force), against
   ``CYCLE_AMPLITUDE`` of the reference amplitude like the tracked error.  The reason names the
   signal, its frequency and amplitude.
5. ``stable`` otherwise.

The evidence goes into the metrics (``saturated_fraction``, ``oscillation_frequency``,
``oscillation_amplitude``, ``oscillation_amplitude_pct``, ``oscillation_band_fraction``;
``plant_oscillation_frequency``, ``plant_oscillation_amplitude_pct`` (% of that signal's full
scale) and ``plant_oscillation_band_fraction`` of the plant signal nearest its threshold;
``stable`` = 1/0) and the one-line reason into the run's ``verdict_reason`` attribute.
Measured on the shipped stable presets: plant peaks at most 2.3 % of full scale (the spool of
sim_ch4_pressure_tracking), 1.1 % for the pressure; the ch. 6 observer loop at k3 = 5000,
k4 = 3000 with the exact model (10 s), whose F_est error is 13 %, has a 37 %-of-Ps pressure
peak at 83 Hz with 97 % of the residual power in its band; its continuous-timing sim twin a
4.8 %-of-Ps pure tone at 75 Hz (96 % in its band); no stable preset has a plant peak above
0.6 of the residual power in its band.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from hydrocli.judge import fit_kernels
from hydrocli.judge.failure import failure
from hydrocli.model.signals import prefer, truth_or_measured
from hydrocli.model.sensors import UNITS as SENSOR_UNITS
from hydrocli.judge.tracking_metrics import (HARMONICS, design, harmonic_design, harmonic_fit, load_force,
                                             streamed_design)
from hydrocli.model.controllers.backstepping import controller_model

VERDICTS = ("stable", "limit_cycle", "saturated", "hit_limit", "diverged", "failed")
SATURATED_FRACTION = 0.9
CYCLE_AMPLITUDE = 0.25
CYCLE_BAND_FRACTION = 0.5
PLANT_CYCLE_AMPLITUDE = 0.05
PLANT_TONE_AMPLITUDE = 0.02
PLANT_TONE_BAND_FRACTION = 0.9
#: a table reference drives the frequencies where its spectrum holds at least this fraction of
#: its largest bin's power (1 % in amplitude): a peak there is the plant's forced response
DRIVEN_LEVEL = 1e-4
#: a residual oscillation at most this fraction of the reference amplitude is rounding error
#: (an exact sine minus its fit) and is not cited in the reason
ZERO_OSCILLATION = 1e-9


@dataclass
class Verdict:
    verdict: str
    reason: str
    evidence: dict[str, tuple[float, str]] = field(default_factory=dict)

    @property
    def stable(self) -> bool:
        return self.verdict == "stable"

    def summary(self) -> str:
        """'stable' or '<verdict>: <reason>' (the run's ``stability`` attribute)."""
        return "stable" if self.stable else f"{self.verdict}: {self.reason}"


def _finite(v: np.ndarray) -> bool:
    """Every value of v is finite: the compiled kernel (one pass, stops at the first that is
    not) for float64, else numpy (a non-finite value makes the sum non-finite, so a finite sum
    settles it; a non-finite sum, or an overflow, is checked value by value)."""
    if isinstance(v, np.ndarray) and v.dtype == np.float64 and v.ndim == 1:
        return bool(fit_kernels.all_finite(v))
    return bool(np.isfinite(np.add.reduce(v))) or bool(np.all(np.isfinite(v)))


@functools.lru_cache(maxsize=4)
def _hann(n: int) -> tuple[np.ndarray, float]:
    """(np.hanning(n) read-only, its sum): one per record length (a sweep's points share it)."""
    w = np.hanning(n)
    w.flags.writeable = False
    return w, float(w.sum())


def tracking_error(signals: dict, cfg) -> tuple[np.ndarray, str] | None:
    """(desired - actual, unit) of the tracked quantity; for a voltage reference (an open loop)
    the reference minus the command it asked for."""
    q = cfg.reference.quantity
    if q == "pressure":
        return prefer(signals, "pressure_desired", "reference") - signals["load_pressure"], "Pa"
    if q == "force":
        f = prefer(signals, "force_estimate", "force")
        return (signals["reference"] - f, "N") if f is not None else None
    if q == "position":
        return signals["reference"] - signals["position"], "m"
    # (an open loop: the command is asked for, so what it lacks is its error: zero unless the limit
    # clips it; the command itself had a table-driven reference judged a limit cycle of itself)
    return signals["reference"] - signals["command"], "V"


def oscillation(t: np.ndarray, e: np.ndarray, cfg) -> tuple[float, float, float]:
    """(frequency Hz, sinusoid amplitude, band power fraction) of the residual's spectral peak."""
    return oscillations(t, [e], cfg)[0]


def oscillations(t: np.ndarray, series: list[np.ndarray], cfg,
                 drive: np.ndarray | None = None) -> list[tuple[float, float, float]]:
    """``oscillation`` of each series over the same time axis: one design (made once per time
    axis and frequency: a run's series and a sweep's points share it), every residual in one
    pass over it.  ``drive``, the values of a ``table`` reference on that axis: the frequencies
    it drives (``_driven``) are left out of every series' peak search, as a periodic
    reference's harmonics are fitted out (a plant forced at 1 Hz by a table is no limit cycle
    at 1 Hz; one at a frequency the table does not drive still is)."""
    rc = cfg.reference
    harmonic = rc.kind in ("sine", "square")
    f_min = 0.0
    if harmonic:
        f_min = (HARMONICS + 0.5) * rc.frequency
    elif rc.kind == "chirp":
        f_min = 1.5 * max(rc.frequency, rc.frequency_end)

    if harmonic:  # [1, t - mean(t), sin(h w t), cos(h w t) for h = 1 .. HARMONICS]
        fit = harmonic_fit(t, rc.frequency, HARMONICS)
    else:  # [1, t - mean(t)]
        fit = design(("trend",), t, lambda: harmonic_design(t, 0.0, 0), lambda: streamed_design(t, 0.0, 0))
    if not series:
        return []
    residuals = fit.residuals(series + ([drive] if drive is not None else []))
    f = np.fft.rfftfreq(t.size, float(t[1] - t[0]))  # (the series' common frequency axis)
    df2 = 2.0 * (f[1] - f[0])
    sel = f > max(f_min, df2)
    if not sel.any():  # (nothing to search: no spectrum is needed)
        return [(0.0, 0.0, 0.0)] * len(series)
    batch = _spectra(residuals)
    if drive is not None:
        sel &= ~_driven((batch.pop() if batch is not None else _spectrum(residuals.pop()))[1], f, df2)
    # (unbatched, each series' spectrum is made as its peak is searched: one in memory at a time)
    spectra = batch if batch is not None else (_spectrum(res) for res in residuals)
    return [_peak(X, P, win_sum, f, sel, df2) for X, P, win_sum in spectra]


def _driven(P: np.ndarray, f: np.ndarray, df2: float) -> np.ndarray:
    """The frequencies (of ``f``) a reference drives: each bin of its Hann-windowed power
    spectrum (``P``, of the reference minus its trend) with at least ``DRIVEN_LEVEL`` of the largest
    bin's power, and the first ``HARMONICS`` multiples of the largest bin's frequency (the
    harmonics a nonlinear plant adds, as a periodic reference's are fitted out), each widened
    to the band a peak is judged in (+/-5 % of it, at least ``df2``)."""
    top = float(P.max()) if P.size else 0.0
    if not top > 0.0:
        return np.zeros(f.size, dtype=bool)
    hot = np.concatenate([f[P >= DRIVEN_LEVEL * top], f[int(np.argmax(P))] * np.arange(2, HARMONICS + 1)])
    half = np.maximum(0.05 * hot, df2)
    edges = np.zeros(f.size + 1, dtype=np.int64)  # (+1 where a band starts, -1 past its end)
    np.add.at(edges, np.searchsorted(f, hot - half, side="left"), 1)
    np.add.at(edges, np.searchsorted(f, hot + half, side="right"), -1)
    return np.cumsum(edges[:-1]) > 0


#: the most values (series x samples) whose spectra ``_spectra`` transforms in one call: a
#: 10-s point's series at 1 kHz, and a run's of up to about 30 s (their 2 MB of transforms in pages
#: the process has; a long run's would be fresh pages, and huge ones)
_BATCH_FFT = 1 << 17


def _spectrum(res: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(transform, power, window sum) of ``res`` Hann-windowed (``_hann``)."""
    win, win_sum = _hann(res.size)
    X = np.fft.rfft(res * win)
    return X, np.abs(X) ** 2, win_sum


def _spectra(residuals: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, float]] | None:
    """``_spectrum`` of each residual (all of one length) from one real FFT over the stacked
    series: numpy transforms each row as it would the series alone, bit for bit, in about half
    the time of a call per series (131 against 270 us for four 8,000-sample series); None for
    a single series or beyond ``_BATCH_FFT`` values (a long run: its spectra are made one at
    a time, with no second copy of its series)."""
    if len(residuals) < 2 or len(residuals) * residuals[0].size > _BATCH_FFT:
        return None
    win, win_sum = _hann(residuals[0].size)
    W = np.stack(residuals)
    W *= win
    X = np.fft.rfft(W, axis=-1)
    P = np.abs(X) ** 2
    return [(X[i], P[i], win_sum) for i in range(len(residuals))]


def _peak(X: np.ndarray, P: np.ndarray, win_sum: float, f: np.ndarray, sel: np.ndarray,
          df2: float) -> tuple[float, float, float]:
    """(frequency, amplitude, band fraction) of the largest peak within ``sel`` of a residual's
    Hann-windowed spectrum (``X``, power ``P``, window sum ``win_sum``: ``_spectrum``) over the
    frequencies ``f``; ``df2`` two frequency steps, the narrowest band."""
    if not sel.any():
        return 0.0, 0.0, 0.0
    i = int(np.argmax(np.where(sel, P, -1.0)))
    band = sel & (np.abs(f - f[i]) <= max(0.05 * f[i], df2))
    total = P[sel].sum()
    amp = 2.0 * np.abs(X[i]) / win_sum
    return float(f[i]), float(amp), float(P[band].sum() / total) if total > 0 else 0.0


@dataclass
class PlantSignal:
    """One signal that shows the plant's health, with the full scale its oscillation is judged against."""

    name: str
    values: np.ndarray
    unit: str
    scale: float          # full scale [unit]
    scale_name: str       # e.g. "Ps"
    threshold: float      # a limit cycle: amplitude >= threshold * scale (and a narrow band)


def plant_signals(signals: dict, cfg) -> list[PlantSignal]:
    """The plant's health signals of a run (module docstring, rule 4): the true states in sim,
    else the measured channels; the load-force error of a force run where F_load is known."""
    P = cfg.plant.parameters()
    out = []
    for name, unit, scale, what in (("position", "m", P.x_max, "the stroke x_max"),
                                    ("load_pressure", "Pa", P.Ps, "Ps"),
                                    ("valve_position", "m", P.xv_max, "the spool stroke")):
        key = f"{name}_true" if f"{name}_true" in signals else name
        if key in signals:
            out.append(PlantSignal(key, signals[key], unit, scale, what, PLANT_CYCLE_AMPLITUDE))
    if cfg.reference.quantity == "force":
        f = load_force(signals, cfg)
        if f is not None:
            out.append(PlantSignal("load-force error F_ref - F_load", signals["reference"] - f, "N", _scale(cfg),
                                   "the reference amplitude", CYCLE_AMPLITUDE))
    return out


def _plant_oscillation(plants: list[PlantSignal], peaks: list[tuple[float, float, float]]) -> tuple[dict, str, str]:
    """(evidence, '' or the reason of a plant limit cycle, a short note of the largest peak) of
    the plant signals and their ``oscillation``s."""
    worst = None
    for ps, (f, amp, frac) in zip(plants, peaks):
        rel = amp / ps.scale if ps.scale > 0 else 0.0
        cyc = rel >= ps.threshold and frac >= CYCLE_BAND_FRACTION
        if ps.threshold == PLANT_CYCLE_AMPLITUDE:
            cyc = cyc or (rel >= PLANT_TONE_AMPLITUDE and frac >= PLANT_TONE_BAND_FRACTION)
        key = (cyc, rel / ps.threshold if frac >= CYCLE_BAND_FRACTION else 0.0, rel / ps.threshold)
        if worst is None or key > worst[0]:
            worst = (key, ps, f, amp, rel, frac)
    if worst is None:
        return {}, "", ""
    (cyc, _, _), ps, f, amp, rel, frac = worst
    ev = {"plant_oscillation_frequency": (f, "Hz"), "plant_oscillation_amplitude_pct": (100.0 * rel, "%"),
          "plant_oscillation_band_fraction": (frac, "1")}
    text = (f"{ps.name} oscillates at {f:.1f} Hz, amplitude {amp:.3g} {ps.unit} ({100 * rel:.1f} % of "
            f"{ps.scale_name}), {100 * frac:.0f} % of its residual power in its band")
    return ev, (text if cyc else ""), f"largest plant peak: {text}"


def _scale(cfg) -> float:
    rc = cfg.reference
    if rc.kind in ("sine", "square", "chirp") and rc.amplitude != 0:
        return abs(rc.amplitude)
    return abs(rc.offset) if rc.offset != 0 else (abs(rc.amplitude) or 1.0)


def _limits(signals: dict, mask: np.ndarray, cfg) -> list[str]:
    P = cfg.plant.parameters()
    out = []

    def share(hit: np.ndarray) -> str:
        n = int(np.count_nonzero(hit))
        return f"{100 * n / hit.size:.1f} % of the window" if n >= 0.001 * hit.size else f"{n} ticks of {hit.size}"

    x = np.abs(truth_or_measured(signals, "position")[mask])
    if np.any(x >= P.x_max * (1 - 1e-9)):
        out.append(f"stroke limit |x1| = {P.x_max:g} m reached for "
                   f"{share(x >= P.x_max * (1 - 1e-9))}")
    pl = np.abs(truth_or_measured(signals, "load_pressure")[mask])
    if np.any(pl >= P.Ps * (1 - 1e-9)):
        out.append(f"supply pressure |PL| = {P.Ps:g} Pa reached for "
                   f"{share(pl >= P.Ps * (1 - 1e-9))}")
    if cfg.sensors.enabled:
        for name, ch in cfg.sensors.channels().items():
            lo, hi = ch.span
            v = signals.get(name)  # the measured channel (hydrocli.model.signals.MEASURED)
            if v is not None and v[mask].size:
                at = np.mean((v[mask] <= lo) | (v[mask] >= hi))
                if at > 0:
                    unit = f" {SENSOR_UNITS[name]}" if name in SENSOR_UNITS else ""
                    out.append(f"{name} channel at its converter's rail for {100 * at:.1f} % of the ticks "
                               f"(span {lo:.4g}{unit} to {hi:.4g}{unit}; set sensors.{name}.offset to centre it)")
    ad = getattr(cfg.controller, "adaptation", None)
    if ad is not None:
        # imported here: `hydroservo list` reads metric names through this module without numba

        gamma = controller_model(cfg.controller, P).gamma
        lo, hi = ad.gamma_min * gamma, ad.gamma_max * gamma
        for name in ("gamma_hat", "gamma_hat_upper", "gamma_hat_lower"):
            if name in signals:
                g = signals[name][mask]
                at = np.mean((g <= lo * (1 + 1e-9)) | (g >= hi * (1 - 1e-9))) if g.size else 0.0
                if at > 0:
                    out.append(f"{name} on its projection bound for {100 * at:.1f} % of the ticks")
    return out


def judge(signals: dict, mask: np.ndarray, cfg, status: str = "complete", reason: str = "") -> Verdict:
    """The verdict of a run from its signals on the window ``mask`` (see the module docstring)."""
    ev: dict[str, tuple[float, str]] = {}
    u = signals["command"][mask]
    sat = float(np.mean(np.abs(u) >= cfg.command_limit * (1 - 1e-12))) if u.size else 0.0
    ev["saturated_fraction"] = (sat, "1")
    if status == "failed":
        return Verdict(failure(reason), f"the run failed: {reason}", ev)
    bad = sorted(k for k, v in signals.items() if k != "phase" and not _finite(v[mask]))
    if bad:
        return Verdict("diverged", f"non-finite {', '.join(bad[:3])} in the window", ev)
    lim = _limits(signals, mask, cfg)
    t = signals["t"][mask]
    pair = tracking_error(signals, cfg)
    pair = pair if t.size >= 16 else None
    plants = plant_signals(signals, cfg) if t.size >= 16 else []
    # the tracked error's and the plant signals' residuals over one design, in one pass
    drive = signals["reference"][mask] if cfg.reference.kind == "table" and "reference" in signals else None
    peaks = oscillations(t, ([pair[0][mask]] if pair is not None else []) + [ps.values[mask] for ps in plants],
                         cfg, drive) if pair is not None or plants else []
    if pair is not None:
        e, unit = pair
        f, amp, frac = peaks.pop(0)
        scale = _scale(cfg)
        ev["oscillation_frequency"] = (f, "Hz")
        ev["oscillation_amplitude"] = (amp, unit)
        ev["oscillation_amplitude_pct"] = (100.0 * amp / scale, "%")
        ev["oscillation_band_fraction"] = (frac, "1")
        if amp <= ZERO_OSCILLATION * scale:  # rounding error of the fit: no oscillation to cite
            osc = "no error oscillation (the residual after the fitted harmonics is numerically zero)"
        else:
            osc = f"error oscillation {f:.1f} Hz, amplitude {amp:.3g} {unit} ({100 * amp / scale:.0f} % of the " \
                  f"reference amplitude), {100 * frac:.0f} % of the residual power in its band"
    else:
        f = amp = frac = 0.0
        scale, osc = 1.0, "no tracking error to analyse"
    plant_cycle, plant_note = "", ""
    if t.size >= 16:
        pev, plant_cycle, plant_note = _plant_oscillation(plants, peaks)
        ev.update(pev)
    if lim:
        return Verdict("hit_limit", "; ".join(lim + ([plant_cycle] if plant_cycle else [])), ev)
    if sat >= SATURATED_FRACTION:
        return Verdict("saturated", f"command at its limit {cfg.command_limit:g} V for {100 * sat:.1f} % of the "
                       f"window; {osc}", ev)
    if amp >= CYCLE_AMPLITUDE * scale and frac >= CYCLE_BAND_FRACTION:
        return Verdict("limit_cycle", f"{osc}; command saturated {100 * sat:.1f} % of the window", ev)
    if plant_cycle:
        return Verdict("limit_cycle", f"the plant oscillates while the tracked error looks fine: {plant_cycle}; "
                       f"tracked: {osc}; command saturated {100 * sat:.1f} % of the window", ev)
    return Verdict("stable", f"no limit reached, command saturated {100 * sat:.1f} % of the window; {osc}"
                   + (f"; {plant_note}" if plant_note else ""), ev)
