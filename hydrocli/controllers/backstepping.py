"""Lyapunov/backstepping pressure and force tracking, plain and adaptive (MODEL.md §5).

``backstepping`` (thesis eq. 3.56, 3.58, 3.60), with g3' = sqrt(max(Ps - sgn(x4)*x3, g_min)),
e3 = x3 - x3d, e4 = x4 - x4d::

    x4d = (alpha*x2 + beta*x3 + x3d' - k3*e3) / (gamma*g3')
    u   = (tau/K) * (x4/tau + x4d' - k4*e4 - (rho3/rho4)*gamma*g3'*e3)

so that V1 = rho3/2*e3^2 + rho4/2*e4^2 (the thesis's normalisation, Fig. 4.5) decreases at
-(rho3*k3*e3^2 + rho4*k4*e4^2) on the reduced model in continuous time (MODEL.md §5 writes
V1 without the halves but keeps this rate; in the 1 kHz sampled loop, with x4d' estimated and
u clipped, it holds only approximately).  x4d' is the LPD of x4d (the C code's ``dx4des``, its own corner
``x4d_cutoff``) with a magnitude limit.

``adaptive_backstepping`` (eq. 5.29, 5.33, 5.35): gamma -> gamma_hat in both laws and,
with f3 = -alpha*x2 - beta*x3,

    gamma_hat' = (rho3/rho_gamma) * e3 * ((-f3 + x3d' - k3*e3)/gamma_hat + g3'*e4)

Euler-integrated once per tick and projected onto [gamma_min, gamma_max] (optionally held
while |x4d| is beyond the spool stroke, ``freeze_beyond_stroke``).  With
``directional: true`` two estimates are kept, for x4 >= 0 and x4 < 0, each adapted only
while its direction is active (thesis §6.2).

Desired pressure: pressure tracking x3d = P_ref + Ff_hat/A; force tracking
x3d = (F_ref + Ff_hat)/A, with the C code's friction feed-forward (``nlalgorithm``)
Ff_hat = 199*sgn(v) - 1144*v for |v| <= 0.1 m/s, else 131*sgn(v) N, and the force
estimated as k*x1 + m*a_hat, as on the rig.  x3d' is r' plus the feed-forward's own
derivative (dFf_hat/dv)*a_hat/A, as the C code's ``dx3des`` (MODEL.md §5 leaves it out).

An optional supervisor (C code ``main``) first regulates the position to a target,
u = gain*(target - x1) clipped, until the target is reached or a time limit passes,
then switches to tracking with a bumpless start (x4d's differentiator and gamma_hat
initialised at the switch; the estimators run throughout).
"""

from __future__ import annotations

import math
from typing import Literal, Union

import numpy as np
from numba import njit
from pydantic import Field, model_validator

from hydrocli.controllers.base import Controller, register
from hydrocli.estimators import lpd_coefficients, observe_step
from hydrocli.schema import PressureFilterConfig, Strict, VelocityConfig

# ---------------------------------------------------------------- config


class BacksteppingGains(Strict):
    k3: float = Field(500.0, gt=0, description="pressure error gain [1/s]")
    k4: float = Field(1000.0, gt=0, description="valve error gain [1/s]")
    rho3_over_rho4: float = Field(4e-23, ge=0, description="Lyapunov weight ratio [m^2/Pa^2] (MODEL.md §5)")


class ControllerModel(Strict):
    """The controller's own plant model (defaults: the thesis's quoted values, MODEL.md §2.4).

    These are separate from the plant's parameters, so model mismatch is a config choice;
    ``controller.model: exact`` copies the plant's own values instead.
    """

    alpha: float = Field(1.513e10, gt=0, description="A/Ch [N/m^3] (thesis value; plant 1.634e10)")
    beta: float = Field(1.0, ge=0, description="Ctp/Ch [1/s] (thesis value; plant 100)")
    gamma: float = Field(2.2764e10, gt=0, description="Cv/Ch, x4 in m (plant value)")
    tau: float = Field(1.0 / 573.0, gt=0, description="valve time constant [s]")
    K: float = Field(1.27e-5, gt=0, description="valve gain [m/V]")
    Ps: float = Field(1.0342e7, gt=0, description="supply pressure [Pa]")
    A: float = Field(3.2673e-4, gt=0, description="piston area [m^2]")
    k: float = Field(16010.0, ge=0, description="spring rate for the force estimate [N/m]")
    m: float = Field(24.0, gt=0, description="mass for the force estimate [kg]")
    x4_max: float = Field(1.27e-4, gt=0, description="spool stroke [m] (for adaptation.freeze_beyond_stroke)")


