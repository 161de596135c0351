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
State layout: [x1 m, x2 m/s, PL Pa, xv m, xv' m/s, u_rl V].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydrocli.model.friction import friction_force, friction_regime, holds_stick
from hydrocli.model.params import PlantParams

P_NAMES = ("m", "k", "A", "x_s", "F_offset", "x_max", "Ps", "Ch", "Ctp", "Cv", "Q_max",
           "K", "wn2", "c", "tau", "xv_max", "rate_limit", "u_sat",
           "Fs_pos", "Fs_neg", "Fk_pos", "Fk_neg", "f_str", "v_str", "f_v", "v_stick")
(_M, _K, _A, _XS, _FOFF, _XMAX, _PS, _CH, _CTP, _CV, _QMAX, _KV, _WN2, _C, _TAU, _XVMAX,
 _RATE, _USAT, _FSP, _FSN, _FKP, _FKN, _FSTR, _VSTR, _FV, _VSTICK) = range(26)
# two option flags follow the physical parameters
_VALVE_ORDER = 26   # 2.0 or 1.0
_CONTACT = 27       # 1.0 for spring: contact


def pack(params: PlantParams, valve: str = "second_order", spring: str = "linear") -> np.ndarray:
    vec = [getattr(params, n) for n in P_NAMES]
    vec.append(2.0 if valve == "second_order" else 1.0)
    vec.append(1.0 if spring == "contact" else 0.0)
    return np.array(vec, dtype=np.float64)


@njit(cache=True, error_model="numpy", inline="always")
def _external_force(x1, PL, p):
    """F_ext = A*PL - F_spring(x1) + F_offset [N]."""
    d = x1 - p[_XS]
    if p[_CONTACT] > 0.5 and d < 0.0:
        d = 0.0
    return p[_A] * PL - p[_K] * d + p[_FOFF]


@njit(cache=True, error_model="numpy", inline="always")
def _friction(x2, F_ext, p):
    return friction_force(x2, F_ext, p[_FSP], p[_FSN], p[_FKP], p[_FKN],
                          p[_FSTR], p[_VSTR], p[_FV], p[_VSTICK])


@njit(cache=True, error_model="numpy", inline="always")
def _flow(xv, PL, p):
    """Orifice flow, eq. 2.2, with the spool limit, the sqrt guard and the flow limit [m^3/s]."""
    xmax = p[_XVMAX]
    xv_c = min(max(xv, -xmax), xmax)
    s = 1.0 if xv_c > 0.0 else (-1.0 if xv_c < 0.0 else 0.0)
    Q = p[_CV] * xv_c * math.sqrt(max(p[_PS] - s * PL, 0.0))
    return min(max(Q, -p[_QMAX]), p[_QMAX])


@njit(cache=True, error_model="numpy", inline="always")
def limited_input(u_rl, u, p, h):
    """Blocks 1-2 without side effects: (rate limiter output after a substep h [s] from its
    state u_rl towards u, amplifier output u_a) [V]."""
    step = p[_RATE] * h
    v = u_rl + min(max(u - u_rl, -step), step)
    return v, min(max(v, -p[_USAT]), p[_USAT])


@njit(cache=True, error_model="numpy")
def input_stage(x, u, p, h):
    """Blocks 1-2 for one substep of length h [s]: advance the rate limiter state x[5], return u_a [V]."""
    x[5], ua = limited_input(x[5], u, p, h)
    return ua


@njit(cache=True, error_model="numpy", inline="always")
def derivatives(x, u_a, p, dx):
    """Blocks 3-6: state derivative under the amplifier output u_a [V] held over the substep."""
    x1 = x[0]
    x2 = x[1]
    PL = x[2]
    xv = x[3]
    Q = _flow(xv, PL, p)
    F_ext = _external_force(x1, PL, p)
    Ff = _friction(x2, F_ext, p)
    dx[0] = x2
    dx[1] = (F_ext - Ff) / p[_M]
    dx[2] = (Q - p[_A] * x2 - p[_CTP] * PL) / p[_CH]
    if p[_VALVE_ORDER] > 1.5:
        dx[3] = x[4]
        dx[4] = p[_WN2] * (p[_KV] * u_a - xv) - p[_C] * x[4]
    else:
        dx[3] = (p[_KV] * u_a - xv) / p[_TAU]
        dx[4] = 0.0
    dx[5] = 0.0


@njit(cache=True, error_model="numpy", inline="always")
def constrain(x, p):
    """After each substep: pressure clamp, stroke limit (block 7) and stick hold (§2.3)."""
    Ps = p[_PS]
    if x[2] > Ps:
        x[2] = Ps
    elif x[2] < -Ps:
        x[2] = -Ps
    xm = p[_XMAX]
    if x[0] >= xm:
        x[0] = xm
        if x[1] > 0.0:
            x[1] = 0.0
    elif x[0] <= -xm:
        x[0] = -xm
        if x[1] < 0.0:
            x[1] = 0.0
    F_ext = _external_force(x[0], x[2], p)
    if holds_stick(x[1], F_ext, p[_FSP], p[_FSN], p[_VSTICK]):
        x[1] = 0.0
    if p[_VALVE_ORDER] < 1.5:
        x[4] = 0.0


@njit(cache=True, error_model="numpy")
def outputs(x, p, out):
    """Derived signals at state x: out = [friction N, force N, flow m^3/s, spring force N]."""
    F_ext = _external_force(x[0], x[2], p)
    Ff = _friction(x[1], F_ext, p)
    out[0] = Ff
    out[1] = p[_A] * x[2] - Ff
    out[2] = _flow(x[3], x[2], p)
    out[3] = p[_A] * x[2] + p[_FOFF] - F_ext


@njit(cache=True, error_model="numpy", inline="always")
def spool(x, p):
    """Effective spool position xv_c [m] (the clipped valve state)."""
    return min(max(x[3], -p[_XVMAX]), p[_XVMAX])


@njit(cache=True, error_model="numpy")
def regime(x, p):
    """The branch of every discontinuous block at state x, packed in one integer.

    Bit 0 is set when a constraint holds the state (the stroke limit or the pressure clamp of
    ``constrain``): there the projection after each substep makes RK4 first order in h.  The
    other bits name the branch of friction (hydrocli.model.friction.friction_regime), the spool
    clamp, the sign of xv_c (the orifice's sgn), the sqrt guard, the flow limit and the contact
    spring.  Two states with the same code lie on the same smooth branch of the right-hand side.
    """
    code = 0
    if x[2] >= p[_PS] or x[2] <= -p[_PS] or x[0] >= p[_XMAX] or x[0] <= -p[_XMAX]:
        code = 1
        if x[2] >= p[_PS]:
            code |= 1 << 1
        elif x[2] <= -p[_PS]:
            code |= 1 << 2
        if x[0] >= p[_XMAX]:
            code |= 1 << 3
        elif x[0] <= -p[_XMAX]:
            code |= 1 << 4
    F_ext = _external_force(x[0], x[2], p)
    code |= friction_regime(x[1], F_ext, p[_FSP], p[_FSN], p[_VSTR], p[_VSTICK]) << 5
    xmax = p[_XVMAX]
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
    if p[_PS] - s * x[2] <= 0.0:
        code |= 1 << 12
    Q = p[_CV] * xv_c * math.sqrt(max(p[_PS] - s * x[2], 0.0))
    if Q >= p[_QMAX]:
        code |= 1 << 13
    elif Q <= -p[_QMAX]:
        code |= 1 << 14
    if p[_CONTACT] > 0.5 and x[0] < p[_XS]:
        code |= 1 << 15
    return code


@njit(cache=True, error_model="numpy")
def ramp_time(x, u, p):
    """Time [s] the rate limiter (block 1) needs to bring its state x[5] to the held command u:
    |u - u_rl| / R.  Over it the amplifier input is a ramp, which substeps hold piecewise constant
    (first order in h); after it, the input is constant."""
    return abs(u - x[5]) / p[_RATE]
