"""``reduced``: the controller's design model, thesis eq. 2.3 (MODEL.md §2.1).

    x1' = x2
    x2' = (-k*x1 - b*x2 + A*x3) / m
    x3' = -alpha*x2 - beta*x3 + gamma*sqrt(max(Ps - sgn(x4)*x3, 0))*x4
    x4' = (-x4 + K*u) / tau

with alpha = A/Ch, beta = Ctp/Ch, gamma = Cv/Ch.  No limits, no friction but b.
State layout X (shared with ``detailed``, hydrocli.model.plants.state): [x1 m, x2 m/s, x3 Pa, x4 m,
x4' m/s, u_rl V], the last holding the command applied.  Parameters laid out by ``P``, no option
flags (``F`` is empty); the kernels have the signatures every plant module shares.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydrocli.model.layout import layout, pack as pack_by_name, pack_flags
from hydrocli.model.params import PlantParams
from hydrocli.model.plants.state import OUT, X

#: parameter vector (PlantParams fields, SI)
P = layout("ReducedParams", ("m", "k", "A", "b", "Ps", "Ch", "Ctp", "Cv", "K", "tau"))
#: option flags: none (``plant.valve`` and ``plant.spring`` are options of ``detailed``)
F = layout("ReducedFlags", ())


def pack(params: PlantParams, valve: str = "second_order", spring: str = "linear") -> tuple[np.ndarray, np.ndarray]:
    """(parameter vector laid out by P, flags laid out by F); ``valve`` and ``spring`` do not apply."""
    return pack_by_name(P, {n: getattr(params, n) for n in P._fields}), pack_flags(F, {})


@njit(cache=True, error_model="numpy", inline="always")
def limited_input(u_rl, u, p, f, h):
    """No input stage: (its state after a substep, the applied input) = (u, u) [V]."""
    return u, u


@njit(cache=True, error_model="numpy", inline="always")
def input_stage(x, u, p, f, h):
    """No rate limiter or amplifier: the state slot u_rl holds the applied command; returns u [V]."""
    x[X.u_rl] = u
    return u


@njit(cache=True, error_model="numpy", inline="always")
def derivatives(x, u, p, f, dx):
    """Right-hand side of eq. 2.3 for state ``x`` under command ``u`` [V]; writes ``dx``."""
    m = p[P.m]
    A = p[P.A]
    Ch = p[P.Ch]
    alpha = A / Ch
    beta = p[P.Ctp] / Ch
    gamma = p[P.Cv] / Ch
    x1 = x[X.x1]
    x2 = x[X.x2]
    x3 = x[X.PL]
    x4 = x[X.xv]
    s4 = 1.0 if x4 > 0.0 else (-1.0 if x4 < 0.0 else 0.0)
    g3 = math.sqrt(max(p[P.Ps] - s4 * x3, 0.0))
    dx[X.x1] = x2
    dx[X.x2] = (-p[P.k] * x1 - p[P.b] * x2 + A * x3) / m
    dx[X.PL] = -alpha * x2 - beta * x3 + gamma * g3 * x4
    dx[X.xv] = (-x4 + p[P.K] * u) / p[P.tau]
    dx[X.xv_dot] = 0.0
    dx[X.u_rl] = 0.0


@njit(cache=True, error_model="numpy")
def outputs(x, p, f, out):
    """Derived signals at state x: out = [friction N, force N, flow m^3/s, spring force N]."""
    x4 = x[X.xv]
    s4 = 1.0 if x4 > 0.0 else (-1.0 if x4 < 0.0 else 0.0)
    out[OUT.friction] = p[P.b] * x[X.x2]
    out[OUT.force] = p[P.A] * x[X.PL] - out[OUT.friction]
    out[OUT.flow] = p[P.Cv] * x4 * math.sqrt(max(p[P.Ps] - s4 * x[X.PL], 0.0))
    out[OUT.spring] = p[P.k] * x[X.x1]


@njit(cache=True, error_model="numpy")
def regime(x, p, f):
    """The branch of eq. 2.3's one discontinuity at state x: sgn(x4) in the orifice term and its
    sqrt guard, packed in one integer (layout of hydrocli.model.plants.detailed.regime; bit 0, a
    constraint holding the state, is never set: the reduced model has none)."""
    x4 = x[X.xv]
    s4 = 1.0 if x4 > 0.0 else (-1.0 if x4 < 0.0 else 0.0)
    code = (1 << 10) if x4 > 0.0 else ((1 << 11) if x4 < 0.0 else 0)
    if p[P.Ps] - s4 * x[X.PL] <= 0.0:
        code |= 1 << 12
    return code


@njit(cache=True, error_model="numpy", inline="always")
def constrain(x, p, f):
    """No constraints after a substep (eq. 2.3 has no limits)."""
    return


@njit(cache=True, error_model="numpy", inline="always")
def spool(x, p, f):
    """Spool position seen downstream [m]: the state x4 itself (no spool clamp)."""
    return x[X.xv]


@njit(cache=True, error_model="numpy")
def ramp_time(x, u, p, f):
    """Time [s] over which the input stage ramps toward u: 0, there is none."""
    return 0.0


@njit(cache=True, error_model="numpy", inline="always")
def command_applied(x, p, f):
    """u_a at state x [V]: the command held over the previous period."""
    return x[X.u_rl]