class FrictionFeedforward(Strict):
    """C code ``nlalgorithm``: Ff_hat = offset*sgn(v) + slope*v for |v| <= v_max, else high*sgn(v)."""

    enabled: bool = True
    offset: float = Field(199.0, description="N (C code fric_offset 0.61e6 Pa * A)")
    slope: float = Field(-1144.0, description="N s/m (C code -fric_slope 3.5e6 Pa s/m * A)")
    high: float = Field(131.0, description="N beyond v_max (C code 0.4e6 Pa * A)")
    v_max: float = Field(0.1, gt=0, description="m/s")


class Supervisor(Strict):
    """C code pre-phase: position regulation until the target is reached or ``timeout`` passes."""

    enabled: bool = False
    target: float = Field(0.0, description="position target [m]")
    timeout: float = Field(2.0, gt=0, description="s")
    gain: float = Field(64.0, gt=0, description="u = gain*(target - x1) [V/m]")
    limit: float = Field(4.95, gt=0, description="regulator output clip [V]")


class Adaptation(Strict):
    rho_gamma_over_rho3: float = Field(6.4e-7, gt=0, description="adaptation weight (SI, MODEL.md §5)")
    gamma0: float = Field(0.5, gt=0, description="gamma_hat(0) as a multiple of the controller model's gamma")
    gamma_min: float = Field(0.05, gt=0, description="projection lower bound, multiple of gamma")
    gamma_max: float = Field(20.0, gt=0, description="projection upper bound, multiple of gamma")
    directional: bool = Field(False, description="two estimates, for x4 >= 0 and x4 < 0 (thesis §6.2)")
    freeze_beyond_stroke: bool = Field(
        False, description="hold gamma_hat while |x4d| exceeds the spool stroke (conditional integration; "
        "not in the thesis: without it a saturated transient drives gamma_hat to its bound)")

    @model_validator(mode="after")
    def _bounds(self):
        if not self.gamma_min <= self.gamma0 <= self.gamma_max:
            raise ValueError(f"gamma0 ({self.gamma0:g}) must lie in [gamma_min, gamma_max] = "
                             f"[{self.gamma_min:g}, {self.gamma_max:g}]")
        return self


class BacksteppingConfig(Strict):
    type: Literal["backstepping"]
    gains: BacksteppingGains = Field(default_factory=BacksteppingGains)
    model: Union[Literal["exact"], ControllerModel] = Field(default_factory=ControllerModel)
    velocity: VelocityConfig = Field(default_factory=VelocityConfig)
    pressure_filter: PressureFilterConfig = Field(default_factory=PressureFilterConfig)
    friction_feedforward: FrictionFeedforward = Field(default_factory=FrictionFeedforward)
    supervisor: Supervisor = Field(default_factory=Supervisor)
    g3_floor: float = Field(1e5, gt=0, description="floor g_min on Ps - sgn(x4)*x3 inside g3' [Pa]")
    x4d_rate_limit: float = Field(0.05, gt=0, description="|x4d'| limit [m/s]")
    x4d_cutoff: float = Field(70.0, gt=0, description="corner of the LPD that gives x4d' [rad/s] (C code: 70)")


class AdaptiveBacksteppingConfig(BacksteppingConfig):
    type: Literal["adaptive_backstepping"]  # type: ignore[assignment]
    adaptation: Adaptation = Field(default_factory=Adaptation)


def controller_model(cfg, plant) -> ControllerModel:
    """The model the controller believes: its own section, or the plant's values for ``exact``."""
    if cfg.model == "exact":
        return ControllerModel(alpha=plant.alpha, beta=plant.beta, gamma=plant.gamma, tau=plant.tau,
                               K=plant.K, Ps=plant.Ps, A=plant.A, k=plant.k, m=plant.m, x4_max=plant.xv_max)
    return cfg.model


