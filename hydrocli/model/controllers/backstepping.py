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
from pydantic import Field, model_validator

from hydrocli.core.jit import njit
from hydrocli.model.controllers.base import Controller, register
from hydrocli.model.estimators import lpd_coefficients, observe_step
from hydrocli.model.controllers import law
from hydrocli.model.controllers.continuous import ContinuousLaw
from hydrocli.model.controllers.law import (  # noqa: F401 (the laws' layouts and kernels, named here too)
    BF, BS, CS, DIRECTIONAL_SIGNALS, LAW, LAW_SIGNALS, N_LAW,
    N_PARAMS, N_STATE, PHASE, SV, SampledArgs, _clip, _sgn, desired_pressure,
    friction_feedforward, gamma_rate, law_front, log_law, sampled_tick, supervised_law,
    tracking_step, valve_command, valve_desired)
from hydrocli.model.layout import layout, pack, pack_flags
from hydrocli.core.schema import PressureFilterConfig, Strict, VelocityConfig
from hydrocli.core.kernels import Kernel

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
    x_s: float = Field(0.0, description="spring free position for the force estimate [m]")
    m: float = Field(24.0, gt=0, description="mass for the force estimate [kg]")
    x4_max: float = Field(1.27e-4, gt=0, description="spool stroke [m] (for adaptation.freeze_beyond_stroke)")


class FrictionFeedforward(Strict):
    """C code ``nlalgorithm``: Ff_hat = offset*sgn(v) + slope*v for |v| <= v_max, else high*sgn(v)."""

    enabled: Union[bool, None] = Field(
        None, description="default (null): on, except with force_feedback: estimate, where it is not used")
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
    rho_gamma_over_rho3: float = Field(6.4e-7, gt=0, description="adaptation weight rho_gamma/rho3 [Pa m^2 s^2] "
                                       "(SI, MODEL.md §5: rho_gamma*(gamma_hat - gamma)^2 and rho3*e3^2 are terms of "
                                       "one Lyapunov function, gamma in Pa^0.5/(m s))")
    gamma0: float = Field(0.5, gt=0, description="gamma_hat(0) [x gamma]: a multiple of the controller model's gamma")
    gamma_min: float = Field(0.05, gt=0, description="projection lower bound [x gamma]")
    gamma_max: float = Field(20.0, gt=0, description="projection upper bound [x gamma]")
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
    timing: Literal["sampled", "continuous"] = Field(
        "sampled", description="sampled: the law once per tick, u held (the rig, MODEL.md §3); continuous: the "
        "law at every RK4 stage with its filters and gamma_hat integrated with the plant (the thesis's "
        "SIMULINK figures, MODEL.md §5 'Controller timing'; sim backend only, sensors off)")
    force_feedback: Literal["estimate", "pressure"] = Field(
        "estimate", description="force tracking only: estimate tracks F_est/A with F_est = k*(x1 - x_s) + m*a_hat "
        "(thesis ch. 6, Fig. 6.1), no friction feed-forward; pressure tracks PL towards (F_ref + Ff_hat)/A")


class AdaptiveBacksteppingConfig(BacksteppingConfig):
    type: Literal["adaptive_backstepping"]  # type: ignore[assignment]
    adaptation: Adaptation = Field(default_factory=Adaptation)


def controller_model(cfg, plant) -> ControllerModel:
    """The model the controller believes: its own section, or the plant's values for ``exact``."""
    if cfg.model == "exact":
        return ControllerModel(alpha=plant.alpha, beta=plant.beta, gamma=plant.gamma, tau=plant.tau,
                               K=plant.K, Ps=plant.Ps, A=plant.A, k=plant.k, x_s=plant.x_s, m=plant.m,
                               x4_max=plant.xv_max)
    return cfg.model


# ---------------------------------------------------------------- kernel


