"""``detailed``: the thesis SIMULINK model (Fig. 2.4), MODEL.md §2.2, in signal-chain order.

1. rate limiter       u_rl += clip(u - u_rl, -R*h, +R*h)            (per substep h, R = 800 V/s)
2. amplifier          u_a = clip(u_rl, -u_sat, +u_sat)
3. servo valve        xv'' = wn2*(K*u_a - xv) - c*xv'               (2nd order, measured)
                      or xv' = (K*u_a - xv)/tau                     (option first_order)
                      xv_c = clip(xv, -xv_max, +xv_max)
4. orifice (eq. 2.2)  Q = clip(Cv*xv_c*sqrt(max(Ps - sgn(xv_c)*PL, 0)), -Q_max, +Q_max)
5. compressibility    Ch*PL' = Q - A*x2 - Ctp*PL ; after each substep |PL| <= Ps
6. mechanics          m*x2' = F_ext - Ff,  F_ext = A*PL - F_spring(x1) + F_offset,  x1' = x2
                      F_spring = k*(x1 - x_s), or k*max(x1 - x_s, 0) with spring: contact
7. stroke limit       |x1| <= x_max, outward velocity zeroed (after each substep)

Friction Ff is MODEL.md §2.3 (hydrocli.model.friction).
State layout: [x1 m, x2 m/s, PL Pa, xv m, xv' m/s, u_rl V] (hydrocli.model.plants.integrator.X).
Parameters and option flags are packed by name (``P``, ``F``, ``pack``); every kernel has the
plant kernels' signature (hydrocli.model.plants.KERNELS), so the integrator calls it as ``plant.<kernel>``.
"""

from __future__ import annotations

import math

import numpy as np

from hydrocli.core.jit import njit
from hydrocli.model.friction import friction_force, friction_regime, holds_stick
from hydrocli.model.layout import layout, pack as pack_floats, pack_flags
from hydrocli.model.params import PlantParams

#: the parameter vector, by name (PlantParams' fields of the detailed model)
P = layout("DetailedParams", (
    "m", "k", "A", "x_s", "F_offset", "x_max", "Ps", "Ch", "Ctp", "Cv", "Q_max",
    "K", "wn2", "c", "tau", "xv_max", "rate_limit", "u_sat",
    "Fs_pos", "Fs_neg", "Fk_pos", "Fk_neg", "f_str", "v_str", "f_v", "v_stick"))
#: the option flags (int64): the valve's second-order model (config plant.valve: second_order),
#: the contact spring (plant.spring: contact)
F = layout("DetailedFlags", ("second_order", "contact"))


def pack(params: PlantParams, valve: str = "second_order", spring: str = "linear") -> tuple[np.ndarray, np.ndarray]:
    """(p, f): the parameter vector laid out by P and the flags laid out by F."""
    p = pack_floats(P, {n: getattr(params, n) for n in P._fields})
    f = pack_flags(F, {"second_order": valve == "second_order", "contact": spring == "contact"})
    return p, f


@njit(cache=True, error_model="numpy", inline="always")
def _external_force(x1, PL, p, f):
    """F_ext = A*PL - F_spring(x1) + F_offset [N]."""
    d = x1 - p[P.x_s]
    if f[F.contact] and d < 0.0:
        d = 0.0
    return p[P.A] * PL - p[P.k] * d + p[P.F_offset]


@njit(cache=True, error_model="numpy", inline="always")
def _friction(x2, F_ext, p):
    return friction_force(x2, F_ext, p[P.Fs_pos], p[P.Fs_neg], p[P.Fk_pos], p[P.Fk_neg],
                          p[P.f_str], p[P.v_str], p[P.f_v], p[P.v_stick])


@njit(cache=True, error_model="numpy", inline="always")
def _flow(xv, PL, p):
    """Orifice flow, eq. 2.2, with the spool limit, the sqrt guard and the flow limit [m^3/s]."""
    xmax = p[P.xv_max]
    xv_c = min(max(xv, -xmax), xmax)
    s = 1.0 if xv_c > 0.0 else (-1.0 if xv_c < 0.0 else 0.0)
    Q = p[P.Cv] * xv_c * math.sqrt(max(p[P.Ps] - s * PL, 0.0))
    return min(max(Q, -p[P.Q_max]), p[P.Q_max])


@njit(cache=True, error_model="numpy", inline="always")
def limited_input(u_rl, u, p, f, h):
    """Blocks 1-2 without side effects: (rate limiter output after a substep h [s] from its
    state u_rl towards u, amplifier output u_a) [V]."""
    step = p[P.rate_limit] * h
    v = u_rl + min(max(u - u_rl, -step), step)
    return v, min(max(v, -p[P.u_sat]), p[P.u_sat])


@njit(cache=True, error_model="numpy", inline="always")
def input_stage(x, u, p, f, h):
    """Blocks 1-2 for one substep of length h [s]: advance the rate limiter state x[5], return u_a [V]."""
    x[5], ua = limited_input(x[5], u, p, f, h)
    return ua