# ---------------------------------------------------------------- kernel

# parameter vector
(_ALPHA, _BETA, _GAMMA, _TAU, _KV, _PS, _A, _KS, _M, _K3, _K4, _R34, _GMIN, _DPOLE, _DGAIN, _DMAX,
 _FF, _FFO, _FFS, _FFH, _FFV, _FORCE, _ADAPT, _RG, _GLO, _GHI, _DIR, _T, _G0, _FREEZE, _X4MAX) = range(31)
N_PARAMS = 31
# state vector
_S_INIT, _S_XPREV, _S_YPREV, _S_GUP, _S_GLOW, _S_PHASE, _S_SIDE = range(7)
N_STATE = 7  # the last two are the supervisor's: phase (0 pre-phase, 1 tracking), start side
# logged columns (after the observer's)
LAW_SIGNALS = (
    ("phase", "1", "0: supervisor position regulation, 1: tracking"),
    ("pressure_desired", "Pa", "x3d: desired load pressure"),
    ("pressure_desired_rate", "Pa/s", "x3d'"),
    ("valve_desired", "m", "x4d: desired spool position (eq. 3.56)"),
    ("valve_desired_rate", "m/s", "x4d': LPD of x4d, magnitude-limited"),
    ("e3", "Pa", "x3 - x3d"),
    ("e4", "m", "x4 - x4d"),
    ("lyapunov", "m^2", "V1/rho4 = (rho3/rho4)*e3^2/2 + e4^2/2"),
    ("lyapunov_e3_term", "m^2", "(rho3/rho4)*e3^2/2 (thesis Fig. 4.5: rho3/2*e3^2, over rho4)"),
    ("lyapunov_e4_term", "m^2", "e4^2/2 (thesis Fig. 4.5: rho4/2*e4^2, over rho4)"),
    ("u_term_x4_tau", "V", "(tau/K)*x4/tau (thesis Fig. 4.6)"),
    ("u_term_x4d_dot", "V", "(tau/K)*x4d'"),
    ("u_term_k4e4", "V", "-(tau/K)*k4*e4"),
    ("u_term_cross", "V", "-(tau/K)*(rho3/rho4)*gamma*g3'*e3"),
    ("g3_prime", "Pa^0.5", "sqrt(max(Ps - sgn(x4)*x3, g_min))"),
    ("friction_estimate", "N", "Ff_hat: friction feed-forward"),
    ("force_estimate", "N", "k*x1 + m*a_hat"),
    ("gamma_hat", "Pa^0.5/(m s)", "flow gain used by the laws (the active estimate)"),
)
DIRECTIONAL_SIGNALS = (
    ("gamma_hat_upper", "Pa^0.5/(m s)", "estimate for x4 >= 0"),
    ("gamma_hat_lower", "Pa^0.5/(m s)", "estimate for x4 < 0"),
)
N_LAW = len(LAW_SIGNALS)


@njit(cache=True)
def _sgn(v):
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@njit(cache=True)
def friction_feedforward(v, offset, slope, high, v_max):
    """Ff_hat(v) [N] and dFf_hat/dv [N s/m] (C code nlalgorithm)."""
    if abs(v) <= v_max:
        return offset * _sgn(v) + slope * v, slope
    return high * _sgn(v), 0.0


