"""Frequency response from a run: H(f) = P_xy/P_xx between any two logged signals (the H1
estimate, Welch-averaged cross and auto spectra, scipy.signal.csd/welch), with the
coherence gamma^2 = |P_xy|^2/(P_xx P_yy), drawn against the model's own linearised
response (hydrocli.analysis.linearize: the same loop linearised about its operating point,
sampled, ZOH included) when the run is a simulation whose config can be rebuilt.

A chirp (``reference.kind: chirp``) or any broadband input works; the excitation must be
the run's reference for the model curve (the model's response is taken from r to each
logged signal, and the ratio of two of them is the model's FRF between them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hydrocli.analysis.linearize import AnalysisError
from hydrocli.analysis.linearize import linearise
from hydrocli.config import ConfigError, from_yaml_text


@dataclass
class FRF:
    f: np.ndarray            # Hz
    H: np.ndarray            # complex, output/input
    coherence: np.ndarray
    input: str
    output: str
    units: tuple[str, str]
    model: np.ndarray | None = None   # complex, the linearised model's output/input at f
    model_note: str = ""

    @property
    def magnitude_db(self) -> np.ndarray:
        return 20 * np.log10(np.abs(self.H))

    @property
    def phase_deg(self) -> np.ndarray:
        return np.degrees(np.unwrap(np.angle(self.H)))


def estimate(x: np.ndarray, y: np.ndarray, rate: float, nperseg: int | None = None):
    """(f Hz, H = P_xy/P_xx, coherence) of output y against input x sampled at ``rate``."""
    from scipy.signal import csd, welch

    x = np.asarray(x, dtype=float) - np.mean(x)
    y = np.asarray(y, dtype=float) - np.mean(y)
    if nperseg is None:  # eight segments (Welch, 50 % overlap): about 15 averages
        nperseg = int(2 ** np.floor(np.log2(max(x.size // 8, 16))))
    f, Pxy = csd(x, y, fs=rate, nperseg=nperseg)
    _, Pxx = welch(x, fs=rate, nperseg=nperseg)
    _, Pyy = welch(y, fs=rate, nperseg=nperseg)
    with np.errstate(divide="ignore", invalid="ignore"):
        H = Pxy / Pxx
        coh = np.abs(Pxy) ** 2 / (Pxx * Pyy)
    return f, H, coh


def excited_band(coherence: np.ndarray, f: np.ndarray, threshold: float = 0.9) -> np.ndarray:
    """Mask of the frequencies where the estimate is trustworthy (coherence >= threshold, f > 0)."""
    return (f > 0) & np.isfinite(coherence) & (coherence >= threshold)


def excited_fmax(run) -> float | None:
    """The highest frequency a run's chirp reference drives (the larger of its start and end
    frequencies, from the stored resolved config) [Hz], or None (another reference, or no config):
    above it the estimate has no excitation of its own, however coherent it looks."""
    ref = run.config().get("reference")
    if not isinstance(ref, dict) or ref.get("kind") != "chirp":
        return None
    try:
        return float(max(float(ref.get("frequency", 0.0)), float(ref.get("frequency_end", 0.0)))) or None
    except (TypeError, ValueError):
        return None


def run_frf(run, input: str, output: str, fmax: float | None = None, nperseg: int | None = None,
            model: bool = True) -> FRF:
    """FRF of a loaded run (hydrocli.analysis.runs.Run) between two of its signals, over its window."""
    for name in (input, output):
        if name not in run.names:
            raise AnalysisError(f"signal {name!r}: not in run {run.run_id} (allowed: {', '.join(run.names)})")
    t = run.read("t")
    if t.size < 64:
        raise AnalysisError(f"run {run.run_id}: {t.size} samples in the window; an FRF needs at least 64")
    rate = 1.0 / float(np.median(np.diff(t)))
    x, y = run.read(input), run.read(output)
    ok = np.isfinite(x) & np.isfinite(y)
    f, H, coh = estimate(x[ok], y[ok], rate, nperseg)
    keep = f > 0
    if fmax is not None:
        keep &= f <= fmax
    f, H, coh = f[keep], H[keep], coh[keep]
    res = FRF(f, H, coh, input, output, (run.units.get(input, ""), run.units.get(output, "")))
    if model:
        res.model, res.model_note = model_response(run, input, output, f)
    return res


def model_response(run, input: str, output: str, f: np.ndarray) -> tuple[np.ndarray | None, str]:
    """The linearised model's FRF output/input at f, or (None, why not)."""

    if run.kind != "sim":
        return None, f"no model curve: a {run.kind} run has no model of its own"
    try:
        cfg = from_yaml_text(run.attrs.get("config", ""))
        lin = linearise(cfg)
    except (ConfigError, AnalysisError) as exc:
        return None, f"no model curve: {exc}"

    def response(name):
        if name == "reference":
            return np.ones(f.shape, dtype=complex)
        if name == "reference_rate":
            return 2j * np.pi * f
        return lin.frequency_response(f, name)

    try:
        Gi, Go = response(input), response(output)
    except AnalysisError as exc:
        return None, f"no model curve: {exc}"
    with np.errstate(divide="ignore", invalid="ignore"):
        return Go / Gi, ("model: the loop linearised about r = %g (%s)" % (lin.r0, "; ".join(lin.notes) or
                                                                          "no simplification"))


def second_order_zoh(f: np.ndarray, wn: float, zeta: float, T: float, gain: float = 1.0) -> np.ndarray:
    """gain*wn^2/(s^2 + 2 zeta wn s + wn^2) behind a ZOH of period T, sampled (z = exp(j w T))."""
    from scipy.signal import cont2discrete, freqz

    num, den, _ = cont2discrete(([gain * wn * wn], [1.0, 2 * zeta * wn, wn * wn]), T, method="zoh")
    _, h = freqz(np.ravel(num), den, worN=2 * np.pi * np.asarray(f) * T)
    return h


__all__ = ["FRF", "estimate", "run_frf", "model_response", "second_order_zoh", "excited_band"]