@njit(cache=True, error_model="numpy", inline="always")
def derivatives(x, u, p, f, dx):
    """Blocks 3-6: state derivative under the amplifier output u [V] (u_a of block 2) held over the substep."""
    x1 = x[0]
    x2 = x[1]
    PL = x[2]
    xv = x[3]
    Q = _flow(xv, PL, p)
    F_ext = _external_force(x1, PL, p, f)
    Ff = _friction(x2, F_ext, p)
    dx[0] = x2
    dx[1] = (F_ext - Ff) / p[P.m]
    dx[2] = (Q - p[P.A] * x2 - p[P.Ctp] * PL) / p[P.Ch]
    if f[F.second_order]:
        dx[3] = x[4]
        dx[4] = p[P.wn2] * (p[P.K] * u - xv) - p[P.c] * x[4]
    else:
        dx[3] = (p[P.K] * u - xv) / p[P.tau]
        dx[4] = 0.0
    dx[5] = 0.0


@njit(cache=True, error_model="numpy", inline="always")
def constrain(x, p, f):
    """After each substep: pressure clamp, stroke limit (block 7) and stick hold (§2.3)."""
    Ps = p[P.Ps]
    if x[2] > Ps:
        x[2] = Ps
    elif x[2] < -Ps:
        x[2] = -Ps
    xm = p[P.x_max]
    if x[0] >= xm:
        x[0] = xm
        if x[1] > 0.0:
            x[1] = 0.0
    elif x[0] <= -xm:
        x[0] = -xm
        if x[1] < 0.0:
            x[1] = 0.0
    F_ext = _external_force(x[0], x[2], p, f)
    if holds_stick(x[1], F_ext, p[P.Fs_pos], p[P.Fs_neg], p[P.v_stick]):
        x[1] = 0.0
    if not f[F.second_order]:
        x[4] = 0.0


@njit(cache=True, error_model="numpy")
def outputs(x, p, f, out):
    """Derived signals at state x: out = [friction N, force N, flow m^3/s, spring force N]."""
    F_ext = _external_force(x[0], x[2], p, f)
    Ff = _friction(x[1], F_ext, p)
    out[0] = Ff
    out[1] = p[P.A] * x[2] - Ff
    out[2] = _flow(x[3], x[2], p)
    out[3] = p[P.A] * x[2] + p[P.F_offset] - F_ext


@njit(cache=True, error_model="numpy", inline="always")
def spool(x, p, f):
    """Effective spool position xv_c [m] (the clipped valve state)."""
    return min(max(x[3], -p[P.xv_max]), p[P.xv_max])


@njit(cache=True, error_model="numpy")
def regime(x, p, f):
    """The branch of every discontinuous block at state x, packed in one integer.

    Bit 0 is set when a constraint holds the state (the stroke limit or the pressure clamp of
    ``constrain``): there the projection after each substep makes RK4 first order in h.  The
    other bits name the branch of friction (hydrocli.model.friction.friction_regime), the spool
    clamp, the sign of xv_c (the orifice's sgn), the sqrt guard, the flow limit and the contact
    spring.  Two states with the same code lie on the same smooth branch of the right-hand side.
    """
    code = 0
    if x[2] >= p[P.Ps] or x[2] <= -p[P.Ps] or x[0] >= p[P.x_max] or x[0] <= -p[P.x_max]:
        code = 1
        if x[2] >= p[P.Ps]:
            code |= 1 << 1
        elif x[2] <= -p[P.Ps]:
            code |= 1 << 2
        if x[0] >= p[P.x_max]:
            code |= 1 << 3
        elif x[0] <= -p[P.x_max]:
            code |= 1 << 4
    F_ext = _external_force(x[0], x[2], p, f)
    code |= friction_regime(x[1], F_ext, p[P.Fs_pos], p[P.Fs_neg], p[P.v_str], p[P.v_stick]) << 5
    xmax = p[P.xv_max]
    xv = x[3]
    if xv >= xmax:
        code |= 1 << 8
    elif xv <= -xmax:
        code |= 1 << 9
    xv_c = min(max(xv, -xmax), xmax)
    s = 1.0 if xv_c > 0.0 else (-1.0 if xv_c < 0.0 else 0.0)
    if xv_c > 0.0:
        code |= 1 << 10
    elif xv_c < 0.0:
        code |= 1 << 11
    if p[P.Ps] - s * x[2] <= 0.0:
        code |= 1 << 12
    Q = p[P.Cv] * xv_c * math.sqrt(max(p[P.Ps] - s * x[2], 0.0))
    if Q >= p[P.Q_max]:
        code |= 1 << 13
    elif Q <= -p[P.Q_max]:
        code |= 1 << 14
    if f[F.contact] and x[0] < p[P.x_s]:
        code |= 1 << 15
    return code


@njit(cache=True, error_model="numpy")
def ramp_time(x, u, p, f):
    """Time [s] the rate limiter (block 1) needs to bring its state x[5] to the held command u:
    |u - u_rl| / R.  Over it the amplifier input is a ramp, which substeps hold piecewise constant
    (first order in h); after it, the input is constant."""
    return abs(u - x[5]) / p[P.rate_limit]


@njit(cache=True, error_model="numpy", inline="always")
def command_applied(x, p, f):
    """What the valve sees at state x [V]: the rate limiter's state x[5], saturated (block 2)."""
    return min(max(x[5], -p[P.u_sat]), p[P.u_sat])
