"""The backstepping laws' compiled kernels (MODEL.md §5, eq. 3.56, 3.58, 3.60; adaptive: eq. 5.29,
5.33, 5.35): the parameter, state and log layouts, the laws' terms, the tracking step and the
sampled tick.  ``hydrocli.model.controllers.backstepping`` declares the controllers and their
config sections over these; ``hydrocli.model.controllers.continuous`` evaluates the same terms
at every RK4 stage.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hydrocli.core.jit import njit
from hydrocli.model.estimators import lpd_coefficients, observe_step
from hydrocli.model.layout import layout, pack


#: parameter vector of the law (names, not positions)
BS = layout("BacksteppingParams", (
    "alpha", "beta", "gamma", "tau", "K", "Ps", "A", "k", "m", "x_s", "k3", "k4", "r34", "g_min",
    "d_pole", "d_gain", "d_max", "d_cut", "ff_offset", "ff_slope", "ff_high", "ff_vmax",
    "rho_g", "g_lo", "g_hi", "T", "g0", "x4_max",
    # reciprocals, so the law (evaluated 40 times a tick under continuous timing) divides less
    "inv_A", "inv_K", "tau_over_K", "inv_rho_g"))
N_PARAMS = len(BS)
#: the law's option flags (an int64 vector, hydrocli.model.layout.pack_flags): force tracking,
#: with force_feedback: estimate, the friction feed-forward, adaptation, two directional
#: estimates, gamma_hat held beyond the spool stroke
BF = layout("BacksteppingFlags", ("force", "estimate", "ff", "adapt", "directional", "freeze"))
#: sampled-timing state; ``phase`` is one of PHASE, ``side`` the supervisor's approach direction
CS = layout("BacksteppingState", ("x4d_prev", "x4d_rate", "g_up", "g_low", "phase", "side"))
N_STATE = len(CS)
#: the sampled law's phases: the supervisor's position regulation (PRE), the first tracking tick
#: (START: the bumpless start, x4d's differentiator at rest at that tick's x4d and gamma_hat at
#: gamma_hat(0)), tracking (TRACK); ``init`` sets PRE with a supervisor, else START
PHASE = layout("TrackingPhase", ("PRE", "START", "TRACK"))
# logged columns (after the observer's)
LAW_SIGNALS = (
    ("phase", "1", "0: supervisor position regulation, 1: tracking"),
    ("pressure_desired", "Pa", "x3d: desired load pressure (force_feedback estimate: F_ref/A)"),
    ("pressure_desired_rate", "Pa/s", "x3d'"),
    ("valve_desired", "m", "x4d: desired spool position (eq. 3.56)"),
    ("valve_desired_rate", "m/s", "x4d': LPD of x4d, magnitude-limited"),
    ("e3", "Pa", "x3c - x3d (x3c = x3, or F_est/A with force_feedback estimate)"),
    ("e4", "m", "x4 - x4d"),
    ("lyapunov", "m^2", "V1/rho4 = (rho3/rho4)*e3^2/2 + e4^2/2"),
    ("lyapunov_e3_term", "m^2", "(rho3/rho4)*e3^2/2 (thesis Fig. 4.5: rho3/2*e3^2, over rho4)"),
    ("lyapunov_e4_term", "m^2", "e4^2/2 (thesis Fig. 4.5: rho4/2*e4^2, over rho4)"),
    ("u_term_x4_tau", "V", "(tau/K)*x4/tau (thesis Fig. 4.6)"),
    ("u_term_x4d_dot", "V", "(tau/K)*x4d'"),
    ("u_term_k4e4", "V", "-(tau/K)*k4*e4"),
    ("u_term_cross", "V", "-(tau/K)*(rho3/rho4)*gamma*g3'*e3"),
    ("g3_prime", "Pa^0.5", "sqrt(max(Ps - sgn(x4)*x3, g_min))"),
    ("friction_estimate", "N", "Ff_hat: friction feed-forward (0 with force_feedback estimate)"),
    ("force_estimate", "N", "F_est = k*(x1 - x_s) + m*a_hat"),
    ("gamma_hat", "Pa^0.5/(m s)", "flow gain used by the laws (the active estimate)"),
)
DIRECTIONAL_SIGNALS = (
    ("gamma_hat_upper", "Pa^0.5/(m s)", "estimate for x4 >= 0"),
    ("gamma_hat_lower", "Pa^0.5/(m s)", "estimate for x4 < 0"),
)
N_LAW = len(LAW_SIGNALS)
#: column of each law signal after the observer's (names, not positions)
LAW = layout("LawLog", (n for n, _, _ in LAW_SIGNALS + DIRECTIONAL_SIGNALS))


@njit(cache=True, error_model="numpy")
def _sgn(v):
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@njit(cache=True, error_model="numpy")
def friction_feedforward(v, offset, slope, high, v_max):
    """Ff_hat(v) [N] and dFf_hat/dv [N s/m] (C code nlalgorithm)."""
    if abs(v) <= v_max:
        return offset * _sgn(v) + slope * v, slope
    return high * _sgn(v), 0.0


# The law in three pure parts, shared by both timings (MODEL.md §5): the sampled loop feeds
# x4d' from a discrete LPD of x4d, the continuous loop from a continuous LPD state.

@njit(cache=True, error_model="numpy")
def desired_pressure(cp, bf, x1, x2, x3, a, r, r_dot):
    """(x3c, x3d, x3d', Ff_hat): the tracked variable, its desired value and rate, the feed-forward.

    Pressure tracking: x3c = x3, x3d = P_ref + Ff_hat/A.  Force tracking with
    ``force_feedback: estimate``: x3c = F_est/A, F_est = k*(x1 - x_s) + m*a_hat, x3d = F_ref/A,
    no feed-forward; with ``pressure``: x3c = x3, x3d = (F_ref + Ff_hat)/A.  x3d' adds the
    feed-forward's own derivative (dFf_hat/dv)*a_hat (C code ``dx3des``).
    """
    iA = cp[BS.inv_A]
    if bf[BF.force] and bf[BF.estimate]:
        x3c = (cp[BS.k] * (x1 - cp[BS.x_s]) + cp[BS.m] * a) * iA
        return x3c, r * iA, r_dot * iA, 0.0
    ff = 0.0
    dff = 0.0
    if bf[BF.ff]:
        ff, slope = friction_feedforward(x2, cp[BS.ff_offset], cp[BS.ff_slope], cp[BS.ff_high], cp[BS.ff_vmax])
        dff = slope * a
    if bf[BF.force]:
        return x3, (r + ff) * iA, (r_dot + dff) * iA, ff
    return x3, r + ff * iA, r_dot + dff * iA, ff


@njit(cache=True, error_model="numpy")
def valve_desired(cp, x2, x3, x4, e3, dx3d, g):
    """(x4d, num, g3'): eq. 3.56 (5.29) x4d = num/(g*g3'), num = alpha*x2 + beta*x3 + x3d' - k3*e3."""
    g3p = math.sqrt(max(cp[BS.Ps] - _sgn(x4) * x3, cp[BS.g_min]))
    num = cp[BS.alpha] * x2 + cp[BS.beta] * x3 + dx3d - cp[BS.k3] * e3
    return num / (g * g3p), num, g3p


@njit(cache=True, error_model="numpy")
def valve_command(cp, x4, x4d, dx4d, e3, g, g3p):
    """(u, e4, four terms of u): eq. 3.58 (5.33) u = (tau/K)*(x4/tau + x4d' - k4*e4 - (rho3/rho4)*g*g3'*e3)."""
    e4 = x4 - x4d
    tk = cp[BS.tau_over_K]
    t_x4 = x4 * cp[BS.inv_K]  # (tau/K)*x4/tau
    t_dx4d = tk * dx4d
    t_k4 = -tk * cp[BS.k4] * e4
    t_cross = -tk * cp[BS.r34] * g * g3p * e3
    return t_x4 + t_dx4d + t_k4 + t_cross, e4, t_x4, t_dx4d, t_k4, t_cross


@njit(cache=True, error_model="numpy")
def gamma_rate(cp, bf, e3, e4, num, g, g3p, x4d):
    """gamma_hat' of eq. 5.35 = (rho3/rho_gamma)*e3*(num/g + g3'*e4) (0 while frozen)."""
    if bf[BF.freeze] and abs(x4d) > cp[BS.x4_max]:
        return 0.0
    return (e3 * cp[BS.inv_rho_g]) * (num / g + g3p * e4)


@njit(cache=True, error_model="numpy")
def law_front(cp, bf, x1, x2, x3, x4, a, r, r_dot, g):
    """The law up to x4d, from the estimates the controller sees (both timings):
    (x3d, x3d', Ff_hat, e3, x4d, num, g3')."""
    x3c, x3d, dx3d, ff = desired_pressure(cp, bf, x1, x2, x3, a, r, r_dot)
    e3 = x3c - x3d
    x4d, num, g3p = valve_desired(cp, x2, x3, x4, e3, dx3d, g)
    return x3d, dx3d, ff, e3, x4d, num, g3p


@njit(cache=True, error_model="numpy")
def _clip(v, lim):
    return lim if v > lim else (-lim if v < -lim else v)


@njit(cache=True)
def log_law(row, c0, cp, x1, a, x3d, dx3d, x4d, dx4d, e3, e4, t_x4, t_dx4d, t_k4, t_cross, g3p, ff, g,
            g_up, g_low, with_dir):
    """The law's internals into row[c0:] (LAW_SIGNALS, then DIRECTIONAL_SIGNALS when with_dir)."""
    row[c0 + LAW.phase] = 1.0
    row[c0 + LAW.pressure_desired] = x3d
    row[c0 + LAW.pressure_desired_rate] = dx3d
    row[c0 + LAW.valve_desired] = x4d
    row[c0 + LAW.valve_desired_rate] = dx4d
    row[c0 + LAW.e3] = e3
    row[c0 + LAW.e4] = e4
    v3 = 0.5 * cp[BS.r34] * e3 * e3
    v4 = 0.5 * e4 * e4
    row[c0 + LAW.lyapunov] = v3 + v4
    row[c0 + LAW.lyapunov_e3_term] = v3
    row[c0 + LAW.lyapunov_e4_term] = v4
    row[c0 + LAW.u_term_x4_tau] = t_x4
    row[c0 + LAW.u_term_x4d_dot] = t_dx4d
    row[c0 + LAW.u_term_k4e4] = t_k4
    row[c0 + LAW.u_term_cross] = t_cross
    row[c0 + LAW.g3_prime] = g3p
    row[c0 + LAW.friction_estimate] = ff
    row[c0 + LAW.force_estimate] = cp[BS.k] * (x1 - cp[BS.x_s]) + cp[BS.m] * a
    row[c0 + LAW.gamma_hat] = g
    if with_dir:
        row[c0 + LAW.gamma_hat_upper] = g_up
        row[c0 + LAW.gamma_hat_lower] = g_low


@njit(cache=True)
def tracking_step(cp, bf, cs, z, r, r_dot, log, k, c0):
    """One sampled tick of (adaptive) backstepping; returns u [V], writes log[k, c0:c0+N_LAW(+2)].

    z = [x1, x2_hat, x3_hat, x4, a_hat]; r, r_dot: pressure [Pa] or force [N] reference.
    x4d' is the LPD of x4d (bumpless start in phase START, the first tracking tick); gamma_hat
    is Euler-integrated once per tick and projected.
    """
    x1 = z[0]
    x2 = z[1]
    x3 = z[2]
    x4 = z[3]
    a = z[4]
    up = x4 >= 0.0
    directional = bf[BF.directional] != 0
    start = cs[CS.phase] == PHASE.START
    if bf[BF.adapt]:
        if start:
            cs[CS.g_up] = cp[BS.g0]
            cs[CS.g_low] = cp[BS.g0]
        g = cs[CS.g_low] if directional and not up else cs[CS.g_up]
    else:
        g = cp[BS.gamma]
    x3d, dx3d, ff, e3, x4d, num, g3p = law_front(cp, bf, x1, x2, x3, x4, a, r, r_dot, g)
    if start:
        cs[CS.x4d_prev] = x4d
        cs[CS.x4d_rate] = 0.0
        cs[CS.phase] = PHASE.TRACK
    dx4d = cp[BS.d_pole] * cs[CS.x4d_rate] + cp[BS.d_gain] * (x4d - cs[CS.x4d_prev])
    cs[CS.x4d_prev] = x4d
    cs[CS.x4d_rate] = dx4d
    dx4d = _clip(dx4d, cp[BS.d_max])
    u, e4, t_x4, t_dx4d, t_k4, t_cross = valve_command(cp, x4, x4d, dx4d, e3, g, g3p)
    # the log shows the estimates used at t_k, i.e. before this tick's update
    g_up = cs[CS.g_up]
    g_low = cs[CS.g_low]
    if bf[BF.adapt]:
        gn = g + cp[BS.T] * gamma_rate(cp, bf, e3, e4, num, g, g3p, x4d)
        gn = min(max(gn, cp[BS.g_lo]), cp[BS.g_hi])
        if directional and not up:
            cs[CS.g_low] = gn
        else:
            cs[CS.g_up] = gn
    if 0 <= k < log.shape[0]:
        log_law(log[k], c0, cp, x1, a, x3d, dx3d, x4d, dx4d, e3, e4, t_x4, t_dx4d, t_k4, t_cross, g3p, ff, g,
                g_up, g_low, directional and log.shape[1] >= c0 + N_LAW + 2)
    return u


#: the supervisor's settings (C code pre-phase)
SV = layout("SupervisorParams", ("target", "timeout", "gain", "limit"))


@njit(cache=True, inline="always")
def supervised_law(cp, bf, cs, sv, k, z, r, r_dot, log, row, c0):
    """u at tick k from the estimates z: the supervisor's position regulation
    u = clip(gain*(target - x1), +/-limit) while in phase PRE, until the target is reached or
    ``timeout`` passes (that tick already tracks, in phase START: bumpless, see ``tracking_step``);
    then ``tracking_step``."""
    if cs[CS.phase] == PHASE.PRE:
        err = sv[SV.target] - z[0]
        if k * cp[BS.T] >= sv[SV.timeout] or err * cs[CS.side] <= 0.0:
            cs[CS.phase] = PHASE.START
        else:
            log[row, c0 + LAW.phase] = 0.0
            return min(max(sv[SV.gain] * err, -sv[SV.limit]), sv[SV.limit])
    return tracking_step(cp, bf, cs, z, r, r_dot, log, row, c0)


class SampledArgs(NamedTuple):
    """``sampled_tick``'s arrays: the observer's parameters, flags, state and estimates, the law's
    parameters cp, flags bf and state cs, the supervisor's settings sv, the log block and the
    column c0 where the law's signals start."""

    op: np.ndarray
    of: np.ndarray
    ost: np.ndarray
    z: np.ndarray
    cp: np.ndarray
    bf: np.ndarray
    cs: np.ndarray
    sv: np.ndarray
    log: np.ndarray
    c0: int


@njit(cache=True, inline="always")
def sampled_tick(k, y, r, r_dot, a):
    """``step`` of sampled timing in one kernel: the observer, then ``supervised_law``; logs row
    k mod len(log)."""
    log = a.log
    row = k % log.shape[0]
    observe_step(a.op, a.of, a.ost, y, a.z, log, row)
    return supervised_law(a.cp, a.bf, a.cs, a.sv, k, a.z, r, r_dot, log, row, a.c0)


# ---------------------------------------------------------------- controllers