class _Tracking(Controller):
    quantities = ("pressure", "force")
    params_layout, flags_layout, state_layout = BS, BF, CS

    def __init__(self, cfg, plant, T, quantity=None):
        self.model = self._model(cfg, plant)
        super().__init__(cfg, plant, T, quantity)
        m = self.model
        force = self.quantity == "force"
        estimate = force and cfg.force_feedback == "estimate"
        self._check(cfg, estimate)
        ff = cfg.friction_feedforward
        ad = getattr(cfg, "adaptation", None)
        g = cfg.gains
        d_pole, d_gain = lpd_coefficients(cfg.x4d_cutoff, T)
        vals = dict(alpha=m.alpha, beta=m.beta, gamma=m.gamma, tau=m.tau, K=m.K, Ps=m.Ps, A=m.A, k=m.k, m=m.m,
                    x_s=m.x_s, k3=g.k3, k4=g.k4, r34=g.rho3_over_rho4, g_min=cfg.g3_floor, d_pole=d_pole,
                    d_gain=d_gain, d_max=cfg.x4d_rate_limit, d_cut=cfg.x4d_cutoff,
                    ff_offset=ff.offset, ff_slope=ff.slope, ff_high=ff.high, ff_vmax=ff.v_max, T=T, x4_max=m.x4_max,
                    rho_g=ad.rho_gamma_over_rho3 if ad else 1.0, g0=ad.gamma0 * m.gamma if ad else m.gamma,
                    g_lo=ad.gamma_min * m.gamma if ad else m.gamma, g_hi=ad.gamma_max * m.gamma if ad else m.gamma)
        vals.update(inv_A=1.0 / m.A, inv_K=1.0 / m.K, tau_over_K=m.tau / m.K, inv_rho_g=1.0 / vals["rho_g"])
        self.params = pack(BS, vals)
        self.flags = pack_flags(BF, dict(
            force=force, estimate=estimate, ff=bool(not estimate if ff.enabled is None else ff.enabled),
            adapt=ad is not None, directional=bool(ad and ad.directional),
            freeze=bool(ad and ad.freeze_beyond_stroke)))
        self.state = np.zeros(N_STATE)
        sv = cfg.supervisor
        self._sup = sv if sv.enabled else None
        self.sv = pack(SV, dict(target=sv.target, timeout=sv.timeout, gain=sv.gain, limit=sv.limit))
        self.state[CS.phase] = PHASE.PRE if sv.enabled else PHASE.START
        self._continuous = None
        if cfg.timing == "continuous":
            self._continuous = ContinuousLaw(self, cfg, T)

    @staticmethod
    def _check(cfg, estimate: bool) -> None:
        """Options that would silently do nothing are refused (one line, ConfigError upstream)."""
        if estimate and cfg.friction_feedforward.enabled:
            raise ValueError("friction_feedforward: not used with force_feedback: estimate (F_est is the force "
                             "after friction); set friction_feedforward.enabled: false or force_feedback: pressure")
        if cfg.timing == "continuous":
            if cfg.supervisor.enabled:
                raise ValueError("supervisor: the pre-phase is a sampled-loop (rig) feature; "
                                 "use timing: sampled or supervisor.enabled: false")
            if cfg.velocity.estimator == "observer":
                raise ValueError("velocity.estimator: observer is a sampled-loop estimator "
                                 "(allowed with timing: continuous: lpd, true)")
            if cfg.velocity.estimator == "lpd" and cfg.velocity.median:
                raise ValueError("velocity.median: the 3-tap median is a sampled filter; "
                                 "set velocity.median: false with timing: continuous")

    @staticmethod
    def _model(cfg, plant) -> ControllerModel:
        return controller_model(cfg, plant)

    def _observer_model(self):
        m = self.model
        return (m.m, m.k, m.A, m.x_s)

    def law_signal_specs(self):
        ad = getattr(self.cfg, "adaptation", None)
        return LAW_SIGNALS + (DIRECTIONAL_SIGNALS if ad is not None and ad.directional else ())

    def init(self, y):
        super().init(y)
        self.state[:] = 0.0
        self.state[CS.phase] = PHASE.START
        if self._sup is not None:
            self.state[CS.phase] = PHASE.PRE
            self.state[CS.side] = math.copysign(1.0, self._sup.target - y[0])
        if self._continuous is not None:
            self._continuous.init(y)

    def closed_loop(self, reference, n_ticks: int, substeps: int, command_limit: float):
        """The continuous-time closed loop the sim backend integrates (timing: continuous), else None."""
        if self._continuous is None:
            return None
        return self._continuous.closed_loop(reference, n_ticks, substeps, command_limit)

    def step(self, k, y, r, r_dot):
        row = k % self.log.shape[0]
        self._last = row
        if self._continuous is not None:  # timing: continuous
            return self._continuous.step(k, y, r, r_dot, self.log, self._n_obs)
        # observer and law: one compiled call, the compiled tick's own kernel
        return sampled_tick(k, y, r, r_dot, self._sampled_args())

    def _sampled_args(self) -> SampledArgs:
        """``sampled_tick``'s arguments (made again when ``begin`` gave a new log block)."""
        a = getattr(self, "_sargs", None)
        if a is None or a.log is not self.log:
            a = self._sargs = SampledArgs(**self._observer_args(), cp=self.params, bf=self.flags, cs=self.state,
                                          sv=self.sv, log=self.log, c0=self._n_obs)
        return a

    def _law(self, k, z, r, r_dot, log, row):
        return supervised_law(self.params, self.flags, self.state, self.sv, k, z, r, r_dot, log, row, self._n_obs)

    def _tick_kernel(self):
        if self._continuous is not None:
            return self._continuous.tick_kernel(self._n_obs)
        return Kernel(law.__name__, "sampled_tick", lambda k0: self._sampled_args())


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
