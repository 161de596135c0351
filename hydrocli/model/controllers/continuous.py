"""Continuous controller timing (MODEL.md §5 "Controller timing"): the thesis's SIMULINK set-up.

The backstepping law (hydrocli.model.controllers.backstepping: ``law_front`` (x3d, e3, x4d),
``valve_command`` (u) and ``gamma_rate``, the same functions the sampled loop calls) is evaluated at every RK4 stage from that stage's state, and the controller's
filters are continuous states integrated together with the plant:

    LPD of x1 (velocity)        xi_v' = a*(x1 - xi_v),        x2_hat = a*(x1 - xi_v)
    LPD of x2_hat (a_hat)       xi_a' = a*(x2_hat - xi_a),    a_hat  = a*(x2_hat - xi_a)
    pressure low-pass           xf' = Af*xf + Bf*PL,          x3_hat = Cf*xf + Df*PL
                                (analog Butterworth of order 3 at the configured corner)
    x4d' differentiator         eta' = c*(x4d - eta),         x4d'   = clip(c*(x4d - eta))
    gamma_hat (eq. 5.35)        gamma_hat' = (rho3/rho_gamma)*e3*(num/gamma_hat + g3'*e4),
                                projected onto [gamma_min, gamma_max]

The augmented state [plant (6), controller (8)] goes through classical RK4 in the
backend's N substeps of h = T/N per tick; the command at each stage is clipped to
the command limit, then passes the plant's input stage (rate limiter, amplifier
saturation).  Sensors, quantisation and the ZOH do not apply.  At t_k the controller's
``step`` evaluates the same law on the current augmented state, for the logged command
and internals.

The rate limiter in continuous time.  MODEL.md §2.2 defines it per substep under a
held command, ``u_rl += clip(u - u_rl, -R*h, +R*h)``, and §3 holds u over the substep:
under sampled timing the substep's input is that limited value, held.  Here u changes
from stage to stage, so the limiter is taken as what it models, the continuous element
|du_rl/dt| <= R with u_rl = u wherever the command moves slower than R.  RK4 stage i
sits at the offset c_i*h (c = 0, 1/2, 1/2, 1) into the substep, and its input is the
§2.2 rule applied over that offset from the limiter's state u_rl0 at the substep's start,
towards the stage's own command u_i:

    u_rl(t0 + c_i*h) = u_rl0 + clip(u_i - u_rl0, -R*c_i*h, +R*c_i*h)

which is the limiter's exact response over [t0, t0 + c_i*h] to the command held at u_i
(stage 1 applies u_rl0 itself).  The state after the substep is the §2.2 rule over h
towards the command at the substep's end state (the law evaluated there, after the plant's
constraints; the next substep's first stage reuses that evaluation, so a tick costs one
evaluation more than 4*N).  While the limiter is not rate-bound every stage applies its own
command (u_rl = u, the first stage included), and while it is bound the input
ramps at R through the substep instead of jumping to the substep's end value at its first
stage, half a substep early on average.  Integrating u_rl as a state with
du_rl/dt = clip((u - u_rl)/eps, -R, R) instead would add a lag eps (u_rl trails the command
by eps*du/dt) and a stiff mode (RK4 needs h < 2.8*eps, and eps << 1 ms for the lag to stay
small), so the substep would be set by eps rather than by the loop.  tests/test_limiter_reference.py
checks the staged limiter against that formulation integrated at 1 us, extrapolated to eps -> 0.
"""

from __future__ import annotations

import math
import sys
from typing import NamedTuple

import numpy as np

from hydrocli.core.jit import njit
from hydrocli.core.kernels import Kernel, generic, variant
from hydrocli.model.controllers.law import BF, BS, LAW, N_LAW, _clip, gamma_rate, law_front, log_law, valve_command
from hydrocli.model.layout import layout, pack, pack_flags
from hydrocli.model.plants import N_STATE, integrator

#: what the closed loop's kernels are generic over (hydrocli.core.kernels.variant binds it per plant)
GENERIC = ("plant",)
#: the plant module of a variant (None here: ``ClosedLoop.bind`` takes the plant's variant)
plant = None

#: the controller's continuous states
CT = layout("ContinuousState", ("xi_v", "xi_a", "xf0", "xf1", "xf2", "eta", "g_up", "g_low"))
N_CT = len(CT)
#: parameters of the continuous filters
CC = layout("ContinuousParams", ("a", "Af00", "Af01", "Af02", "Af10", "Af11", "Af12",
                                 "Af20", "Af21", "Af22", "Bf0", "Bf1", "Bf2", "Cf0", "Cf1", "Cf2", "Df"))
