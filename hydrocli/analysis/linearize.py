"""Linearise the closed loop (plant + estimators + controller) around its operating point.

No second copy of any law: the map is one engine tick (MODEL.md §3) run through the real
compiled kernels,

    s_{k+1} = F(s_k, r_k, r'_k),      o_k = G(s_k, r_k, r'_k)

where s is the full state (plant state, observer state, controller state) and o the
logged row (backend signals, command u_k, controller internals).  Its Jacobians are
taken by central finite differences about the fixed point s* = F(s*, r0, 0) under the
constant reference r0 (the offset of the config's reference):

    A = dF/ds, B_r = dF/dr, B_rd = dF/dr',  C = dG/ds, D_r = dG/dr, D_rd = dG/dr'

* The sampled loop is stable iff the spectral radius max|eig(A)| < 1.
* Continuous-time eigenvalues are lambda = log(mu)/T of the same map at a very small
  period T_c (1e-5 s, one RK4 substep, the controller's filters re-discretised at T_c),
  Richardson-extrapolated from T_c and 2*T_c to T -> 0.  Dead-beat modes (mu = 0, e.g. the
  rate limiter, which follows u within one substep) have no continuous counterpart and are
  left out.
* The frequency response from r to any logged signal is G(z) = C (zI - A)^-1 B(w) + D(w)
  with z = exp(jwT) and B(w) = B_r + jw B_rd (r' = jw r for a sinusoid).

Non-smooth elements have no derivative at the operating point, so the linearisation
replaces them (``LINEARISATION_OVERRIDES``; ``analyze`` prints the list): the plant's
Karnopp/Stribeck friction by its viscous part f_v (a piston at rest sticks, and the stick
band has no slope), the friction feed-forward's sgn(v) off, the 3-tap median off (the
identity: a median of equal values passes no small perturbation), the command's rate limiter
the identity (no small perturbation reaches its 800 V/s), sensors ideal (no quantisation).
A continuous-timing controller is linearised as the same law sampled once a tick: its T -> 0
modes are the continuous loop's, its spectral radius that of the loop sampled at the rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hydrocli.config import REFERENCE_KEYS, ExperimentConfig, validate_dict
from hydrocli.core import units
from hydrocli.run.build import build
from hydrocli.model.controllers import backstepping as bs
from hydrocli.model.estimators import MEDIAN_LEN, N_OBS_STATE, _S_ACC, _S_IIR, _S_KAL, _S_LPD, _S_MED
from hydrocli.model.params import PlantParams

#: period at which the "continuous-time" eigenvalues are taken [s]
T_CONTINUOUS = 1e-5
#: |mu| below this is a dead-beat mode of the sampled map (no continuous-time counterpart)
DEADBEAT = 1e-6


class AnalysisError(ValueError):
    """An experiment that cannot be linearised: one line for the user (exit code 2)."""


# state tables: (name, unit, finite-difference scale), one per slot; None = a flag, not perturbed
_PLANT_STATES = {
    "detailed": (("x1", "m", 1e-3), ("x2", "m/s", 1e-3), ("PL", "Pa", 1e4), ("xv", "m", 1e-6),
                 ("xv_dot", "m/s", 1e-3), ("u_rl", "V", 1e-3)),
    "reduced": (("x1", "m", 1e-3), ("x2", "m/s", 1e-3), ("x3", "Pa", 1e4), ("x4", "m", 1e-6),
                ("unused", "-", 1.0), ("u_held", "V", 1e-3)),
}


def _observer_states():

    s: list = [None] * N_OBS_STATE
    s[_S_LPD], s[_S_LPD + 1] = ("lpd_x_prev", "m", 1e-3), ("lpd_y_prev", "m/s", 1e-3)
    s[_S_ACC], s[_S_ACC + 1] = ("acc_x_prev", "m/s", 1e-3), ("acc_y_prev", "m/s^2", 1e-2)
    s[_S_MED] = None  # ring index: a flag
    for i in range(MEDIAN_LEN):
        s[_S_MED + 1 + i] = (f"median_{i}", "m/s", 1e-3)
    for i in range(3):
        s[_S_IIR + i] = (f"pfilt_x{i + 1}", "Pa", 1e4)
        s[_S_IIR + 3 + i] = (f"pfilt_y{i + 1}", "Pa", 1e4)
    # the Kalman velocity observer's prediction s^- = [x1, x2, d] (velocity.estimator: observer)
    s[_S_KAL], s[_S_KAL + 1], s[_S_KAL + 2] = ("kalman_x1", "m", 1e-3), ("kalman_x2", "m/s", 1e-3), \
        ("kalman_d", "N", 1.0)
    return tuple(s)


def _controller_states(controller):

    if not isinstance(controller, bs._Tracking):
        return ()
    s: list = [None] * bs.N_STATE
    s[bs.CS.x4d_prev] = ("x4d_prev", "m", 1e-6)
    s[bs.CS.x4d_rate] = ("x4d_rate_prev", "m/s", 1e-4)
    g = float(controller.params[bs.BS.gamma])
    s[bs.CS.g_up] = ("gamma_hat_u", "Pa^0.5/(m s)", 1e-3 * g)
    s[bs.CS.g_low] = ("gamma_hat_l", "Pa^0.5/(m s)", 1e-3 * g)
    return tuple(s)


#: what the linearisation changes in the config, and why (printed by analyze)
LINEARISATION_OVERRIDES = (
    ("sensors.enabled", False, "ideal sensors (quantisation has no derivative)"),
    ("controller.velocity.median", False, "a median of equal values passes no small perturbation"),
    ("controller.friction_feedforward.enabled", False, "sgn(v) has no derivative at v = 0"),
    ("controller.supervisor.enabled", False, "linearised in the tracking phase"),
    ("plant.params.Fs_pos", 0.0, "friction -> its viscous part f_v (stick has no slope)"),
    ("plant.params.Fs_neg", 0.0, ""),
    ("plant.params.Fk_pos", 0.0, ""),
    ("plant.params.Fk_neg", 0.0, ""),
    ("plant.params.rate_limit", 1.0e12, "the rate limiter as the identity (a small perturbation never reaches "
                                         "its 800 V/s; off the fixed point it would stall Newton's steps)"),
)


def _shown(path: str, value, cfg: ExperimentConfig) -> str:
    """A setting's value as a note shows it: YAML's spelling (true, false, a name), a plant parameter
    in its unit and display units, its parameter set's value where the config leaves it unset."""
    if path.startswith("plant.params."):
        name = path.rsplit(".", 1)[1]
        if value is None:
            value = getattr(cfg.plant.parameters(), name)
        return units.fmt(float(value), PlantParams.unit(name))
    if isinstance(value, bool):
        return "true" if value else "false"
    return "null" if value is None else str(value)


