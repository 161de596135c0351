"""``reduced``: the controller's design model, thesis eq. 2.3 (MODEL.md §2.1).

    x1' = x2
    x2' = (-k*x1 - b*x2 + A*x3) / m
    x3' = -alpha*x2 - beta*x3 + gamma*sqrt(max(Ps - sgn(x4)*x3, 0))*x4
    x4' = (-x4 + K*u) / tau

with alpha = A/Ch, beta = Ctp/Ch, gamma = Cv/Ch.  No limits, no friction but b.
State layout (shared with ``detailed``, hydrocli.model.plants.integrator.X): [x1 m, x2 m/s, x3 Pa,
x4 m, x4' m/s, u_rl V] (x4' unused; u_rl holds the command applied).  The kernels are the plant
kernels of hydrocli.model.plants.KERNELS, with the same signatures as ``detailed``'s.
"""

from __future__ import annotations

import math

import numpy as np

from hydrocli.core.jit import njit
from hydrocli.model.layout import layout, pack as pack_floats, pack_flags
from hydrocli.model.params import PlantParams

#: the parameter vector, by name (PlantParams' fields of the reduced model)
P = layout("ReducedParams", ("m", "k", "A", "b", "Ps", "Ch", "Ctp", "Cv", "K", "tau"))
#: the option flags: none (the reduced model has no options; ``f`` is an empty int64 vector)
F = layout("ReducedFlags", ())


def pack(params: PlantParams, valve: str = "second_order", spring: str = "linear") -> tuple[np.ndarray, np.ndarray]:
    """(p, f): the parameter vector laid out by P and the (empty) flags; ``valve`` and ``spring``
    are options of the detailed model only."""
    return pack_floats(P, {n: getattr(params, n) for n in P._fields}), pack_flags(F, {})


@njit(cache=True, error_model="numpy", inline="always")
def limited_input(u_rl, u, p, f, h):
    """No input stage: (the state slot after a substep, the applied input) = (u, u) [V]."""
    return u, u


@njit(cache=True, error_model="numpy", inline="always")
def input_stage(x, u, p, f, h):
    """No rate limiter or amplifier: the state slot x[5] holds the applied command u [V]."""
    x[5] = u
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
    x1 = x[0]
    x2 = x[1]
    x3 = x[2]
    x4 = x[3]
    s4 = 1.0 if x4 > 0.0 else (-1.0 if x4 < 0.0 else 0.0)
    g3 = math.sqrt(max(p[P.Ps] - s4 * x3, 0.0))
    dx[0] = x2
    dx[1] = (-p[P.k] * x1 - p[P.b] * x2 + A * x3) / m
    dx[2] = -alpha * x2 - beta * x3 + gamma * g3 * x4
    dx[3] = (-x4 + p[P.K] * u) / p[P.tau]
    dx[4] = 0.0
    dx[5] = 0.0


@njit(cache=True, error_model="numpy")
def outputs(x, p, f, out):
    """Derived signals at state x: out = [friction N, force N, flow m^3/s, spring force N]."""
    x4 = x[3]
    s4 = 1.0 if x4 > 0.0 else (-1.0 if x4 < 0.0 else 0.0)
    out[0] = p[P.b] * x[1]
    out[1] = p[P.A] * x[2] - out[0]
    out[2] = p[P.Cv] * x4 * math.sqrt(max(p[P.Ps] - s4 * x[2], 0.0))
    out[3] = p[P.k] * x[0]


@njit(cache=True, error_model="numpy")
def regime(x, p, f):
    """The branch of eq. 2.3's one discontinuity at state x: sgn(x4) in the orifice term and its
    sqrt guard, packed in one integer (layout of hydrocli.model.plants.detailed.regime; bit 0, a
    constraint holding the state, is never set: the reduced model has none)."""
    x4 = x[3]
    s4 = 1.0 if x4 > 0.0 else (-1.0 if x4 < 0.0 else 0.0)
    code = (1 << 10) if x4 > 0.0 else ((1 << 11) if x4 < 0.0 else 0)
    if p[P.Ps] - s4 * x[2] <= 0.0:
        code |= 1 << 12
    return code


@njit(cache=True, error_model="numpy", inline="always")
def constrain(x, p, f):
    """No constraints: eq. 2.3 has no limits."""
    return


@njit(cache=True, error_model="numpy", inline="always")
def spool(x, p, f):
    """The spool position seen downstream [m]: the state x4 itself (no clamp)."""
    return x[3]


@njit(cache=True, error_model="numpy")
def ramp_time(x, u, p, f):
    """No input stage, so no ramp toward the held command: 0 s."""
    return 0.0


@njit(cache=True, error_model="numpy", inline="always")
def command_applied(x, p, f):
    """The command held over the previous period [V] (the state slot x[5])."""
    return x[5]