#: the continuous filters' option flags (int64): the true velocity instead of the LPD's, the
#: pressure low-pass
CF = layout("ContinuousFlags", ("true_v", "pfilt"))


def butter_state_space(cutoff_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(Af, Bf, Cf, Df) of the analog 3rd-order Butterworth low-pass at cutoff_hz [Hz] (scipy)."""
    from scipy.signal import butter, tf2ss

    b, a = butter(3, 2.0 * math.pi * cutoff_hz, analog=True)
    Af, Bf, Cf, Df = tf2ss(b, a)
    return Af, Bf[:, 0], Cf[0], float(Df[0, 0])


@njit(cache=True, error_model="numpy", inline="always")
def law_continuous(cp, bf, cc, cf, xc, x1, x2_true, PL, x4, r, r_dot, dxc):
    """The law at one instant from the plant's (x1, x2, PL, x4) and the controller states xc.

    Writes the states' derivatives into dxc; returns u [V] first, then the internals
    (x2_hat, x3_hat, a_hat, x3d, x3d', x4d, x4d', e3, e4, four terms of u, g3', Ff_hat, gamma_hat).
    """
    a_c = cc[CC.a]
    lpd_v = a_c * (x1 - xc[CT.xi_v])
    dxc[CT.xi_v] = lpd_v
    v = x2_true if cf[CF.true_v] else lpd_v
    acc = a_c * (v - xc[CT.xi_a])
    dxc[CT.xi_a] = acc
    if cf[CF.pfilt]:
        f0, f1, f2 = xc[CT.xf0], xc[CT.xf1], xc[CT.xf2]
        p = cc[CC.Df] * PL + cc[CC.Cf0] * f0 + cc[CC.Cf1] * f1 + cc[CC.Cf2] * f2
        dxc[CT.xf0] = cc[CC.Af00] * f0 + cc[CC.Af01] * f1 + cc[CC.Af02] * f2 + cc[CC.Bf0] * PL
        dxc[CT.xf1] = cc[CC.Af10] * f0 + cc[CC.Af11] * f1 + cc[CC.Af12] * f2 + cc[CC.Bf1] * PL
        dxc[CT.xf2] = cc[CC.Af20] * f0 + cc[CC.Af21] * f1 + cc[CC.Af22] * f2 + cc[CC.Bf2] * PL
    else:
        p = PL
        dxc[CT.xf0] = 0.0
        dxc[CT.xf1] = 0.0
        dxc[CT.xf2] = 0.0
    up = x4 >= 0.0
    directional = bf[BF.directional] != 0
    if bf[BF.adapt]:
        g = xc[CT.g_low] if directional and not up else xc[CT.g_up]
    else:
        g = cp[BS.gamma]
    x3d, dx3d, ff, e3, x4d, num, g3p = law_front(cp, bf, x1, v, p, x4, acc, r, r_dot, g)
    rate = cp[BS.d_cut] * (x4d - xc[CT.eta])
    dxc[CT.eta] = rate
    dx4d = _clip(rate, cp[BS.d_max])
    u, e4, t_x4, t_dx4d, t_k4, t_cross = valve_command(cp, x4, x4d, dx4d, e3, g, g3p)
    dxc[CT.g_up] = 0.0
    dxc[CT.g_low] = 0.0
    if bf[BF.adapt]:
        gr = gamma_rate(cp, bf, e3, e4, num, g, g3p, x4d)
        if (g <= cp[BS.g_lo] and gr < 0.0) or (g >= cp[BS.g_hi] and gr > 0.0):
            gr = 0.0  # projection
        if directional and not up:
            dxc[CT.g_low] = gr
        else:
            dxc[CT.g_up] = gr
    return u, v, p, acc, x3d, dx3d, x4d, dx4d, e3, e4, t_x4, t_dx4d, t_k4, t_cross, g3p, ff, g


@generic(cache=True, error_model="numpy", inline="always")
def _command(xs, xcs, p, f, cp, bf, cc, cf, r, r_dot, lim, dxc):
    """The law's command [V] at one instant, clipped to the command limit; the controller
    states' derivatives go into dxc."""
    return _clip(law_continuous(cp, bf, cc, cf, xcs, xs[0], xs[1], xs[2], integrator.spool(xs, p, f), r, r_dot,
                                dxc)[0], lim)


@generic(cache=True, error_model="numpy", inline="always")
def _plant_stage(xs, p, f, u, u_rl0, dt, dx):
    """The plant's derivatives at a stage dt [s] into its substep (0, h/2, h/2, h) under the
    command u [V]: the input stage advanced from its state u_rl0 at the substep's start over dt
    towards u."""
    _, ua = integrator.stage_input(u_rl0, u, p, f, dt)
    integrator.rhs(xs, ua, p, f, dx)


@generic(cache=True, error_model="numpy", inline="always")
def _stage(xs, xcs, p, f, cp, bf, cc, cf, r, r_dot, u_rl0, dt, lim, dx, dxc):
    """Derivatives of the augmented state at one RK4 stage dt [s] into its substep; returns the
    stage's command [V]."""
    u = _command(xs, xcs, p, f, cp, bf, cc, cf, r, r_dot, lim, dxc)
    _plant_stage(xs, p, f, u, u_rl0, dt, dx)
    return u


#: the closed loop's fixed settings, packed so the per-tick call stays short
LP = layout("LoopParams", ("T", "N", "lim", "x1_bound", "PL_bound"))


@generic(cache=True, error_model="numpy")
def advance_closed(x, p, f, cp, bf, cc, cf, xc, rtab, rdtab, k, lp, work):
    """Integrate plant x and controller xc in place from t_k to t_k+1 (N RK4 substeps).

    p, f: the plant's parameters and flags; cp, bf, cc, cf: the law's and the filters' parameters
    and flags; rtab/rdtab hold r, r' at t = i*h/2; lp = LP (T, N,
    command limit, divergence bounds).  ``work``: (10, >= 8) scratch.  Returns 0 ok, 1 non-finite state, 2 beyond the
    divergence bounds (as the sampled backend does), 3 tick outside the reference table.
    """
    N = int(lp[LP.N])
    h = lp[LP.T] / N
    lim = lp[LP.lim]
    if 2 * (k + 1) * N >= rtab.shape[0]:
        return 3
    n = x.shape[0]
    m = xc.shape[0]
    K1, K2, K3, K4 = work[0], work[1], work[2], work[3]
    C1, C2, C3, C4 = work[4], work[5], work[6], work[7]
    xs = work[8]
    xcs = work[9]
    u_end = 0.0
    for j in range(N):
        i0 = 2 * (k * N + j)
        u_rl0 = x[5]
        if j == 0:
            _stage(x, xc, p, f, cp, bf, cc, cf, rtab[i0], rdtab[i0], u_rl0, 0.0, lim, K1, C1)
        else:  # the law at this state ran at the end of the last substep (its u_end, C1)
            _plant_stage(x, p, f, u_end, u_rl0, 0.0, K1)
        for i in range(n):
            xs[i] = x[i] + 0.5 * h * K1[i]
        for i in range(m):
            xcs[i] = xc[i] + 0.5 * h * C1[i]
        _stage(xs, xcs, p, f, cp, bf, cc, cf, rtab[i0 + 1], rdtab[i0 + 1], u_rl0, 0.5 * h, lim, K2, C2)
        for i in range(n):
            xs[i] = x[i] + 0.5 * h * K2[i]
        for i in range(m):
            xcs[i] = xc[i] + 0.5 * h * C2[i]
        _stage(xs, xcs, p, f, cp, bf, cc, cf, rtab[i0 + 1], rdtab[i0 + 1], u_rl0, 0.5 * h, lim, K3, C3)
        for i in range(n):
            xs[i] = x[i] + h * K3[i]
        for i in range(m):
            xcs[i] = xc[i] + h * C3[i]
        _stage(xs, xcs, p, f, cp, bf, cc, cf, rtab[i0 + 2], rdtab[i0 + 2], u_rl0, h, lim, K4, C4)
        for i in range(n):
            x[i] += (h / 6.0) * (K1[i] + 2.0 * K2[i] + 2.0 * K3[i] + K4[i])
        for i in range(m):
            xc[i] += (h / 6.0) * (C1[i] + 2.0 * C2[i] + 2.0 * C3[i] + C4[i])
        integrator.constrain(x, p, f)
        xc[CT.g_up] = min(max(xc[CT.g_up], cp[BS.g_lo]), cp[BS.g_hi])
        xc[CT.g_low] = min(max(xc[CT.g_low], cp[BS.g_lo]), cp[BS.g_hi])
        # the input stage's state after the substep: over h towards the command at its end state
        # (the next substep's first stage: that law evaluation, C1 included, is its own)
        u_end = _command(x, xc, p, f, cp, bf, cc, cf, rtab[i0 + 2], rdtab[i0 + 2], lim, C1)
        x[5], _ = integrator.stage_input(u_rl0, u_end, p, f, h)
    for i in range(n):
        if not math.isfinite(x[i]):
            return 1
    for i in range(m):
        if not math.isfinite(xc[i]):
            return 1
    if abs(x[0]) > lp[LP.x1_bound] or abs(x[2]) > lp[LP.PL_bound]:
        return 2
    return 0


@njit(cache=True, error_model="numpy")
def continuous_step(cp, bf, cc, cf, xc, y, r, r_dot, dxc, log, row, c0):
    """The command at t_k from y = [x1, PL, xv, v_true] and the controller states; logs the
    estimates into log[row, 0:3] and the law's internals into log[row, c0:]."""
    (u, v, p, acc, x3d, dx3d, x4d, dx4d, e3, e4, t_x4, t_dx4d, t_k4, t_cross, g3p, ff,
     g) = law_continuous(cp, bf, cc, cf, xc, y[0], y[3], y[1], y[2], r, r_dot, dxc)
    if 0 <= row < log.shape[0]:
        lr = log[row]
        lr[0] = v
        lr[1] = p
        lr[2] = acc
        log_law(lr, c0, cp, y[0], acc, x3d, dx3d, x4d, dx4d, e3, e4, t_x4, t_dx4d, t_k4, t_cross, g3p, ff, g,
                xc[CT.g_up], xc[CT.g_low], bf[BF.directional] != 0 and log.shape[1] >= c0 + N_LAW + 2)
    return u


class StepArgs(NamedTuple):
    """``continuous_tick``'s arrays: the law's parameters cp and flags bf, the filters' cc and cf, the controller
    states xc and their derivatives' scratch dxc, the start phase (``PHASE``), the log block and
    the column c0 where the law's signals start."""

    cp: np.ndarray
    bf: np.ndarray
    cc: np.ndarray
    cf: np.ndarray
    xc: np.ndarray
    dxc: np.ndarray
    phase: np.ndarray
    log: np.ndarray
    c0: int


#: the continuous law's phase (an int64 array of one): START until its first step has started
#: the x4d' differentiator from that step's x4d (the bumpless start), then TRACK
PHASE = layout("ContinuousPhase", ("START", "TRACK"))


@njit(cache=True, error_model="numpy", inline="always")
def continuous_tick(k, y, r, r_dot, a):
    """``ContinuousLaw.step`` in one kernel (the engine's compiled tick): in phase START the
    x4d' differentiator starts from that step's x4d (x4d' = 0); logs row k mod len(log)."""
    cp, bf, cc, cf, xc, dxc, log, c0 = a.cp, a.bf, a.cc, a.cf, a.xc, a.dxc, a.log, a.c0
    row = k % log.shape[0]
    if a.phase[0] == PHASE.START:
        continuous_step(cp, bf, cc, cf, xc, y, r, r_dot, dxc, log, row, c0)
        xc[CT.eta] = log[row, c0 + LAW.valve_desired]
        a.phase[0] = PHASE.TRACK
    return continuous_step(cp, bf, cc, cf, xc, y, r, r_dot, dxc, log, row, c0)


class LoopArgs(NamedTuple):
    """``advance_tick``'s arrays: the plant's state x, parameters p and flags f, the law's cp and bf,
    the filters' cc and cf, the controller states xc, the reference tables, the loop's settings lp (``LP``)
    and the scratch."""

    x: np.ndarray
    p: np.ndarray
    f: np.ndarray
    cp: np.ndarray
    bf: np.ndarray
    cc: np.ndarray
    cf: np.ndarray
    xc: np.ndarray
    rtab: np.ndarray
    rdtab: np.ndarray
    lp: np.ndarray
    work: np.ndarray


@generic(cache=True, error_model="numpy", inline="always")
def advance_tick(k, u, a):
    """The sim backend's advance under continuous timing (u, the command logged at t_k, is
    recomputed at every stage); 0 or the fault code of ``advance_closed``."""
    return advance_closed(a.x, a.p, a.f, a.cp, a.bf, a.cc, a.cf, a.xc, a.rtab, a.rdtab, k, a.lp, a.work)


class ClosedLoop:
    """What the sim backend integrates under continuous timing (``SimBackend.close_loop``)."""

    def __init__(self, cp, bf, cc, cf, xc, rtab, rdtab, command_limit):
        self.cp, self.bf, self.cc, self.cf, self.xc = cp, bf, cc, cf, xc
        self.rtab, self.rdtab = rtab, rdtab
        self.lim = float(command_limit)
        self.work = np.zeros((10, max(N_STATE, N_CT)))
        self._args = None
        self.kernels = None

    def bind(self, plant_module, x: np.ndarray, p: np.ndarray, f: np.ndarray, T: float, N: int, bounds) -> None:
        """The backend's plant: its module, state array (integrated in place), parameters, flags."""
        self.kernels = variant(sys.modules[__name__], plant=plant_module)
        lp = pack(LP, dict(T=T, N=N, lim=self.lim, x1_bound=bounds[0], PL_bound=bounds[1]))
        self._args = LoopArgs(x=x, p=p, f=f, cp=self.cp, bf=self.bf, cc=self.cc, cf=self.cf, xc=self.xc, rtab=self.rtab, rdtab=self.rdtab,
                              lp=lp, work=self.work)

    def tick_kernel(self):
        """``advance`` as a hydrocli.core.kernels.Kernel for the engine's compiled tick."""
        return Kernel(self.kernels.__name__, "advance_tick", lambda k0: self._args)

    def advance(self, k: int) -> int:
        """t_k -> t_k+1; 0 ok, 1 non-finite, 2 beyond the divergence bounds, 3 a tick outside the
        reference table (SimBackend.fault_text)."""
        return self.kernels.advance_tick(k, 0.0, self._args)


class ContinuousLaw:
    """The continuous-timing half of a backstepping controller: its states, filters and step."""

    def __init__(self, ctl, cfg, T: float):
        self.ctl = ctl
        self.T = T
        vel, pf = cfg.velocity, cfg.pressure_filter
        vals = {name: 0.0 for name in CC._fields}
        vals.update(a=vel.cutoff)
        self.cf = pack_flags(CF, dict(true_v=vel.estimator == "true", pfilt=pf.enabled))
        if pf.enabled:
            Af, Bf, Cf, Df = butter_state_space(pf.cutoff)
            for i in range(3):
                for j in range(3):
                    vals[f"Af{i}{j}"] = Af[i, j]
                vals[f"Bf{i}"], vals[f"Cf{i}"] = Bf[i], Cf[i]
            vals["Df"] = Df
            self._filt = (Af, Bf)
        self.cc = pack(CC, vals)
        self.xc = np.zeros(N_CT)
        self._dxc = np.zeros(N_CT)
        self._phase = np.zeros(1, dtype=np.int64)  # PHASE: the bumpless start of the first step

    def init(self, y: np.ndarray) -> None:
        """Bumpless start at the first sample y = [x1, PL, xv, v_true]: the LPDs at rest (or at the
        true velocity), the low-pass in steady state, gamma_hat at gamma_hat(0); the x4d'
        differentiator is started at the first step from that step's x4d."""
        cp, xc = self.ctl.params, self.xc
        xc[:] = 0.0
        xc[CT.xi_v] = y[0]
        xc[CT.xi_a] = y[3] if self.cf[CF.true_v] else 0.0
        if self.cf[CF.pfilt]:
            Af, Bf = self._filt
            xc[CT.xf0:CT.xf2 + 1] = -np.linalg.solve(Af, Bf) * y[1]
        xc[CT.g_up] = xc[CT.g_low] = cp[BS.g0]
        self._phase[0] = PHASE.START

    def step(self, k, y, r, r_dot, log, c0) -> float:
        """The command at t_k from the current augmented state (logged in row k mod len(log));
        the plant's own integration evaluates the same law at every stage."""
        return continuous_tick(k, y, r, r_dot, self._args(log, c0))

    def _args(self, log, c0: int) -> StepArgs:
        return StepArgs(cp=self.ctl.params, bf=self.ctl.flags, cc=self.cc, cf=self.cf, xc=self.xc, dxc=self._dxc, phase=self._phase, log=log, c0=c0)

    def tick_kernel(self, c0: int):
        """``step`` as a hydrocli.core.kernels.Kernel for the engine's compiled tick."""

        return Kernel(__name__, "continuous_tick", lambda k0: self._args(self.ctl.log, c0))

    def closed_loop(self, reference, n_ticks: int, substeps: int, command_limit: float) -> ClosedLoop:
        """Reference at every RK4 stage time t = i*h/2 (h = T/N) and the compiled closed loop."""
        t = np.arange(2 * n_ticks * substeps + 1) * (self.T / substeps / 2.0)
        rtab, rdtab = reference.evaluate(t)
        return ClosedLoop(self.ctl.params, self.ctl.flags, self.cc, self.cf, self.xc,
                          np.ascontiguousarray(rtab, dtype=np.float64),
                          np.ascontiguousarray(rdtab, dtype=np.float64), command_limit)