@njit(cache=True)
def tracking_step(cp, cs, z, r, r_dot, log, k, c0):
    """One tick of (adaptive) backstepping; returns u [V], writes log[k, c0:c0+N_LAW(+2)].

    z = [x1, x2_hat, x3_hat, x4, a_hat]; r, r_dot: pressure [Pa] or force [N] reference.
    """
    x1 = z[0]
    x2 = z[1]
    x3 = z[2]
    x4 = z[3]
    a = z[4]
    A = cp[_A]
    # desired pressure, with friction feed-forward
    ff = 0.0
    dff = 0.0
    if cp[_FF] > 0.5:
        ff, slope = friction_feedforward(x2, cp[_FFO], cp[_FFS], cp[_FFH], cp[_FFV])
        dff = slope * a
    if cp[_FORCE] > 0.5:
        x3d = (r + ff) / A
        dx3d = (r_dot + dff) / A
    else:
        x3d = r + ff / A
        dx3d = r_dot + dff / A
    # flow gain: fixed, or the active adaptive estimate
    up = x4 >= 0.0
    if cp[_ADAPT] > 0.5:
        if cs[_S_INIT] < 0.5:
            cs[_S_GUP] = cp[_G0]
            cs[_S_GLOW] = cp[_G0]
        if cp[_DIR] > 0.5 and not up:
            g = cs[_S_GLOW]
        else:
            g = cs[_S_GUP]
    else:
        g = cp[_GAMMA]
    s4 = _sgn(x4)
    g3p = math.sqrt(max(cp[_PS] - s4 * x3, cp[_GMIN]))
    e3 = x3 - x3d
    num = cp[_ALPHA] * x2 + cp[_BETA] * x3 + dx3d - cp[_K3] * e3  # = -f3 + x3d' - k3*e3
    x4d = num / (g * g3p)
    # x4d': LPD with bumpless start at the first tracking tick
    if cs[_S_INIT] < 0.5:
        cs[_S_XPREV] = x4d
        cs[_S_YPREV] = 0.0
        cs[_S_INIT] = 1.0
    dx4d = cp[_DPOLE] * cs[_S_YPREV] + cp[_DGAIN] * (x4d - cs[_S_XPREV])
    cs[_S_XPREV] = x4d
    cs[_S_YPREV] = dx4d
    lim = cp[_DMAX]
    if dx4d > lim:
        dx4d = lim
    elif dx4d < -lim:
        dx4d = -lim
    e4 = x4 - x4d
    tk = cp[_TAU] / cp[_KV]
    t_x4 = tk * x4 / cp[_TAU]
    t_dx4d = tk * dx4d
    t_k4 = -tk * cp[_K4] * e4
    t_cross = -tk * cp[_R34] * g * g3p * e3
    u = t_x4 + t_dx4d + t_k4 + t_cross
    # adaptation (eq. 5.35), Euler per tick, projected; only the active direction adapts.
    # The log shows the estimates used at t_k, i.e. before this update.
    g_up = cs[_S_GUP]
    g_low = cs[_S_GLOW]
    if cp[_ADAPT] > 0.5 and not (cp[_FREEZE] > 0.5 and abs(x4d) > cp[_X4MAX]):
        rate = (e3 / cp[_RG]) * (num / g + g3p * e4)
        gn = g + cp[_T] * rate
        if gn < cp[_GLO]:
            gn = cp[_GLO]
        elif gn > cp[_GHI]:
            gn = cp[_GHI]
        if cp[_DIR] > 0.5 and not up:
            cs[_S_GLOW] = gn
        else:
            cs[_S_GUP] = gn
    if 0 <= k < log.shape[0]:
        row = log[k]
        row[c0 + 0] = 1.0
        row[c0 + 1] = x3d
        row[c0 + 2] = dx3d
        row[c0 + 3] = x4d
        row[c0 + 4] = dx4d
        row[c0 + 5] = e3
        row[c0 + 6] = e4
        v3 = 0.5 * cp[_R34] * e3 * e3
        v4 = 0.5 * e4 * e4
        row[c0 + 7] = v3 + v4
        row[c0 + 8] = v3
        row[c0 + 9] = v4
        row[c0 + 10] = t_x4
        row[c0 + 11] = t_dx4d
        row[c0 + 12] = t_k4
        row[c0 + 13] = t_cross
        row[c0 + 14] = g3p
        row[c0 + 15] = ff
        row[c0 + 16] = cp[_KS] * x1 + cp[_M] * a
        row[c0 + 17] = g
        if cp[_DIR] > 0.5 and log.shape[1] >= c0 + 20:
            row[c0 + 18] = g_up
            row[c0 + 19] = g_low
    return u


@njit(cache=True)
def tracking_tick(op, ost, y, z, cp, cs, r, r_dot, log, k, c0):
    """Observer then law in one compiled call (the engine's hot path for tracking)."""
    observe_step(op, ost, y, z, log, k)
    return tracking_step(cp, cs, z, r, r_dot, log, k, c0)