def linearisable(cfg: ExperimentConfig, rate: float | None = None, substeps: int | None = None,
                 duration: float | None = None) -> tuple[ExperimentConfig, list[str]]:
    """The config with ``LINEARISATION_OVERRIDES`` applied (only where they change something)
    and optionally another loop rate; returns (config, notes on what changed)."""
    raw = cfg.resolved()
    notes = []
    for path, value, why in LINEARISATION_OVERRIDES:
        node = raw
        keys = path.split(".")
        for key in keys[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
            if node is None:
                break
        if node is None or (keys[-1] not in node and keys[0] != "plant"):
            continue
        if raw["plant"]["model"] == "reduced" and keys[0] == "plant":
            continue  # the reduced model has no Karnopp friction
        old = node.get(keys[-1])
        if old != value:
            node[keys[-1]] = value
            if why:
                notes.append(f"{path}: {_shown(path, old, cfg)} -> {_shown(path, value, cfg)} ({why})")
    be = raw.get("backend")
    if isinstance(be, dict) and be.get("type", "sim") != "sim" or isinstance(be, str) and be != "sim":
        kind = be.get("type") if isinstance(be, dict) else be
        raw["backend"] = "sim"
        notes.append(f"backend: {kind} -> sim (the loop is linearised on its model: the config's plant)")
    ctl = raw.get("controller") or {}
    if ctl.get("timing") == "continuous":
        ctl["timing"] = "sampled"
        notes.append("controller.timing: continuous -> sampled (the tick map is the law sampled once a "
                     "tick; its T -> 0 modes are the continuous-timing loop's, its spectral radius the "
                     "loop's if it ran sampled at this rate)")
    if raw["plant"]["model"] == "detailed":
        P = cfg.plant.parameters()
        if P.f_str != P.f_v:
            raw["plant"]["params"]["f_str"] = P.f_v  # the Stribeck slope -> viscous as well
            notes.append(f"plant.params.f_str: {_shown('plant.params.f_str', P.f_str, cfg)} -> "
                         f"{_shown('plant.params.f_str', P.f_v, cfg)} (friction -> viscous f_v)")
    ref = raw["reference"]
    if ref["kind"] == "table":
        raise AnalysisError("reference.kind: table: linearise about a constant reference instead "
                            "(allowed: constant, sine, square, chirp; the offset is the operating point)")
    # a constant reference at the offset: the operating point (it takes only its own keys)
    raw["reference"] = {k: v for k, v in ref.items() if k in REFERENCE_KEYS["constant"]} | {"kind": "constant"}
    if rate is not None:
        raw["rate"] = float(rate)
    if substeps is not None:
        raw["substeps"] = int(substeps)
    raw["duration"] = float(duration) if duration is not None else max(2.0 / raw["rate"], 2e-3)
    raw["metrics"] = {"settle_time": 0.0}
    try:
        return validate_dict(raw, "<linearised config>", check_files=False), notes
    except ValueError as exc:
        raise AnalysisError(str(exc)) from None


# ---------------------------------------------------------------- the tick map


class TickMap:
    """One engine tick (engine.run_loop: sample, step, clip, apply, advance) as a function of
    the full state vector, through the real backend and controller objects."""

    def __init__(self, cfg: ExperimentConfig):
        self.cfg = cfg
        ex = build(cfg)
        self.backend, self.controller = ex.backend, ex.controller
        self.T = cfg.T
        self.limit = cfg.command_limit
        self.backend.begin(1)
        self.controller.begin(1)
        c = self.controller
        self._parts = [(self.backend.x, _PLANT_STATES[cfg.plant.model]),
                       (c.observer.state, _observer_states())]
        if getattr(c, "state", None) is not None:
            self._parts.append((c.state, _controller_states(c)))
        self.names: list[str] = []
        self.units: list[str] = []
        self.scales: list[float] = []
        self._slots: list[tuple[int, int]] = []
        for pi, (arr, table) in enumerate(self._parts):
            for i, spec in enumerate(table):
                if spec is not None:
                    self.names.append(spec[0])
                    self.units.append(spec[1])
                    self.scales.append(spec[2])
                    self._slots.append((pi, i))
        self.scales = np.array(self.scales)
        sigs = list(self.backend.signals) + [("command", "V", "")] + list(c.signals)
        self.output_names = [s[0] for s in sigs]
        self.output_units = [s[1] for s in sigs]
        # bumpless start from the initial plant state, as the engine does, then one tick so the
        # controller's first-tick flags (x4d' and gamma_hat initialised) are set: the map is
        # that of every later tick (the state is then the one at t = T)
        c.init(self.backend.sample(0))
        self(self.get(), 0.0)

    def get(self) -> np.ndarray:
        return np.array([self._parts[p][0][i] for p, i in self._slots])

    def set(self, s: np.ndarray) -> None:
        for (p, i), v in zip(self._slots, s):
            self._parts[p][0][i] = v

    def snapshot(self):
        return [arr.copy() for arr, _ in self._parts]

    def restore(self, snap) -> None:
        for (arr, _), saved in zip(self._parts, snap):
            arr[:] = saved

    def __call__(self, s: np.ndarray, r: float, r_dot: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(s_{k+1}, o_k) from s_k under the reference (r, r'); flags keep their current values."""
        self.set(s)
        b, c = self.backend, self.controller
        y = b.sample(0)
        u = c.step(0, y, r, r_dot)
        u = min(max(u, -self.limit), self.limit)
        b.apply(u)
        fault = b.advance()
        out = np.concatenate([b.log[0], [u], c.log[0]])
        if fault is not None:
            out[:] = np.nan
        return self.get(), out


@dataclass
class Linearisation:
    """The sampled linear model of the loop about its operating point."""

    T: float
    names: list[str]
    units: list[str]
    s0: np.ndarray
    o0: np.ndarray
    A: np.ndarray
    B: np.ndarray        # (n, 2): d/dr, d/dr'
    C: np.ndarray
    D: np.ndarray        # (m, 2)
    output_names: list[str]
    output_units: list[str]
    r0: float
    residual: float      # max |F(s0) - s0| / scale at the operating point
    drift: tuple[str, float, str] = ("", 0.0, "")  # the state that moves most per tick there: name, change, unit
    notes: list[str] = field(default_factory=list)
    keep: np.ndarray | None = None   # states that take part (inert flags removed)

    @property
    def eigenvalues(self) -> np.ndarray:
        A = self.A[np.ix_(self.keep, self.keep)] if self.keep is not None else self.A
        return np.linalg.eigvals(A)

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))

    def output(self, name: str) -> int:
        try:
            return self.output_names.index(name)
        except ValueError:
            raise AnalysisError(f"signal {name!r}: not logged by this experiment "
                                f"(allowed: {', '.join(self.output_names)})") from None

    def frequency_response(self, f: np.ndarray, output: str) -> np.ndarray:
        """Complex response of a logged signal to the reference r at frequencies f [Hz]
        (sampled: z = exp(j w T); r' = j w r)."""
        j = self.output(output)
        w = 2 * np.pi * np.asarray(f, dtype=float)
        n = self.A.shape[0]
        out = np.empty(w.shape, dtype=complex)
        for i, wi in enumerate(w):
            z = np.exp(1j * wi * self.T)
            Bw = self.B[:, 0] + 1j * wi * self.B[:, 1]
            x = np.linalg.solve(z * np.eye(n) - self.A, Bw)
            out[i] = self.C[j] @ x + self.D[j, 0] + 1j * wi * self.D[j, 1]
        return out


def _jacobians(tm: TickMap, s0: np.ndarray, r0: float, eps: float = 1e-4):
    """Central differences of F and G in s (steps eps*scale) and in r, r'."""
    n = s0.size
    snap = tm.snapshot()
    f0, o0 = tm(s0, r0)
    tm.restore(snap)
    m = o0.size
    A = np.empty((n, n))
    C = np.empty((m, n))
    for i in range(n):
        h = eps * tm.scales[i]
        sp = s0.copy()
        sp[i] += h
        fp, op = tm(sp, r0)
        tm.restore(snap)
        sm = s0.copy()
        sm[i] -= h
        fm, om = tm(sm, r0)
        tm.restore(snap)
        A[:, i] = (fp - fm) / (2 * h)
        C[:, i] = (op - om) / (2 * h)
    B = np.empty((n, 2))
    D = np.empty((m, 2))
    r_scale = max(abs(r0), 1.0) * 1e-6 if r0 != 0 else 1e-6
    for col, (dr, drd) in enumerate(((r_scale, 0.0), (0.0, r_scale))):
        fp, op = tm(s0, r0 + dr, drd)
        tm.restore(snap)
        fm, om = tm(s0, r0 - dr, -drd)
        tm.restore(snap)
        B[:, col] = (fp - fm) / (2 * r_scale)
        D[:, col] = (op - om) / (2 * r_scale)
    return f0, o0, A, B, C, D


def _operating_point(tm: TickMap, r0: float, s_guess: np.ndarray) -> tuple[np.ndarray, float]:
    """Fixed point s* = F(s*, r0, 0) by Newton steps with a least-squares solve (F - I is
    singular along a marginal mode such as gamma_hat at zero error, and along inert slots).
    A full step is tried first and kept when it lowers the residual or, in the first
    iterations, when it stays finite (from a guess far off, Newton's first step often passes
    through a larger residual: a monotone line search then stalls); otherwise it is halved.
    Returns the best point met and its residual (max |F(s) - s| / scale)."""
    snap = tm.snapshot()
    s = s_guess.copy()
    sc = tm.scales
    best = (np.inf, s.copy())
    stalled = 0
    for it in range(60):
        f, _o = tm(s, r0)
        tm.restore(snap)
        res = (f - s) / sc
        err = float(np.max(np.abs(res))) if np.all(np.isfinite(res)) else np.inf
        if err < 0.999 * best[0]:
            stalled = 0
        else:
            stalled += 1
        if err < best[0]:
            best = (err, s.copy())
        if err < 1e-9 or stalled > 4:
            break
        _, _, A, _, _, _ = _jacobians(tm, s, r0)
        M = (A - np.eye(s.size)) * sc[None, :] / sc[:, None]
        step, *_ = np.linalg.lstsq(M, -res, rcond=1e-10)
        lam = 1.0
        trial = s + step * sc
        for _ls in range(20):
            trial = s + lam * step * sc
            ft, _ = tm(trial, r0)
            tm.restore(snap)
            rt = (ft - trial) / sc
            if np.all(np.isfinite(rt)) and (np.max(np.abs(rt)) < err or (it < 3 and lam == 1.0)):
                break
            lam *= 0.5
        s = trial
    return best[1], best[0]


def _relax(tm: TickMap, r0: float, ticks: int) -> np.ndarray:
    """Run the tick map from its initial state, the reference ramped from 0 to r0 over the
    first half of ``ticks`` and then held (a gentle start, no saturation), as a start for
    Newton; stops at the first non-finite state."""
    s = tm.get()
    ramp = max(ticks // 2, 1)
    slope = r0 / (ramp * tm.T)
    for k in range(ticks):
        r, rd = (r0 * k / ramp, slope) if k < ramp else (r0, 0.0)
        nxt, _ = tm(s, r, rd)
        if not np.all(np.isfinite(nxt)):
            break
        s = nxt
    return s


def _rest_state(cfg: ExperimentConfig, x1: float) -> np.ndarray:
    """The plant state at rest at position x1 (MODEL.md §2.1/2.2 with x2 = 0): the load pressure
    that balances the spring and the offset, the spool that passes the leakage flow, the
    command that holds that spool: [x1, 0, PL, xv, 0, u]."""
    P = cfg.plant.parameters()
    if cfg.plant.model == "reduced":
        PL = P.k * x1 / P.A
        xv = P.beta * PL / (P.gamma * math.sqrt(max(P.Ps - math.copysign(1.0, PL) * PL, 1.0)))
    else:
        d = x1 - P.x_s
        if cfg.plant.spring == "contact":
            d = max(d, 0.0)
        PL = (P.k * d - P.F_offset) / P.A
        xv = P.Ctp * PL / (P.Cv * math.sqrt(max(P.Ps - math.copysign(1.0, PL) * PL, 1.0)))
    return np.array([x1, 0.0, PL, xv, 0.0, xv / P.K])


def _rest_residual(tm: TickMap, r0: float, z: np.ndarray, ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """The loop with the plant frozen at rest at x1 = z[0] (and the adaptive estimates held at
    z[1], when the loop adapts), after ``ticks`` ticks in which the estimators and filters settle
    on that plant state: ([command the controller gives - command that holds the plant, the
    estimates' drift per tick / scale], the state)."""
    snap = tm.snapshot()
    plant = _rest_state(tm.cfg, float(z[0]))
    n_plant = len(_PLANT_STATES[tm.cfg.plant.model])
    s = tm.get()
    s[:n_plant] = plant
    held = np.array([n.startswith("gamma_hat") for n in tm.names])
    if z.size > 1:
        s[held] = z[1]
    g0 = s[held].copy()
    o = None
    for _ in range(ticks):
        nxt, o = tm(s, r0)
        drift = (nxt[held] - g0) / tm.scales[held] if held.any() else np.zeros(0)
        nxt[:n_plant] = plant
        nxt[held] = g0
        if not np.all(np.isfinite(nxt)):
            tm.restore(snap)
            return np.full(z.size, np.nan), s
        s = nxt
    tm.restore(snap)
    u = float(o[tm.output_names.index("command")]) if o is not None else np.nan
    out = [u - plant[5]]
    if z.size > 1:
        out.append(float(drift[np.argmax(np.abs(drift))]) if drift.size else 0.0)
    return np.array(out), s


def _operating_point_at_rest(tm: TickMap, r0: float, x1_guess: float) -> np.ndarray | None:
    """The fixed point as the position x1 at which the loop's command holds the plant at rest
    and, in an adaptive loop, the estimate gamma_hat at which it stops adapting (Newton on
    ``_rest_residual`` in these one or two unknowns), for loops whose full-state Newton wanders
    off (the force loop: weakly damped without friction, its filters near-singular).  Under a
    model mismatch an adaptive loop has no fixed point at the initial gamma_hat: its estimate
    moves until the tracking error vanishes."""
    ticks = max(int(0.5 * tm.cfg.rate), 200)
    names = tm.names
    adaptive = getattr(tm.cfg.controller, "adaptation", None) is not None and "gamma_hat_u" in names
    z = np.array([x1_guess] + ([tm.get()[names.index("gamma_hat_u")]] if adaptive else []))
    h = np.array([1e-5] + ([1e-4 * z[1]] if adaptive else []))
    for _ in range(30):
        f, st = _rest_residual(tm, r0, z, ticks)
        if not np.all(np.isfinite(f)):
            return None
        if np.max(np.abs(f)) < 1e-9:
            return st
        J = np.empty((f.size, z.size))
        for j in range(z.size):
            dz = np.zeros(z.size)
            dz[j] = h[j]
            J[:, j] = (_rest_residual(tm, r0, z + dz, ticks)[0] - f) / h[j]
        step = np.linalg.lstsq(J, -f, rcond=None)[0]
        z = z + step
    f, st = _rest_residual(tm, r0, z, ticks)
    return st if np.all(np.isfinite(f)) and np.max(np.abs(f)) < 1e-6 else None


#: period at which the operating point is searched (the fixed point is the same physical
#: state at any period; 10 kHz is close to continuous time and cheap to relax)
RATE_SEARCH = 1e4


def operating_point(cfg: ExperimentConfig) -> np.ndarray:
    """The fixed point under the constant reference: relax the loop at ``RATE_SEARCH`` for
    0.5 s from the config's initial state, then Newton (from the initial state if the
    relaxed loop diverged)."""
    lcfg, _ = linearisable(cfg, rate=RATE_SEARCH, substeps=1)
    r0 = float(cfg.reference.offset)
    tm = TickMap(lcfg)
    start = tm.get()
    guess = _relax(tm, r0, int(0.5 * RATE_SEARCH))
    tm = TickMap(lcfg)
    s0, res = _operating_point(tm, r0, guess)
    if res > 1e-6:
        s1, res1 = _operating_point(TickMap(lcfg), r0, start)
        if res1 < res:
            s0, res = s1, res1
    if res > 1e-6:
        # at the config's own rate: the plant at rest, the estimators settled on it
        own, _ = linearisable(cfg)
        tm = TickMap(own)
        rest = _operating_point_at_rest(tm, r0, float(start[0]))
        if rest is not None:
            s2, res2 = _operating_point(tm, r0, rest)
            if res2 < res:
                s0 = s2
    return s0


def linearise(cfg: ExperimentConfig, rate: float | None = None, substeps: int | None = None,
              s_guess: np.ndarray | None = None) -> Linearisation:
    """The sampled linear model of ``cfg``'s loop (at ``rate`` if given) about its operating point."""
    lcfg, notes = linearisable(cfg, rate=rate, substeps=substeps)
    r0 = float(cfg.reference.offset)
    if s_guess is None:
        s_guess = operating_point(cfg)
    tm = TickMap(lcfg)
    s0, residual = _operating_point(tm, r0, s_guess)
    f0, o0, A, B, C, D = _jacobians(tm, s0, r0)
    n = s0.size
    # inert slots (identity row and column: a state nothing reads and nothing drives)
    eye = np.eye(n)
    keep = np.array([not (np.allclose(A[i], eye[i], atol=1e-12) and np.allclose(A[:, i], eye[:, i], atol=1e-12))
                     for i in range(n)])
    d = (f0 - s0) / tm.scales
    i = int(np.nanargmax(np.abs(d))) if np.any(np.isfinite(d)) else 0
    drift = (tm.names[i], float(f0[i] - s0[i]), tm.units[i])
    return Linearisation(T=lcfg.T, names=tm.names, units=tm.units, s0=s0, o0=o0, A=A, B=B, C=C, D=D,
                         output_names=tm.output_names, output_units=tm.output_units, r0=r0,
                         residual=residual, notes=notes, keep=keep, drift=drift)


def continuous_eigenvalues(cfg: ExperimentConfig, T_c: float = T_CONTINUOUS,
                           s_guess: np.ndarray | None = None) -> np.ndarray:
    """lambda = log(mu)/T of the tick map at T_c and 2*T_c, Richardson-extrapolated to T -> 0
    (first order in T: the ZOH's half-period delay), dead-beat modes removed, sorted by
    frequency."""
    # the operating point is the same physical state at any period: find it where relaxing
    # and Newton are cheap and well conditioned (10 kHz), then polish it at T_c and 2*T_c
    guess = operating_point(cfg) if s_guess is None else s_guess
    lin1 = linearise(cfg, rate=1.0 / T_c, substeps=1, s_guess=guess)
    lin2 = linearise(cfg, rate=0.5 / T_c, substeps=1, s_guess=guess)
    l1 = _log_eigs(lin1)
    l2 = _log_eigs(lin2)
    out = []
    for lam in l1:
        # the matching eigenvalue at 2*T_c
        j = int(np.argmin(np.abs(l2 - lam))) if l2.size else -1
        out.append(2 * lam - l2[j] if j >= 0 and abs(l2[j] - lam) < 0.2 * abs(lam) + 1.0 else lam)
    out = np.array(out)
    return out[np.lexsort((out.real, np.abs(out.imag)))]


def _log_eigs(lin: Linearisation) -> np.ndarray:
    mu = lin.eigenvalues
    mu = mu[np.abs(mu) > DEADBEAT]
    return np.log(mu.astype(complex)) / lin.T


def modes(lams: np.ndarray) -> list[tuple[float, float, complex]]:
    """(natural frequency wn rad/s, damping zeta, lambda) of each eigenvalue, one per conjugate pair."""
    out = []
    for lam in lams:
        if lam.imag < -1e-9:
            continue
        wn = abs(lam)
        out.append((float(wn), float(-lam.real / wn) if wn > 0 else 1.0, complex(lam)))
    return out


__all__ = ["AnalysisError", "TickMap", "Linearisation", "linearise", "continuous_eigenvalues", "modes",
           "linearisable", "LINEARISATION_OVERRIDES", "T_CONTINUOUS"]
