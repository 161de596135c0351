"""Identification from logged data: friction, mechanics (m, k, F_offset) and the flow
coefficients alpha, beta, gamma of eq. 2.3, by least squares with confidence intervals.

Mechanics (MODEL.md §2.2 step 6), on samples where the piston slides (|x2| >= v_stick):

    A*PL = m*a + k*(x1 - x_s) - F_offset + Ff(x2),
    Ff = Fk_pos*[x2 > 0] - Fk_neg*[x2 < 0] + (f_str*x2 if |x2| < v_str else f_v*x2)   (§2.3)

is linear in (m, k, Fk_pos - F_offset, Fk_neg + F_offset, f_str, f_v) for a given Stribeck
range v_str, which is found by a 1-D search (least residual).  F_offset and the two kinetic
levels are not separable from sliding data; the breakaway forces separate them:
F_ext = A*PL - k*(x1 - x_s) at the instant of each start is +Fs_pos - F_offset (moving up) or
-Fs_neg - F_offset (moving down), so with Fs_pos = Fs_neg (thesis §2.2)
F_offset = -(mean up + mean down)/2 and Fs = (mean up - mean down)/2.  On a position loop the
force ramps through the stick band at 10-80 N/ms, so a start read 1 ms off is 10-80 N off, and
the 12-bit position sees the first micrometres of motion only milliseconds later; the pressure
sees them (A*alpha, about 4e6 N/m, turns a micrometre into newtons).  So each start is fitted
to the pressure (``_hydraulic_starts``, ``_fit_start``): at rest x2 = 0 and the flow equation
gives the force the valve builds, F = F0 + c*A*int(gamma*g*xv - beta*PL) dt (c corrects the
identified gamma and beta, which share the error of Ch); past the breakaway F_b the stick band
of MODEL.md §2.3 accelerates the piston by m*x2' = F_ext - F_b, whose flow alpha*x2 takes
pressure out, so the measured force falls behind that drive by A*alpha*(x1 - x1(t0)).  F0, c
and F_b are fitted by least squares over the rest stretch and that first acceleration (until
the model's velocity reaches v_stick or its force falls back below F_b), with the identified
m and alpha; the starts are weighted by their fits' errors.  Without identified hydraulics
the instant is the last sample at rest of the measured position's velocity.

Hydraulics (eq. 2.3): PL' = -alpha*x2 - beta*PL + gamma*sqrt(Ps - sgn(xv)*PL)*xv, times
Ch = A/alpha and integrated over short windows (``identify_hydraulics``): linear in
(Ch, Ctp, Cv) with the piston's displacement on the left, nothing differentiated.

Measured channels only, by default (``source="measured"``): position, load pressure, valve
position (and the command for the figures), as a rig has them.  Velocity and acceleration are
the first and second derivatives of the measured position through one zero-phase (non-causal)
Gaussian filter, the same filter as every other column of the regression (the equations are
linear, so one linear filter keeps them exact); PL' likewise from the measured pressure.
``source="true"`` uses a sim's true velocity instead (a check of the method, never a rig's).

Estimates are physically bounded: constrained least squares (``scipy.optimize.lsq_linear``,
m > 0, k >= 0, f_v >= 0, alpha, gamma > 0, beta >= 0).  A parameter the data cannot determine
(on its bound, a 95 % interval wider than ``MAX_REL_CI`` of its value, or outside the range
the validator allows) is reported as not determined and left out of the parameter file, which
is checked against the config validator before it is written (``Identification.parameter_file``).
Confidence intervals are 95 %, from the Newey-West (HAC) covariance with a lag of the
smoothing window (the residuals of smoothed derivatives are correlated), over the parameters
off their bounds.

Excitation (``Identification.excitation``): the regressor's condition number (columns scaled
to unit norm; above ``MAX_CONDITION`` the data do not separate the parameters) and the
velocity range covered, and the correlation of acceleration and position (motion at one
frequency makes m*a and k*x1 collinear: neither is then determined): f_v and v_str need |x2| beyond the Stribeck range v_str (0.1 m/s on
thesis_rig), m needs acceleration at more than one frequency (its force m*a against the
residual).  The 1 Hz open-loop sine moves the piston at up to 0.053 m/s at one frequency: it
determines the friction levels and F_offset, not m, k, f_v, v_str or the hydraulics from a
12-bit position; the hydraulics it does determine.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hydrocli.model.params import PlantParams

Z95 = 1.96
#: an estimate whose 95 % half-width is wider than this share of its value is not determined
MAX_REL_CI = 0.2
#: above this condition number of the (unit-norm column) regressor the excitation is too poor
MAX_CONDITION = 1.0e4
#: above this |correlation| of acceleration and position m and k are not separable
MAX_CORRELATION = 0.9


class IdentifyError(ValueError):
    """Data that cannot identify what was asked: one line for the user (exit code 2)."""


# ---------------------------------------------------------------- kinematics and the friction estimate


def savgol_derivatives(y: np.ndarray, dt: float, window: int, order: int = 3):
    """(smoothed y, y', y'') by a Savitzky-Golay filter of ``window`` samples (odd)."""
    from scipy.signal import savgol_filter

    window = max(order + 2, window | 1)
    return (savgol_filter(y, window, order), savgol_filter(y, window, order, deriv=1, delta=dt),
            savgol_filter(y, window, order, deriv=2, delta=dt))


def gauss_filter(y: np.ndarray, sigma: float, order: int = 0) -> np.ndarray:
    """y through a zero-phase Gaussian of ``sigma`` samples, or its first or second derivative
    (per sample; divide by dt**order), with kernels whose moments are exact: the smoothing
    sums to 1, the first derivative of a ramp is its slope and the second derivative of a
    constant is 0 and of a parabola its curvature.  (A sampled, truncated Gaussian's second
    derivative sums to about 1e-4/sigma^2, not 0: on a position of 63 mm that is a spurious
    acceleration of metres per second squared, a spring m*eps/dt^2 of 9 % of k at 3 ms.)
    The ends are padded with the end values."""
    y = np.asarray(y, dtype=float)
    r = int(np.ceil(5.0 * sigma))
    k = np.arange(-r, r + 1, dtype=float)
    g = np.exp(-0.5 * (k / sigma) ** 2)
    g /= g.sum()
    if order == 0:
        ker = g
    elif order == 1:
        ker = k * g
        ker /= (ker * k).sum()
    elif order == 2:
        ker = (k * k - sigma * sigma) * g
        ker -= ker.sum() * g
        ker /= 0.5 * (ker * k * k).sum()
    else:
        raise ValueError(f"order {order}: 0, 1 or 2")
    if y.size == 0:
        return y.copy()
    pad = np.pad(y, r, mode="edge")
    # correlation with the kernel: out[i] = sum_j ker[j] y[i + j]
    return np.convolve(pad, ker[::-1], mode="valid")


def _cumtrapz(y: np.ndarray, dx) -> np.ndarray:
    """The running trapezoid integral of y from 0 (``dx``: the step, or each step between samples)."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * dx)])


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


SOURCES = ("measured", "true")


def _check_source(run, source: str) -> bool:
    """True for the sim's true velocity (``source="true"``), False for the measured position."""
    if source not in SOURCES:
        raise IdentifyError(f"velocity source {source!r}: unknown (allowed: {', '.join(SOURCES)})")
    if source == "true" and "velocity_true" not in run:
        raise IdentifyError(f"run {run.run_id} has no true velocity (a measured run): use the measured position")
    return source == "true"


def friction_kinematics(run, source: str = "measured", window_s: float = 0.03):
    """(t, x1, x2, a, source label) of a run over its window: derivatives of the measured position,
    or the true velocity and its gradient with ``source="true"`` (a sim run)."""
    t = run.read("t")
    x1 = run.read("position")
    if _check_source(run, source):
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
    why: str = ""               # why it is not determined

    def contains_truth(self) -> bool:
        return self.true is not None and abs(self.value - self.true) <= self.ci


def ols_hac(X: np.ndarray, y: np.ndarray, lag: int, lower=None, upper=None, edges=None):
    """(theta, 95 % half-widths, residuals, on-bound mask, condition number) of y = X theta under
    lower <= theta <= upper (``scipy.optimize.lsq_linear``, bounded-variable least squares on
    unit-norm columns); the Newey-West covariance with ``lag`` over the parameters off their
    bounds (one on its bound has no interval: 0, and ``on_bound`` says so).  ``edges`` (row
    indices 0 = e0 < e1 < ... = n) splits the rows into independent blocks (stacked runs): the
    lagged products stay inside each block."""
    from scipy.optimize import lsq_linear

    p = X.shape[1]
    lower = np.full(p, -np.inf) if lower is None else np.asarray(lower, dtype=float)
    upper = np.full(p, np.inf) if upper is None else np.asarray(upper, dtype=float)
    scale = np.linalg.norm(X, axis=0)
    scale[scale == 0] = 1.0
    Xs = X / scale
    cond = float(np.linalg.cond(Xs))
    if np.all(np.isinf(lower)) and np.all(np.isinf(upper)):
        theta_s, *_ = np.linalg.lstsq(Xs, y, rcond=None)
        on_bound = np.zeros(p, dtype=bool)
    else:
        sol = lsq_linear(Xs, y, bounds=(lower * scale, upper * scale), method="bvls")
        theta_s = sol.x
        on_bound = sol.active_mask != 0
    res = y - Xs @ theta_s
    free = ~on_bound
    ci = np.zeros(p)
    if free.any():
        Xf = Xs[:, free]
        XtX_inv = np.linalg.pinv(Xf.T @ Xf)
        g_all = Xf * res[:, None]
        S = g_all.T @ g_all
        bounds = [0, len(y)] if edges is None else [int(e) for e in edges]
        for lo_, hi_ in zip(bounds[:-1], bounds[1:]):
            g = g_all[lo_:hi_]
            for L in range(1, min(lag, g.shape[0] - 1) + 1):
                w = 1.0 - L / (lag + 1.0)
                G = g[L:].T @ g[:-L]
                S += w * (G + G.T)
        cov = XtX_inv @ S @ XtX_inv
        ci[free] = Z95 * np.sqrt(np.maximum(np.diag(cov), 0.0))
    return theta_s / scale, ci / scale, res, on_bound, cond


@dataclass
class Identification:
    estimates: list[Estimate]
    residuals: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # name -> (t, r)
    notes: list[str] = field(default_factory=list)
    samples: dict[str, int] = field(default_factory=dict)
    excitation: dict[str, float] = field(default_factory=dict)  # condition numbers, velocity range
    runs: list[str] = field(default_factory=list)  # the run ids identified from

    def get(self, name: str) -> Estimate:
        return next(e for e in self.estimates if e.name == name)

    def to_dict(self) -> dict[str, dict]:
        """``{name: {value, low, high, unit, reliable}}`` of every estimate, in SI, low and high
        the ends of its 95 % interval, for a JSON report."""
        return {e.name: {"value": float(e.value), "low": float(e.value - e.ci), "high": float(e.value + e.ci),
                         "unit": e.unit, "reliable": bool(e.reliable)} for e in self.estimates}

    def parameter_file(self) -> dict:
        """The YAML mapping a config reads (plant.params: {file: ...}, controller.model: {file: ...}):
        the determined estimates only, each checked against the config validator (a value it
        refuses is left out, with a note), so the file always validates."""
        from hydrocli.config import ConfigError, validate_dict

        by = {e.name: float(e.value) for e in self.estimates if e.reliable}

        def build(by):
            plant = {k: by[k] for k in ("m", "k", "F_offset", "Fk_pos", "Fk_neg", "f_str", "v_str", "f_v") if k in by}
            out = {"plant": {"params": plant}}
            model = {k: by[k] for k in ("alpha", "beta", "gamma") if k in by}
            for k in ("m", "k"):
                if k in by:
                    model[k] = by[k]
            # always there, empty when nothing of the controller's model was determined, so a
            # config that reads controller.model: {file: ...} keeps its own values
            out["controller"] = {"model": model}
            return out

        def valid(doc) -> bool:
            raw = {"name": "identified", "plant": doc["plant"],
                   "reference": {"kind": "sine", "quantity": "pressure", "offset": 3.0e6, "amplitude": 1.0e5},
                   "controller": {"type": "backstepping", **doc["controller"]}}
            try:
                validate_dict(raw, "<identified parameters>")
                return True
            except ConfigError:
                return False

        for name in list(by):
            if not valid(build({name: by[name]})):
                self.notes.append(f"{name} = {by[name]:.6g}: refused by the config validator; left out of the file")
                del by[name]
        doc = build(by)
        if not valid(doc):  # (parameters valid one by one but not together, e.g. v_str with its slopes)
            raise IdentifyError("the identified parameters do not validate together: " + ", ".join(sorted(by)))
        return doc


def _judge(est: list[Estimate], notes: list[str]) -> None:
    """Mark the estimates the data do not determine: on a bound, or a 95 % interval wider than
    ``MAX_REL_CI`` of the value, or a value the physics forbids (a negative mass or friction)."""
    from hydrocli.model.params import NON_NEGATIVE, POSITIVE

    for e in est:
        e.value, e.ci = float(e.value), float(e.ci)
        why = e.why
        if not why and not np.isfinite(e.value):
            why = "no finite estimate"
        if not why and ((e.name in POSITIVE or e.name in ("alpha", "gamma")) and e.value <= 0
                        or (e.name in NON_NEGATIVE or e.name == "beta") and e.value < 0):
            why = f"{e.value:.4g} {e.unit} is outside its physical range"
        if not why and e.ci > MAX_REL_CI * abs(e.value) and e.name != "breakaway":
            why = f"95 % interval {e.ci:.3g} {e.unit} is wider than {100 * MAX_REL_CI:.0f} % of the value"
        if why:
            e.reliable, e.why = False, why
            notes.append(f"{e.name}: not determined by the data ({why}); left out of the parameter file")


def _runs(runs) -> list:
    """One run or a sequence of runs, as a non-empty list."""
    out = list(runs) if isinstance(runs, (list, tuple)) else [runs]
    if not out:
        raise IdentifyError("identify needs at least one run")
    return out


def _sim_truth(run) -> bool:
    """True when the run's stored parameters are the plant's own (a simulation with its true states);
    a rig's or an imported run's are the config's, the controller's model, not the plant's."""
    return run.kind != "measured" and "position_true" in run


def _ids(runs) -> str:
    return ", ".join(r.run_id for r in runs)


#: sigma [s] of the derivative filter for the velocity the friction law is evaluated at
V_INST_S = 0.002
#: samples within this many filter sigmas after the piston enters the stick band are left out
ENTRY_GUARD = 3.0
#: with the sim's true velocity: samples within this many filter sigmas of |x2| <= v_min are left out
STICK_GUARD = 4.0
#: a sample is in the regression where at least this share of its filter's weight is on sliding samples
MIN_WEIGHT = 0.2


def _mechanics_block(run, source: str, v_min: float | None, window_s: float | None) -> dict:
    """One run's filtered regression columns for the mechanics (``identify_mechanics``)."""
    from scipy.ndimage import binary_dilation

    P = run.params
    t = run.read("t")
    if t.size < 64:
        raise IdentifyError(f"run {run.run_id}: {t.size} samples in the window; identification needs more")
    dt = float(np.median(np.diff(t)))
    x1 = run.read("position")
    true_v = _check_source(run, source)
    if window_s is None:
        window_s = 0.003 if true_v else 0.02
    sig = max(1.0, window_s / dt)

    def gf(y, d=0):
        return gauss_filter(y, sig, d) / dt ** d

    if true_v:
        v_raw = run.read("velocity_true")
        v, a, src = gf(v_raw), gf(v_raw, 1), "true velocity (sim)"
    else:
        v, a = gf(x1, 1), gf(x1, 2)
        src = f"measured position through a zero-phase Gaussian derivative filter (sigma {1e3 * sig * dt:g} ms)"
        # the friction law's argument: the velocity at the instant, not the smoothed one (the
        # columns are filtered after the law: a smoothed argument would filter them twice)
        s_inst = V_INST_S / dt
        v_raw = gauss_filter(x1, s_inst, 1) / dt if s_inst > 0.3 else np.gradient(x1, dt)
    PL_raw = run.read("load_pressure")
    PL = gf(PL_raw)
    d_raw = x1 - P.x_s
    if run.spring == "contact":
        d_raw = np.maximum(d_raw, 0.0)
    d = gf(d_raw)
    v_min = v_min if v_min is not None else max(3.0 * P.v_stick, 0.01)
    # the slip law holds where |x2| >= v_stick: the columns are the law times this mask, filtered
    # (a stuck sample contributes nothing), and a sample enters the regression where most of its
    # filter's weight is on sliding samples
    mask = (np.abs(v_raw) >= P.v_stick).astype(float)
    w = gf(mask)
    # entering the stick band, the velocity jumps to 0 (the stick hold): an impulse in the
    # acceleration that the filtered a carries and the masked equation does not
    entry = np.zeros(mask.size, dtype=bool)
    entry[1:] = (mask[:-1] > 0) & (mask[1:] == 0)
    w = np.where(binary_dilation(entry, iterations=int(ENTRY_GUARD * sig) + 1), 0.0, w)
    slide = np.isfinite(v) & np.isfinite(a) & np.isfinite(PL) & (w > MIN_WEIGHT)
    if true_v:
        # the sim's velocity creeps inside the stick band, where the slip law does not hold and
        # the acceleration is not 0: samples within STICK_GUARD sigma of |x2| <= v_min are left
        # out, the columns unmasked
        mask = np.ones_like(mask)
        near_stick = binary_dilation(np.abs(v_raw) <= v_min, iterations=int(STICK_GUARD * sig) + 1)
        slide = np.isfinite(v) & np.isfinite(a) & np.isfinite(PL) & ~near_stick
    edge = int(5 * sig) + 1
    slide[:edge] = slide[-edge:] = False
    return {"run": run, "t": t, "gf": gf, "v": v, "v_raw": v_raw, "a": a, "PL": PL, "PL_raw": PL_raw,
            "d": d, "d_raw": d_raw, "slide": slide, "lag": int(4 * sig) + 1, "src": src, "v_min": v_min,
            "true_v": true_v, "dt": dt, "mask": mask, "x1": x1}


#: the velocity that says when the piston starts: the measured position through a Gaussian
#: derivative of this sigma [s], below a share of v_stick counting as at rest: the first of
#: ``BREAK_THRESHOLDS`` that finds two starts each way (the stricter share reads the force
#: nearer the true start; a 1 Hz open-loop sine dwells at its reversals too briefly for it)
BREAK_SIGMA_S = 0.01
BREAK_THRESHOLDS = (0.5, 1.0)


def _breakaways(blocks: list[dict], k: float, A: float, v_stick: float, min_stuck_s: float = 0.05,
                threshold: float = BREAK_THRESHOLDS[0]):
    """(upward starts, downward starts), each a list of (F_ext, x1 - x_s): F_ext = A*PL - k*(x1 - x_s)
    at the last sample at rest before each start after at least ``min_stuck_s`` at rest."""
    up, dn = [], []
    for b in blocks:
        dt, lag = b["dt"], b["lag"]
        v = b["v"] if b["true_v"] else gauss_filter(b["x1"], BREAK_SIGMA_S / dt, 1) / dt
        stuck = np.abs(v) < threshold * v_stick
        Fext = A * b["PL_raw"] - k * b["d_raw"]
        n_min = max(1, int(round(min_stuck_s / dt)))
        # length of the stuck stretch ending at each sample
        idx = np.arange(stuck.size)
        run_len = idx - np.maximum.accumulate(np.where(~stuck, idx, -1))
        for i in np.flatnonzero(stuck[:-1] & ~stuck[1:]):
            if run_len[i] < n_min or i + lag >= v.size:
                continue
            (up if v[i + lag] > 0 else dn).append((float(Fext[i]), float(b["d_raw"][i])))
    return up, dn


#: the starts of motion from the flow equation (``_hydraulic_starts``): candidates where the
#: velocity v = (gamma*sqrt(Ps - sgn(xv)*PL)*xv - beta*PL - PL')/alpha through a Gaussian of
#: ``HYD_SIGMA_S`` (PL' its derivative) first exceeds ``HYD_START_V`` after a rest below it long
#: enough for the fit: the Gaussian's radius (5 sigma, left out: a sample counted at rest there
#: may still move) and ``HYD_REST_FIT`` samples more; each candidate's breakaway then comes from
#: the fit of the stick band's start (``_fit_start``) to the pressure, not from the crossing
HYD_SIGMA_S = 0.002
HYD_START_V = 0.001
HYD_REST_FIT = 12
#: the floor [Pa] of the 95 % interval of each direction's mean breakaway force, as a load
#: pressure: about one step of a 12-bit load-pressure channel (7.4 kPa on the rig presets),
#: a resolution that averaging over the starts does not remove (times A: 3.3 N of force)
BREAK_FLOOR_PA = 1.0e4


def _start_model(t: np.ndarray, drive: np.ndarray, F_b: float, sign: float, m: float, K_a: float,
                 K: float, v_stick: float):
    """(model of the measured force, start time t0, end): the piston at rest until the drive
    reaches F_b at t0, then the stick band's first acceleration m*D'' = drive - K*D - F_b
    (``_fit_start``), solved exactly for the drive linear between samples; the measured force
    is drive - K_a*D.  ``end`` is the first sample where the model leaves that stretch: its
    velocity reaches v_stick (the slip law takes over) or its force falls back below F_b (the
    piston sticks again, MODEL.md §2.3)."""
    u = drive - F_b
    s = sign * u
    Fm = drive.copy()
    pos = np.flatnonzero(s > 0)
    if pos.size == 0 or pos[0] == 0:
        return Fm, float(t[-1] if pos.size == 0 else t[0]), t.size
    c = int(pos[0])
    t0 = float(t[c - 1] + (t[c] - t[c - 1]) * (-s[c - 1]) / (s[c] - s[c - 1]))
    w = np.sqrt(K / m)
    D = V = 0.0
    tp, up = t0, 0.0
    for j in range(c, t.size):
        h = float(t[j] - tp)
        u1 = (u[j] - up) / h if h > 0 else 0.0
        a, b = D - up / K, (V - u1 / K) / w
        cs, sn = np.cos(w * h), np.sin(w * h)
        D = (up + u1 * h) / K + a * cs + b * sn
        V = u1 / K - a * w * sn + b * w * cs
        Fm[j] = drive[j] - K_a * D
        if abs(V) >= v_stick or sign * (drive[j] - K * D - F_b) < 0:
            return Fm, t0, j
        tp, up = float(t[j]), float(u[j])
    return Fm, t0, t.size


def _fit_start(t: np.ndarray, F: np.ndarray, phi: np.ndarray, sign: float, m: float, K_a: float, K: float,
               v_stick: float, t0_guess: float):
    """(F_b, its standard error, t0) of one start, or None: least squares of the measured force F
    (A*PL - k*(x1 - x_s) at rest) against the stick band's start (``_start_model``), the drive
    F0 + c*A*phi the force the valve's flow phi = int(gamma*g*xv - beta*PL) dt would build with
    the piston still.  F0, c and F_b are fitted together on the rest stretch and the start:
    at rest x2 = 0, so the flow equation holds without alpha and c corrects the identified
    gamma and beta where they share an error (both are over Ch); after t0 the motion's flow
    alpha*x2 takes pressure out, so the force lags the drive by K_a*D (K_a = A*alpha), which
    pins t0, and F_b is the drive there."""
    from scipy.optimize import least_squares

    rest = t < t0_guess
    if rest.sum() < HYD_REST_FIT:
        return None
    X = np.column_stack([np.ones(t.size), phi])
    th, *_ = np.linalg.lstsq(X[rest], F[rest], rcond=None)
    p = np.array([th[0], th[1], float(np.interp(t0_guess, t, X @ th))])
    n_end = t.size
    sol = None
    for _ in range(6):
        _, _, end = _start_model(t, X @ p[:2], p[2], sign, m, K_a, K, v_stick)
        if sol is not None and end == n_end:
            break
        n_end = end
        if n_end <= int(rest.sum()) + 2:
            return None

        def resid(q):
            return (F - _start_model(t, X @ q[:2], q[2], sign, m, K_a, K, v_stick)[0])[:n_end]

        sol = least_squares(resid, p, x_scale="jac")
        p = sol.x
    _, t0, end = _start_model(t, X @ p[:2], p[2], sign, m, K_a, K, v_stick)
    n = sol.fun.size
    # a start the data pin: rest samples before it (they fix F0 and c), samples of the
    # acceleration after it (they fix F_b), and a covariance that exists
    j0 = int(np.searchsorted(t, t0))
    if not sol.success or j0 < HYD_REST_FIT or end <= j0 or n <= 3:
        return None
    J = sol.jac
    try:
        cov = np.linalg.inv(J.T @ J) * (2.0 * sol.cost / (n - 3))
    except np.linalg.LinAlgError:
        return None
    if not np.isfinite(cov[2, 2]) or cov[2, 2] <= 0:
        return None
    return float(p[2]), float(np.sqrt(cov[2, 2])), t0


def _hydraulic_starts(blocks: list[dict], k: float, m: float, alpha: float, beta: float, gamma: float):
    """(upward starts, downward starts), each a list of (F_ext, x1 - x_s, standard error [N]):
    F_ext = A*PL - k*(x1 - x_s) at the instant the piston leaves rest.  The pressure sees the
    start (A*alpha, about 4e6 N/m, turns a micrometre into newtons) where the 12-bit position
    does not.  Candidates come from the flow equation's velocity (``HYD_SIGMA_S``,
    ``HYD_START_V`` after a rest of the Gaussian's radius and ``HYD_REST_FIT`` samples); each is
    fitted (``_fit_start``) on its rest stretch (less the Gaussian's radius at its beginning,
    where a sample counted at rest may still move) and the stick band's first acceleration
    after it."""
    up, dn = [], []
    for b in blocks:
        run, dt = b["run"], b["dt"]
        P = run.params
        t, PL, xv = b["t"], b["PL_raw"], run.read("valve_position")
        g = np.sqrt(np.maximum(P.Ps - np.sign(xv) * PL, 0.0))
        s = HYD_SIGMA_S / dt
        q = gamma * g * xv - beta * PL
        v = (gauss_filter(q, s) - gauss_filter(PL, s, 1) / dt) / alpha
        still = np.abs(v) < HYD_START_V
        idx = np.arange(v.size)
        run_len = idx - np.maximum.accumulate(np.where(~still, idx, -1))
        edge = int(5 * s) + 1
        n_rest = edge + HYD_REST_FIT
        # the first acceleration ends within half a period of the hydraulic mode (the force is
        # back at F_b by then), which begins before the crossing
        n_after = edge + int(np.ceil(np.pi * np.sqrt(m / (P.A * alpha)) / dt)) + 1
        for i in np.flatnonzero(still[:-1] & ~still[1:]):
            if run_len[i] < n_rest or i < n_rest or i + edge >= v.size:
                continue
            sign = 1.0 if v[i + 1] > 0 else -1.0
            a0, a1 = i - int(run_len[i]) + 1 + edge, min(i + n_after, v.size)
            w = slice(a0, a1)
            tw = t[w]
            phi = P.A * _cumtrapz(q[w], np.diff(tw))
            d_rest = float(np.mean(b["d_raw"][a0:i + 1]))
            F = P.A * PL[w] - k * d_rest
            slope = np.polyfit(tw[:i + 1 - a0], F[:i + 1 - a0], 1)[0]
            if sign * slope <= 0:
                continue
            t_cross = t[i] + (t[i + 1] - t[i]) * (HYD_START_V - abs(v[i])) / (abs(v[i + 1]) - abs(v[i]))
            fit = _fit_start(tw, F, phi, sign, m, P.A * alpha, P.A * alpha + k, P.v_stick,
                             t_cross - np.sqrt(2.0 * m * HYD_START_V / abs(slope)))
            if fit is None:
                continue
            (up if sign > 0 else dn).append((fit[0], d_rest, fit[1]))
    return up, dn


def identify_mechanics(runs, source: str = "measured", v_min: float | None = None,
                       window_s: float | None = None) -> Identification:
    """m, k, F_offset and the friction curve (module docstring) from one run or several, their
    regressions stacked (the same plant: one set of parameters).  In each run every column of
    the regression and its left side go through one zero-phase Gaussian filter (``gauss_filter``,
    sigma ``window_s``; 3 ms with the true velocity, 20 ms from the measured position): the
    equation holds at every instant, so it holds for the filtered columns exactly, and a is the
    exact second derivative of the filtered position.  The friction law is evaluated at the
    instant's velocity (a 2 ms derivative, ``V_INST_S``) and only where the piston slides
    (|x2| >= v_stick); a sample enters where at least ``MIN_WEIGHT`` of its filter's weight
    slides, and not within ``ENTRY_GUARD`` sigma after the piston sticks.  (20 ms: on the
    designed runs of the test plants in simulation m comes out 2-9 % low at 10 ms, within
    1.5 % at 20 ms; at 30 ms the acceleration is 0.86-0.92 correlated with the position,
    near ``MAX_CORRELATION``, where m and k are not separable.)  With the sim's true velocity (a check of the method) the columns are not masked:
    samples within 4 sigma of |x2| <= ``v_min`` are left out instead.  ``v_min`` is also the
    lowest Stribeck velocity tried.  Bounds: m >= 0, k >= 0,
    f_v >= 0.  The breakaway forces use the identified k and m and the identified hydraulics
    (``_hydraulic_starts``; with the true velocity, without them, or with fewer than two starts
    each way, starts after at least 50 ms at rest of the velocity)."""
    runs = _runs(runs)
    P = runs[0].params
    blocks = [_mechanics_block(r, source, v_min, window_s) for r in runs]
    v_min = blocks[0]["v_min"]
    true_v = blocks[0]["true_v"]
    n_slide = sum(int(b["slide"].sum()) for b in blocks)
    v_all = np.concatenate([b["v"][b["slide"]] for b in blocks])
    if n_slide < 50 or not ((v_all > 0).any() and (v_all < 0).any()):
        raise IdentifyError(f"run {_ids(runs)}: too few sliding samples (|x2| >= {P.v_stick:g} m/s) in both "
                            "directions to identify the mechanics; use a run that moves both ways")
    lag = max(b["lag"] for b in blocks)
    edges = np.cumsum([0] + [int(b["slide"].sum()) for b in blocks])
    def col(fn):
        return np.concatenate([b["gf"](b["mask"] * fn(b))[b["slide"]] for b in blocks])

    y = P.A * col(lambda b: b["PL_raw"])
    up_c = col(lambda b: (b["v_raw"] > 0).astype(float))
    dn_c = -col(lambda b: (b["v_raw"] < 0).astype(float))
    ds = col(lambda b: b["d_raw"])
    as_ = np.concatenate([b["a"][b["slide"]] for b in blocks])
    vs = v_all
    vmax = float(np.max(np.abs(vs)))
    inf = np.inf

    wrow = np.ones(y.size)

    def fit(v_str):
        inner_col = col(lambda b: b["v_raw"] * (np.abs(b["v_raw"]) < v_str))
        cols = [as_, ds, up_c, dn_c, inner_col]
        lo, hi = [0.0, 0.0, -inf, -inf, -inf], [inf] * 5
        outer = (np.abs(vs) >= v_str)
        if outer.any():
            cols.append(col(lambda b: b["v_raw"] * (np.abs(b["v_raw"]) >= v_str)))
            lo.append(0.0)
            hi.append(inf)
        X = np.column_stack(cols) * wrow[:, None]
        th, ci, res, on_bound, cond = ols_hac(X, y * wrow, lag, lo, hi, edges)
        res = res / wrow
        return float((res * wrow) @ (res * wrow)), v_str, th, ci, res, on_bound, cond

    # stacked runs: each run's rows weighted by the inverse of its own residual RMS (feasible
    # weighted least squares), so that a run the model fits worse does not bias what another
    # determines better (plant_b on the virtual rig: its slow sine leaves 1.6-1.8 N RMS, its
    # chirp 0.3 N; unweighted, m came out 10-11 % low, weighted 3 %)
    if len(blocks) > 1:
        res0 = fit(np.inf)[4]
        # a run without sliding samples (the piston at rest throughout) has no rows to weight;
        # it still counts for the breakaways
        rms = [float(np.sqrt(np.mean(res0[a:b] ** 2))) if b > a else 1.0 for a, b in zip(edges[:-1], edges[1:])]
        ref = float(np.median([r for r, a, b in zip(rms, edges[:-1], edges[1:]) if b > a]))
        wrow = np.concatenate([np.full(int(b - a), ref / max(r, 1e-12 * ref + 1e-300))
                               for (a, b), r in zip(zip(edges[:-1], edges[1:]), rms)])
    # one slope first; a Stribeck range is accepted only if it explains clearly more (5 %) with
    # a viscous slope off its bound (f_v >= 0)
    best = fit(np.inf)
    cands = np.linspace(max(v_min * 1.5, 0.02), 0.95 * vmax, 40) if vmax > 0.03 else np.zeros(0)
    for v_str in cands:
        n_out = int((np.abs(vs) >= v_str).sum())
        if n_out < 50 or (np.abs(vs) < v_str).sum() < 50:
            continue
        cand = fit(v_str)
        if cand[5][-1]:
            continue
        if cand[0] < 0.95 * best[0] and (not np.isfinite(best[1]) or cand[0] < best[0]):
            best = cand
    _, v_str, th, ci, res, on_bound, cond = best
    ma_rms = float(np.sqrt(np.mean((th[0] * as_) ** 2)))
    res_rms = float(np.sqrt(np.mean(res ** 2)))
    notes = [f"velocity and acceleration: {blocks[0]['src']}", f"sliding samples: |x2| >= v_stick = {P.v_stick:g} m/s, "
             f"{100 * MIN_WEIGHT:.0f} % of the filter's weight sliding"]
    if len(runs) > 1:
        notes.append(f"mechanics: {len(runs)} runs stacked ({', '.join(str(int(n)) for n in np.diff(edges))} "
                     "sliding samples), one parameter set")
    excitation = {"mechanics_condition": cond, "velocity_max": vmax, "inertial_force_rms": ma_rms,
                  "mechanics_residual_rms": res_rms}
    ok = "at most" if cond <= MAX_CONDITION else "above"
    notes.append(f"excitation: regressor condition number {cond:.3g} ({ok} {MAX_CONDITION:g}, above which the data "
                 f"would not separate the parameters), |x2| up to {vmax:.3g} m/s, m*a RMS {ma_rms:.3g} N against a "
                 f"residual of {res_rms:.3g} N RMS")
    est = [Estimate("m", th[0], ci[0], "kg", P.m), Estimate("k", th[1], ci[1], "N/m", P.k)]
    for e, b in zip(est, on_bound[:2]):
        if b:
            e.why = "on its bound 0"
    if cond > MAX_CONDITION:
        for e in est:
            e.why = e.why or f"regressor condition number {cond:.3g} > {MAX_CONDITION:g}"
    corr = float(np.corrcoef(as_, ds)[0, 1]) if as_.std() > 0 and ds.std() > 0 else 1.0
    excitation["acceleration_position_correlation"] = corr
    if abs(corr) > MAX_CORRELATION and not true_v:
        # one frequency: a = -w^2 (x1 - c), so m*a and k*x1 trade against each other; what
        # separates them is the acceleration's fast content, which the derivative filter of
        # the measured position removes (a bias the interval does not show)
        for e in est:
            e.why = e.why or (f"acceleration and position are {abs(corr):.3f} correlated (motion at one "
                              "frequency): m*a and k*x1 are not separable; excite several frequencies")
    if ma_rms < res_rms:
        est[0].why = est[0].why or (f"the inertial force m*a ({ma_rms:.3g} N RMS) is below the residual "
                                    f"({res_rms:.3g} N RMS): excite more acceleration")
    # breakaway: F_ext without the offset at the last stuck sample before each start, with the
    # identified spring rate where the data determine it
    # (with the regression's own k the kinetic levels come out consistent: a k off by dk shifts
    # the sliding constants by -dk*mean(x1 - x_s) and F_offset by +dk*mean(x1 - x_s at the starts);
    # F_offset's interval carries that, the levels' only the difference of the two means)
    k_used, k_ci = (float(th[1]), float(ci[1])) if th[1] > 0 and not on_bound[1] else (P.k, 0.0)
    m_used = float(th[0]) if not est[0].why else P.m
    hyd = {}
    if not true_v:
        try:
            hyd = {e.name: e for e in identify_hydraulics(runs).estimates}
        except IdentifyError:
            pass
    up = dn = []
    how = ""
    # with the sim's true velocity the start is exact: the flow equation is for measured channels
    if not true_v and all(n in hyd and hyd[n].reliable for n in ("alpha", "gamma")) and "beta" in hyd:
        up, dn = _hydraulic_starts(blocks, k_used, m_used, hyd["alpha"].value, max(hyd["beta"].value, 0.0),
                                   hyd["gamma"].value)
        how = "hydraulic"
    if len(up) < 2 or len(dn) < 2:
        how = "position"
        for thr in BREAK_THRESHOLDS:
            up, dn = _breakaways(blocks, k_used, P.A, P.v_stick, threshold=thr)
            if len(up) >= 2 and len(dn) >= 2:
                break
    if len(up) >= 2 and len(dn) >= 2:
        x_break = float(np.mean([e[1] for e in up + dn]))
        if how == "hydraulic":
            def wmean(starts):
                # each start by the inverse variance of its fit; the interval from the fits' own
                # errors or the starts' scatter about the mean, whichever is wider
                f, se = np.array([e[0] for e in starts]), np.array([e[2] for e in starts])
                w = 1.0 / np.maximum(se, 1e-6) ** 2
                mean = float(w @ f / w.sum())
                var = max(1.0 / w.sum(), float(w @ (f - mean) ** 2) / ((f.size - 1) * w.sum()))
                return mean, Z95 * float(np.sqrt(var)) + P.A * BREAK_FLOOR_PA
            (up_m, up_ci), (dn_m, dn_ci) = wmean(up), wmean(dn)
        else:
            fu, fd = np.array([e[0] for e in up]), np.array([e[0] for e in dn])
            up_m, dn_m = float(np.mean(fu)), float(np.mean(fd))
            up_ci = Z95 * float(np.std(fu, ddof=1)) / np.sqrt(fu.size) + P.A * BREAK_FLOOR_PA
            dn_ci = Z95 * float(np.std(fd, ddof=1)) / np.sqrt(fd.size) + P.A * BREAK_FLOOR_PA
        F_off = -(up_m + dn_m) / 2
        F_scatter = 0.5 * (up_ci + dn_ci)
        F_ci = float(np.hypot(F_scatter, x_break * k_ci))
        lev_ci = float(np.hypot(F_scatter, (x_break - float(np.mean(ds))) * k_ci))
        Fs = (up_m - dn_m) / 2
        off_why = (f"F_ext at the starts uses k, which the data do not determine ({est[1].why})"
                   if est[1].why else "")
        est += [Estimate("F_offset", F_off, F_ci, "N", P.F_offset, why=off_why),
                Estimate("breakaway", Fs, F_scatter, "N", None)]
        if how == "hydraulic":
            notes.append("breakaway is |F_ext| at the instant the piston leaves rest: each start's rest stretch "
                         "and the stick band's first acceleration fitted to the pressure (flow equation with the "
                         "identified alpha, beta, gamma and m), the starts weighted by their fits' errors (Fs "
                         "within 0.5 % on the designed excitation of the test plants in sim); it is reported, "
                         "not written to the parameter file")
            rest = (f">= {1e3 * HYD_SIGMA_S * 5:g} ms + {HYD_REST_FIT} samples at rest by the flow equation")
        else:
            notes.append("breakaway is |F_ext| when the measured position leaves rest; the force ramps through "
                         "the stick band at 10-80 N/ms on a position loop, so the late reading is biased; "
                         "it is reported, not written to the parameter file")
            rest = ">= 50 ms at rest"
        notes.append(f"breakaway: {len(up)} starts upward, {len(dn)} downward (after {rest}; "
                     f"spring rate {k_used:.6g} N/m); Fs_pos = Fs_neg assumed (thesis §2.2) to separate F_offset")
        fk_why = ""
    else:
        F_off, F_ci, lev_ci = 0.0, 0.0, 0.0
        fk_why = "fewer than two starts each way: F_offset and the kinetic levels are not separable"
        notes.append("breakaway: fewer than two starts each way after >= 50 ms at rest; F_offset, Fk_pos and "
                     f"Fk_neg not identified (only Fk_pos - F_offset = {th[2]:.4g} N and Fk_neg + F_offset = "
                     f"{th[3]:.4g} N); add a slow position sine (the preset ident_excite_sine: hydroservo run ident_excite_sine)")
    # th[2] = Fk_pos - F_offset, th[3] = Fk_neg + F_offset (the regressor of Fk_neg is -[x2<0])
    fk = [Estimate("Fk_pos", th[2] + F_off, float(np.hypot(ci[2], lev_ci)), "N", P.Fk_pos, why=fk_why),
          Estimate("Fk_neg", th[3] - F_off, float(np.hypot(ci[3], lev_ci)), "N", P.Fk_neg, why=fk_why)]
    est += fk
    est += [Estimate("f_str", th[4], ci[4], "N s/m", P.f_str)]
    if np.isfinite(v_str):
        step = (cands[1] - cands[0]) if cands.size > 1 else 0.0
        est += [Estimate("v_str", float(v_str), float(step), "m/s", P.v_str)]
        if th.size > 5:
            est += [Estimate("f_v", th[5], ci[5], "N s/m", P.f_v, why="on its bound 0" if on_bound[5] else "")]
    else:
        notes.append(f"one friction slope over |x2| <= {vmax:.3g} m/s: no Stribeck edge in the data, "
                     "so v_str and f_v are not identified (excite velocities beyond v_str to see them)")
    _judge(est, notes)
    if not all(_sim_truth(r) for r in runs):
        for e in est:
            e.true = None
    t_res = np.concatenate([b["t"][b["slide"]] for b in blocks])
    out = Identification(est, {"mechanics": (t_res, res)}, notes, {"mechanics": n_slide})
    out.excitation.update(excitation)
    return out


#: sigma [s] of the zero-phase Gaussian through which every signal of the integrated flow
#: equation goes (it is linear: the filtered signals obey it exactly; the pressure's noise at
#: the window's ends, which biases Ch, drops by the filter's gain)
SMOOTH_HYDRAULICS = 0.002


def _hydraulics_block(run, window_s: float, smooth_s: float = SMOOTH_HYDRAULICS):
    """One run's integrated windows (y, X, window centre times) for ``identify_hydraulics``."""
    P = run.params
    t = run.read("t")
    if t.size < 64:
        raise IdentifyError(f"run {run.run_id}: {t.size} samples in the window; identification needs more")
    dt = float(np.median(np.diff(t)))
    x1 = run.read("position")
    PL = run.read("load_pressure")
    xv = run.read("valve_position")
    g = np.sqrt(np.maximum(P.Ps - np.sign(xv) * PL, 0.0))
    ok = (np.abs(xv) < 0.98 * P.xv_max) & (np.abs(PL) < 0.95 * P.Ps) & (np.abs(P.Cv * g * xv) < 0.98 * P.Q_max)
    ok &= np.isfinite(x1) & np.isfinite(PL) & np.isfinite(xv)

    L = max(2, int(round(window_s / dt)))
    step = max(1, L // 10)
    a = np.arange(0, t.size - L, step)
    bad = np.concatenate([[0], np.cumsum(~ok)])
    a = a[bad[a + L + 1] - bad[a] == 0]          # windows with every sample usable
    b = a + L
    sig = smooth_s / dt

    def sm(y):
        return gauss_filter(y, sig) if sig > 0.3 else y

    cPL, cG = _cumtrapz(sm(np.where(ok, PL, 0.0)), dt), _cumtrapz(sm(np.where(ok, g * xv, 0.0)), dt)
    x1s, PLs = sm(x1), sm(PL)
    y = P.A * (x1s[b] - x1s[a])
    X = np.column_stack([-(PLs[b] - PLs[a]), -(cPL[b] - cPL[a]), cG[b] - cG[a]])
    return y, X, t[a + L // 2], 2 * (L // step), float(ok.mean())


def identify_hydraulics(runs, source: str = "measured", window_s: float = 0.05) -> Identification:
    """alpha, beta, gamma of eq. 2.3 from the measured position, pressure and spool of one run or
    several (their windows stacked), integrated over windows of ``window_s`` (every tenth of a
    window), so that nothing is differentiated:

        A*(x1(b) - x1(a)) = -Ch*(PL(b) - PL(a)) - Ctp*int_a^b PL dt + Cv*int_a^b g*xv dt,
        g = sqrt(Ps - sgn(xv)*PL)

    (the compressibility equation of MODEL.md §2.2 step 5 times Ch, integrated).  The piston's
    displacement is the left side: it is the large, accurate term (alpha*x2 and gamma*g*xv
    nearly cancel, so with PL' on the left any noise in the velocity or the spool biases all three
    towards zero together).  Then alpha = A/Ch, beta = Ctp/Ch, gamma = Cv/Ch with their
    intervals by the delta method.  Stuck samples count (there x1 does not move and the valve's
    flow goes into PL alone, which pins Ch best); windows where the spool is at its stroke, the
    flow at its limit or |PL| near Ps are left out.  Bounds: Ch > 0, Ctp >= 0, Cv >= 0.
    ``source`` is accepted for symmetry with the mechanics: no velocity is used."""
    runs = _runs(runs)
    for r in runs:
        _check_source(r, source)
    P = runs[0].params
    parts = [_hydraulics_block(r, window_s) for r in runs]
    n_win = sum(p[0].size for p in parts)
    if n_win < 20:
        usable = ", ".join(f"{100 * p[4]:.0f} %" for p in parts)
        raise IdentifyError(f"run {_ids(runs)}: too few {1e3 * window_s:g} ms windows with the spool inside its "
                            f"stroke to identify alpha, beta, gamma (usable samples: {usable}); lower the "
                            "excitation's command")
    y = np.concatenate([p[0] for p in parts])
    X = np.concatenate([p[1] for p in parts])
    edges = np.cumsum([0] + [p[0].size for p in parts])
    # windows overlap by 9/10: the HAC lag covers that
    th, ci, res, on_bound, cond = ols_hac(X, y, max(p[3] for p in parts), [0.0, 0.0, 0.0], [np.inf] * 3, edges)
    Ch, Ctp, Cv = th
    rel_ch = ci[0] / Ch if Ch > 0 else np.inf
    vals = (P.A / Ch if Ch > 0 else np.nan, Ctp / Ch if Ch > 0 else np.nan, Cv / Ch if Ch > 0 else np.nan)
    cis = [vals[0] * rel_ch, abs(vals[1]) * float(np.hypot(rel_ch, ci[1] / Ctp if Ctp > 0 else np.inf)),
           vals[2] * float(np.hypot(rel_ch, ci[2] / Cv if Cv > 0 else np.inf))]
    names = (("alpha", "N/m^3", P.alpha), ("beta", "1/s", P.beta), ("gamma", "Pa^0.5/(m s)", P.gamma))
    truth = all(_sim_truth(r) for r in runs)
    est = [Estimate(n, float(vals[i]), float(cis[i]), u, tv if truth else None,
                    why="on its bound 0" if on_bound[i] else "")
           for i, (n, u, tv) in enumerate(names)]
    notes = [f"hydraulics: the compressibility equation integrated over {1e3 * window_s:g} ms windows "
             f"({n_win} windows), the measured displacement on the left: no derivative of a measured signal",
             f"hydraulics excitation: regressor condition number {cond:.3g}"]
    if cond > MAX_CONDITION:
        for e in est:
            e.why = e.why or f"regressor condition number {cond:.3g} > {MAX_CONDITION:g}"
    _judge(est, notes)
    out = Identification(est, {"hydraulics": (np.concatenate([p[2] for p in parts]), res)}, notes,
                         {"hydraulics": int(n_win)})
    out.excitation["hydraulics_condition"] = cond
    return out


#: the spool may sit at its stroke in at most this share of a run's samples
MAX_SATURATED = 0.5
PARTS = {"mechanics": identify_mechanics, "hydraulics": identify_hydraulics}


def check_excitation(runs) -> dict[str, float]:
    """Checks every identification needs, before any fit: the measured channels are there and
    the valve is not saturated through most of a run (then the flow no longer follows the
    spool and the piston's motion says nothing of gamma).  IdentifyError with the run and the
    share otherwise; the shares as ``excitation`` entries."""
    out = {}
    for r in _runs(runs):
        missing = [n for n in ("position", "load_pressure", "valve_position") if n not in r]
        if missing:
            raise IdentifyError(f"run {r.run_id}: no {', '.join(missing)} channel; identification needs the "
                                "measured position, load pressure and valve position")
        xv = r.read("valve_position")
        sat = float(np.mean(np.abs(xv) >= 0.98 * r.params.xv_max)) if xv.size else 1.0
        out[f"valve_saturated_share[{r.run_id}]"] = sat
        if sat > MAX_SATURATED:
            raise IdentifyError(f"run {r.run_id}: the valve is at its stroke limit in {100 * sat:.0f} % of the "
                                f"samples (more than {100 * MAX_SATURATED:.0f} %): the data cannot identify the "
                                "plant; lower the excitation's amplitude (the presets ident_excite_sine and ident_excite_chirp: docs/analysis.md, Excitation)")
    return out


def identify(runs, what: tuple[str, ...] = ("mechanics", "hydraulics"), source: str = "measured",
             strict: bool = False) -> Identification:
    """Identify ``what`` (mechanics, hydraulics) from one run or a sequence of runs of one plant,
    their regressions stacked (each run through its own filters).  ``check_excitation`` first.
    A part the data cannot support is a note, or with ``strict`` an IdentifyError; no part at
    all is always an IdentifyError."""
    runs = _runs(runs)
    # the friction and flow model fitted is the detailed one (MODEL.md 2.2); a run of the reduced
    # model (eq. 2.3: viscous damping b, no friction) gave determined-looking values 3.4 times off
    reduced = [r.run_id for r in runs if getattr(r, "plant_model", "") == "reduced"]
    if reduced:
        raise IdentifyError(f"identify: run {reduced[0]} is of the reduced model (eq. 2.3: viscous damping b, no "
                            "friction), which identify does not fit (it fits the detailed model, MODEL.md 2.2): "
                            "run the experiment with plant.model=detailed, or identify a rig's runs")
    unknown = [p for p in what if p not in PARTS]
    if unknown:
        raise IdentifyError(f"identify: unknown part {unknown[0]!r} (allowed: {', '.join(PARTS)})")
    out = Identification([])
    out.excitation.update(check_excitation(runs))
    errors = []
    for part in what:
        try:
            r = PARTS[part](runs, source)
        except IdentifyError as exc:
            if strict:
                raise
            errors.append(str(exc))
            continue
        out.estimates += r.estimates
        out.residuals.update(r.residuals)
        out.notes += r.notes
        out.samples.update(r.samples)
        out.excitation.update(r.excitation)
    if not out.estimates:
        raise IdentifyError("; ".join(errors))
    out.notes += errors
    out.runs = [r.run_id for r in runs]
    return out


__all__ = ["Estimate", "Identification", "IdentifyError", "identify", "identify_mechanics", "identify_hydraulics",
           "check_excitation", "estimate_friction", "friction_kinematics", "model_friction_curve", "slip_friction",
           "savgol_derivatives", "ols_hac"]