# ---------------------------------------------------------------- controllers


class _Tracking(Controller):
    quantities = ("pressure", "force")

    def __init__(self, cfg, plant, T, quantity=None):
        self.model = self._model(cfg, plant)
        super().__init__(cfg, plant, T, quantity)
        m = self.model
        cp = np.zeros(N_PARAMS)
        cp[_ALPHA], cp[_BETA], cp[_GAMMA] = m.alpha, m.beta, m.gamma
        cp[_TAU], cp[_KV], cp[_PS], cp[_A], cp[_KS], cp[_M] = m.tau, m.K, m.Ps, m.A, m.k, m.m
        g = cfg.gains
        cp[_K3], cp[_K4], cp[_R34] = g.k3, g.k4, g.rho3_over_rho4
        cp[_GMIN] = cfg.g3_floor
        cp[_DPOLE], cp[_DGAIN] = lpd_coefficients(cfg.x4d_cutoff, T)
        cp[_DMAX] = cfg.x4d_rate_limit
        ff = cfg.friction_feedforward
        cp[_FF], cp[_FFO], cp[_FFS], cp[_FFH], cp[_FFV] = float(ff.enabled), ff.offset, ff.slope, ff.high, ff.v_max
        cp[_T] = T
        ad = getattr(cfg, "adaptation", None)
        if ad is not None:
            cp[_ADAPT] = 1.0
            cp[_RG] = ad.rho_gamma_over_rho3
            cp[_G0], cp[_GLO], cp[_GHI] = ad.gamma0 * m.gamma, ad.gamma_min * m.gamma, ad.gamma_max * m.gamma
            cp[_DIR] = float(ad.directional)
            cp[_FREEZE] = float(ad.freeze_beyond_stroke)
        cp[_X4MAX] = m.x4_max
        cp[_FORCE] = 1.0 if self.quantity == "force" else 0.0
        self.params = cp
        self.state = np.zeros(N_STATE)
        sv = cfg.supervisor
        self._sup = sv if sv.enabled else None
        self.state[_S_PHASE] = 0.0 if sv.enabled else 1.0

    @staticmethod
    def _model(cfg, plant) -> ControllerModel:
        return controller_model(cfg, plant)

    def law_signal_specs(self):
        ad = getattr(self.cfg, "adaptation", None)
        return LAW_SIGNALS + (DIRECTIONAL_SIGNALS if ad is not None and ad.directional else ())

    def init(self, y):
        super().init(y)
        self.state[:] = 0.0
        self.state[_S_PHASE] = 1.0
        if self._sup is not None:
            self.state[_S_PHASE] = 0.0
            self.state[_S_SIDE] = math.copysign(1.0, self._sup.target - y[0])

    def step(self, k, y, r, r_dot):
        if self.state[_S_PHASE] == 1.0:  # tracking: one compiled call
            row = k % self.log.shape[0]
            self._last = row
            ob = self.observer
            return tracking_tick(ob.params, ob.state, y, ob.z, self.params, self.state, r, r_dot, self.log, row,
                                 self._n_obs)
        return super().step(k, y, r, r_dot)

    def _law(self, k, z, r, r_dot, log, row):
        c0 = self._n_obs
        if self.state[_S_PHASE] == 0.0:
            sv = self._sup
            err = sv.target - z[0]
            if k * self.T >= sv.timeout or err * self.state[_S_SIDE] <= 0.0:
                self.state[_S_PHASE] = 1.0  # switch: tracking starts from this sample (bumpless, see kernel)
            else:
                u = min(max(sv.gain * err, -sv.limit), sv.limit)
                log[row, c0] = 0.0
                return u
        return tracking_step(self.params, self.state, z, r, r_dot, log, row, c0)


@register
class Backstepping(_Tracking):
    """Backstepping pressure/force tracking (thesis eq. 3.56, 3.58, 3.60)."""

    name = "backstepping"
    Config = BacksteppingConfig


@register
class AdaptiveBackstepping(_Tracking):
    """Backstepping with the flow gain gamma adapted on line (thesis eq. 5.29, 5.33, 5.35; §6.2)."""

    name = "adaptive_backstepping"
    Config = AdaptiveBacksteppingConfig
