"""Identification from logged data: friction, mechanics (m, k, F_offset) and the flow
coefficients alpha, beta, gamma of eq. 2.3, by least squares with confidence intervals.

Mechanics (MODEL.md §2.2 step 6), on samples where the piston slides (|x2| > v_min):

    A*PL = m*a + k*(x1 - x_s) - F_offset + Ff(x2),
    Ff = Fk_pos*[x2 > 0] - Fk_neg*[x2 < 0] + (f_str*x2 if |x2| < v_str else f_v*x2)   (§2.3)

is linear in (m, k, Fk_pos - F_offset, Fk_neg + F_offset, f_str, f_v) for a given Stribeck
range v_str, which is found by a 1-D search (least residual).  F_offset and the two kinetic
levels are not separable from sliding data; the breakaway forces separate them:
F_ext = A*PL - k*(x1 - x_s) at the last stuck sample before each start is +Fs_pos - F_offset
(moving up) or -Fs_neg - F_offset (moving down), so with Fs_pos = Fs_neg (thesis §2.2)
F_offset = -(mean up + mean down)/2 and Fs = (mean up - mean down)/2.

Hydraulics (eq. 2.3): PL' = -alpha*x2 - beta*PL + gamma*sqrt(Ps - sgn(xv)*PL)*xv, linear
in (alpha, beta, gamma), on samples where the spool is inside its stroke.

Velocity and acceleration: the sim's true velocity when the run has it and ``source`` is
"auto"; otherwise (a measured run, or ``source="measured"``) Savitzky-Golay derivatives of
the measured position (zero phase).  PL' likewise from the measured pressure.
Confidence intervals are 95 %, from the Newey-West (HAC) covariance with a lag of the
smoothing window, because the residuals of smoothed derivatives are correlated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hydrocli.model.params import PlantParams

Z95 = 1.96


class IdentifyError(ValueError):
    """Data that cannot identify what was asked: one line for the user (exit code 2)."""


# ---------------------------------------------------------------- kinematics and the friction estimate


def savgol_derivatives(y: np.ndarray, dt: float, window: int, order: int = 3):
    """(smoothed y, y', y'') by a Savitzky-Golay filter of ``window`` samples (odd)."""
    from scipy.signal import savgol_filter

    window = max(order + 2, window | 1)
    return (savgol_filter(y, window, order), savgol_filter(y, window, order, deriv=1, delta=dt),
            savgol_filter(y, window, order, deriv=2, delta=dt))


def _gradient(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """dv/dt (second-order central differences); a fixed-rate time base as one scalar step,
    which numpy differentiates several times faster than an array of times."""
    if t.size < 2:
        return np.zeros_like(v)
    dt = (float(t[-1]) - float(t[0])) / (t.size - 1)
    d = np.diff(t)
    if dt > 0 and float(np.max(np.abs(d - dt))) <= 1e-6 * dt:
        return np.gradient(v, dt)
    return np.gradient(v, t)


def friction_kinematics(run, source: str = "auto", window_s: float = 0.03):
    """(t, x1, x2, a, source label) of a run over its window: the true velocity and its
    gradient when the run has it (``source="auto"``), else derivatives of the measured position."""
    t = run.read("t")
    x1 = run.read("position")
    if source == "auto" and "velocity_true" in run:
        v = run.read("velocity_true")
        a = _gradient(v, t)
        return t, x1, v, a, "true velocity"
    dt = float(np.median(np.diff(t)))
    _, v, a = savgol_derivatives(x1, dt, int(round(window_s / dt)))
    return t, x1, v, a, "differentiated position"


def estimate_friction(position: np.ndarray, acceleration: np.ndarray, load_pressure: np.ndarray,
                      params: PlantParams, spring: str = "linear") -> np.ndarray:
    """Ff [N] from the data (thesis Figs. 2.5, 6.15): Ff = A*PL - F_spring(x1) + F_offset - m*a,
    F_spring = k*(x1 - x_s) (k*max(x1 - x_s, 0) with spring: contact)."""
    d = np.asarray(position, dtype=float) - params.x_s
    if spring == "contact":
        d = np.maximum(d, 0.0)
    return params.A * np.asarray(load_pressure, dtype=float) - params.k * d + params.F_offset \
        - params.m * np.asarray(acceleration, dtype=float)


def slip_friction(v: np.ndarray, params: PlantParams) -> np.ndarray:
    """Ff [N] on the slip branches (|v| >= v_stick) of MODEL.md §2.3, vectorised:
    Fc(v) + f_str*v inside the Stribeck range, Fc(v) + f_v*v beyond it, Fc = +Fk_pos (v > 0)
    or -Fk_neg.  The same law as ``hydrocli.model.friction.friction_force`` outside the stick band
    (a test compares them sample for sample); numpy only, so the figures need no numba."""
    p = params
    v = np.asarray(v, dtype=float)
    Fc = np.where(v > 0.0, p.Fk_pos, -p.Fk_neg)
    return Fc + np.where(np.abs(v) < p.v_str, p.f_str * v, p.f_v * v)


def model_friction_curve(params: PlantParams, v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """The model Ff(v) of thesis Fig. 2.2 for |v| <= v_max: the slip branches joined through the
    stick band by the breakaway range [-Fs_neg, +Fs_pos] at v = 0."""
    vs = params.v_stick
    v_neg = np.linspace(-v_max, -vs, 500)
    v_pos = np.linspace(vs, v_max, 500)
    v = np.concatenate([v_neg, [0.0, 0.0], v_pos])
    stick = np.array([-params.Fs_neg, params.Fs_pos])
    return v, np.concatenate([slip_friction(v_neg, params), stick, slip_friction(v_pos, params)])


def adaptation_bounds(run) -> tuple[float, float] | None:
    """[gamma_min, gamma_max] of an adaptive run's projection, in SI, from its stored config."""
    import yaml

    try:
        raw = yaml.safe_load(str(run.attrs.get("config", ""))) or {}
        ctl = raw.get("controller") or {}
        ad = ctl.get("adaptation")
        if not ad:
            return None
        model = ctl.get("model")
        g = float(model["gamma"]) if isinstance(model, dict) else run.params.gamma
        return float(ad["gamma_min"]) * g, float(ad["gamma_max"]) * g
    except (yaml.YAMLError, KeyError, TypeError, ValueError):
        return None


# ---------------------------------------------------------------- least squares


@dataclass
class Estimate:
    name: str
    value: float
    ci: float        # 95 % half-width
    unit: str
    true: float | None = None   # the run's own value, when it is a simulation
    reliable: bool = True       # False: the data do not pin it (kept out of the parameter file)

    def contains_truth(self) -> bool:
        return self.true is not None and abs(self.value - self.true) <= self.ci


def ols_hac(X: np.ndarray, y: np.ndarray, lag: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta, 95 % half-widths, residuals) of y = X theta, Newey-West covariance with ``lag``."""
    scale = np.linalg.norm(X, axis=0)
    scale[scale == 0] = 1.0
    Xs = X / scale
    theta_s, *_ = np.linalg.lstsq(Xs, y, rcond=None)
    res = y - Xs @ theta_s
    XtX_inv = np.linalg.pinv(Xs.T @ Xs)
    g = Xs * res[:, None]
    S = g.T @ g
    for L in range(1, lag + 1):
        w = 1.0 - L / (lag + 1.0)
        G = g[L:].T @ g[:-L]
        S += w * (G + G.T)
    cov = XtX_inv @ S @ XtX_inv
    return theta_s / scale, Z95 * np.sqrt(np.maximum(np.diag(cov), 0.0)) / scale, res


@dataclass
class Identification:
    estimates: list[Estimate]
    residuals: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # name -> (t, r)
    notes: list[str] = field(default_factory=list)
    samples: dict[str, int] = field(default_factory=dict)

    def get(self, name: str) -> Estimate:
        return next(e for e in self.estimates if e.name == name)

    def parameter_file(self) -> dict:
        """The YAML mapping a config reads (plant.params: {file: ...}, controller.model: {file: ...})."""
        by = {e.name: float(e.value) for e in self.estimates if e.reliable}
        plant = {k: by[k] for k in ("m", "k", "F_offset", "Fk_pos", "Fk_neg", "f_str", "v_str", "f_v") if k in by}
        out = {"plant": {"params": plant}}
        model = {k: by[k] for k in ("alpha", "beta", "gamma") if k in by}
        for k in ("m", "k"):
            if k in by:
                model[k] = by[k]
        if model:
            out["controller"] = {"model": model}
        return out


def identify_mechanics(run, source: str = "auto", v_min: float | None = None,
                       window_s: float | None = None) -> Identification:
    """m, k, F_offset and the friction curve (module docstring).  Every column of the
    regression and its left side go through one Gaussian filter (sigma ``window_s``; 3 ms
    with the true velocity, 10 ms from the measured position): the equation holds at
    every instant, so it holds for the filtered columns exactly, and a is the exact
    derivative of the filtered velocity.  Samples within 4 sigma of the stick band are left
    out (the slip law does not hold there)."""
    from scipy.ndimage import binary_dilation, gaussian_filter1d

    P = run.params
    t = run.read("t")
    if t.size < 64:
        raise IdentifyError(f"run {run.run_id}: {t.size} samples in the window; identification needs more")
    dt = float(np.median(np.diff(t)))
    x1 = run.read("position")
    true_v = source == "auto" and "velocity_true" in run
    if window_s is None:
        window_s = 0.003 if true_v else 0.01
    sig = max(1.0, window_s / dt)
    gf = lambda y, d=0: gaussian_filter1d(np.asarray(y, dtype=float), sig, order=d, mode="nearest") / dt ** d  # noqa: E731
    if true_v:
        v_raw = run.read("velocity_true")
        v, a, src = gf(v_raw), gf(v_raw, 1), "true velocity"
    else:
        v, a, src = gf(x1, 1), gf(x1, 2), "differentiated position"
        v_raw = v
    PL = gf(run.read("load_pressure"))
    d_raw = x1 - P.x_s
    if run.spring == "contact":
        d_raw = np.maximum(d_raw, 0.0)
    d = gf(d_raw)
    v_min = v_min if v_min is not None else max(3.0 * P.v_stick, 0.01)
    near_stick = binary_dilation(np.abs(v_raw) <= v_min, iterations=int(4 * sig) + 1)
    slide = np.isfinite(v) & np.isfinite(a) & np.isfinite(PL) & ~near_stick
    if slide.sum() < 50 or not ((v[slide] > 0).any() and (v[slide] < 0).any()):
        raise IdentifyError(f"run {run.run_id}: too few sliding samples (|x2| > {v_min:g} m/s) in both "
                            "directions to identify the mechanics; use a run that moves both ways")
    lag = int(4 * sig) + 1
    y = P.A * PL[slide]
    vs = v[slide]
    up_c, dn_c = gf((v_raw > 0).astype(float))[slide], -gf((v_raw < 0).astype(float))[slide]
    ds, as_ = d[slide], a[slide]
    vmax = float(np.max(np.abs(vs)))

    def fit(v_str):
        inner = np.abs(v_raw) < v_str
        cols = [as_, ds, up_c, dn_c, gf(v_raw * inner)[slide]]
        if (~inner[slide]).any():
            cols.append(gf(v_raw * ~inner)[slide])
        th, ci, res = ols_hac(np.column_stack(cols), y, lag)
        return float(res @ res), v_str, th, ci, res

    # one slope first; a Stribeck range is accepted only if it explains clearly more (5 %)
    best = fit(np.inf)
    cands = np.linspace(max(v_min * 1.5, 0.02), 0.95 * vmax, 40) if vmax > 0.03 else np.zeros(0)
    for v_str in cands:
        n_out = int((np.abs(vs) >= v_str).sum())
        if n_out < 50 or (np.abs(vs) < v_str).sum() < 50:
            continue
        cand = fit(v_str)
        if cand[0] < 0.95 * best[0] and (not np.isfinite(best[1]) or cand[0] < best[0]):
            best = cand
    _, v_str, th, ci, res = best
    # breakaway: F_ext without the offset at the last stuck sample before each start
    stuck = np.abs(v) < P.v_stick
    starts = np.flatnonzero(stuck[:-1] & ~stuck[1:])
    Fext = P.A * run.read("load_pressure") - P.k * d_raw
    up = [Fext[i] for i in starts if i + lag < v.size and v[i + lag] > 0]
    dn = [Fext[i] for i in starts if i + lag < v.size and v[i + lag] < 0]
    notes = [f"velocity and acceleration: {src}", f"sliding samples: |x2| > {v_min:g} m/s"]
    est = [Estimate("m", th[0], ci[0], "kg", P.m), Estimate("k", th[1], ci[1], "N/m", P.k)]
    if len(up) >= 2 and len(dn) >= 2:
        up_m, dn_m = float(np.mean(up)), float(np.mean(dn))
        up_ci = Z95 * float(np.std(up, ddof=1)) / np.sqrt(len(up)) + P.A * 1e4
        dn_ci = Z95 * float(np.std(dn, ddof=1)) / np.sqrt(len(dn)) + P.A * 1e4
        F_off = -(up_m + dn_m) / 2
        F_ci = 0.5 * (up_ci + dn_ci)
        Fs = (up_m - dn_m) / 2
        est += [Estimate("F_offset", F_off, F_ci, "N", P.F_offset),
                Estimate("breakaway", Fs, F_ci, "N", None)]
        notes.append("breakaway is |F_ext| when the piston leaves the stick band; in the model Fs (225 N) is "
                     "below the slip friction at v_stick, so motion starts later and this reads above Fs; "
                     "it is reported, not written to the parameter file")
        notes.append(f"breakaway: {len(up)} starts upward, {len(dn)} downward; Fs_pos = Fs_neg assumed "
                     "(thesis §2.2) to separate F_offset")
    else:
        F_off, F_ci = P.F_offset, 0.0
        notes.append("breakaway: fewer than two starts each way; F_offset kept at the run's value "
                     f"({P.F_offset:g} N), Fs not identified")
    # th[2] = Fk_pos - F_offset, th[3] = Fk_neg + F_offset (the regressor of Fk_neg is -[x2<0])
    est += [Estimate("Fk_pos", th[2] + F_off, float(np.hypot(ci[2], F_ci)), "N", P.Fk_pos),
            Estimate("Fk_neg", th[3] - F_off, float(np.hypot(ci[3], F_ci)), "N", P.Fk_neg)]
    if np.isfinite(v_str):
        est += [Estimate("f_str", th[4], ci[4], "N s/m", P.f_str)]
        step = (cands[1] - cands[0]) if cands.size > 1 else 0.0
        est += [Estimate("v_str", float(v_str), float(step), "m/s", P.v_str)]
        if th.size > 5:
            est += [Estimate("f_v", th[5], ci[5], "N s/m", P.f_v)]
    else:
        est += [Estimate("f_str", th[4], ci[4], "N s/m", P.f_str)]
        notes.append(f"one friction slope over |x2| <= {vmax:.3g} m/s: no Stribeck edge in the data, "
                     "so v_str and f_v are not identified (run faster than v_str to see them)")
    for e in est:
        e.value, e.ci = float(e.value), float(e.ci)
        if e.name in ("m", "k") and (e.value <= 0 or e.ci > 0.2 * abs(e.value)):
            e.reliable = False
            notes.append(f"{e.name}: not pinned by the data (95 % interval {e.ci:.3g} {e.unit}); excite more "
                         "acceleration (a faster or larger reference)")
    if run.kind == "measured":
        for e in est:
            e.true = None
    return Identification(est, {"mechanics": (t[slide], res)}, notes, {"mechanics": int(slide.sum())})


def identify_hydraulics(run, source: str = "auto", window_s: float = 0.02) -> Identification:
    """alpha, beta, gamma of eq. 2.3 from PL, xv and the velocity.

    PL' is the small difference of two large flows (alpha*x2 and gamma*g*xv nearly cancel),
    so every regressor goes through the same Gaussian filter (sigma ``window_s``; the equation
    is linear in them, so one linear filter keeps it exact): PL' and, on a measured run, x2
    as the derivative of the smoothed signal, PL, the true x2 and g*xv smoothed.
    """
    from scipy.ndimage import gaussian_filter1d

    P = run.params
    t = run.read("t")
    dt = float(np.median(np.diff(t)))
    w = max(1.0, window_s / dt)   # Gaussian sigma in samples
    PL_raw = run.read("load_pressure")
    xv_raw = run.read("valve_position")
    sg = lambda y, d=0: gaussian_filter1d(y, w, order=d, mode="nearest") / dt ** d  # noqa: E731
    if source == "auto" and "velocity_true" in run:
        v, src = sg(run.read("velocity_true")), "true velocity"
    else:
        v, src = sg(run.read("position"), 1), "differentiated position"
    g_raw = np.sqrt(np.maximum(P.Ps - np.sign(xv_raw) * PL_raw, 0.0))
    gxv = sg(g_raw * xv_raw)
    PL, dPL = sg(PL_raw), sg(PL_raw, 1)
    ok = np.isfinite(dPL) & np.isfinite(v) & (np.abs(xv_raw) < 0.98 * P.xv_max) & (np.abs(PL) < 0.95 * P.Ps)
    ok &= np.abs(P.Cv * gxv) < 0.98 * P.Q_max   # the flow limit clips Q
    # away from the stick band, where PL' jumps (the smoothing window straddles the jump)
    ok &= np.abs(v) > max(3.0 * P.v_stick, 0.01)
    if ok.sum() < 50:
        raise IdentifyError(f"run {run.run_id}: too few samples with the piston sliding and the spool inside "
                            "its stroke to identify alpha, beta, gamma")
    X = np.column_stack([-v[ok], -PL[ok], gxv[ok]])
    th, ci, res = ols_hac(X, dPL[ok], int(4 * w))
    names = (("alpha", "N/m^3", P.alpha), ("beta", "1/s", P.beta), ("gamma", "Pa^0.5/(m s)", P.gamma))
    est = [Estimate(n, float(th[i]), float(ci[i]), u, None if run.kind == "measured" else tv)
           for i, (n, u, tv) in enumerate(names)]
    notes = []
    if any(e.value <= 0 or e.ci > 0.2 * abs(e.value) for e in est):
        for e in est:
            e.reliable = False
        notes.append("hydraulics: not identified reliably (an estimate <= 0 or a 95 % interval wider than 20 %); "
                     "alpha*x2 and gamma*g*xv nearly cancel, so this needs a clean velocity (a sim's true "
                     "velocity or a velocity sensor), not a differentiated 12-bit position")
    return Identification(est, {"hydraulics": (t[ok], res)},
                          [f"hydraulics: {src}; PL', x2, PL and g*xv through one Gaussian filter "
                           f"(sigma {w:g} samples)"] + notes, {"hydraulics": int(ok.sum())})


def identify(run, what: tuple[str, ...] = ("mechanics", "hydraulics"), source: str = "auto") -> Identification:
    out = Identification([])
    errors = []
    for part in what:
        fn = {"mechanics": identify_mechanics, "hydraulics": identify_hydraulics}[part]
        try:
            r = fn(run, source)
        except IdentifyError as exc:
            errors.append(str(exc))
            continue
        out.estimates += r.estimates
        out.residuals.update(r.residuals)
        out.notes += r.notes
        out.samples.update(r.samples)
    if not out.estimates:
        raise IdentifyError("; ".join(errors))
    out.notes += errors
    return out


__all__ = ["Estimate", "Identification", "IdentifyError", "identify", "identify_mechanics", "identify_hydraulics",
           "estimate_friction", "friction_kinematics", "model_friction_curve", "slip_friction", "savgol_derivatives", "ols_hac"]
