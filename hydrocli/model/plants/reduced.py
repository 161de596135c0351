"""``reduced``: the controller's design model, thesis eq. 2.3 (MODEL.md §2.1).

    x1' = x2
    x2' = (-k*x1 - b*x2 + A*x3) / m
    x3' = -alpha*x2 - beta*x3 + gamma*sqrt(max(Ps - sgn(x4)*x3, 0))*x4
    x4' = (-x4 + K*u) / tau

with alpha = A/Ch, beta = Ctp/Ch, gamma = Cv/Ch.  No limits, no friction but b.
State layout (shared with ``detailed``): [x1 m, x2 m/s, x3 Pa, x4 m, x4' m/s, u_rl V].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydrocli.model.params import PlantParams

# parameter vector layout (indices are local to this file so that numba's cache,
# which only watches this file, stays consistent)
P_NAMES = ("m", "k", "A", "b", "Ps", "Ch", "Ctp", "Cv", "K", "tau")
_M, _K, _A, _B, _PS, _CH, _CTP, _CV, _KV, _TAU = range(10)


def pack(params: PlantParams) -> np.ndarray:
    return np.array([getattr(params, n) for n in P_NAMES], dtype=np.float64)


@njit(cache=True, error_model="numpy", inline="always")
def derivatives(x, u, p, dx):
    """Right-hand side of eq. 2.3 for state ``x`` under command ``u`` [V]; writes ``dx``."""
    m = p[_M]
    A = p[_A]
    Ch = p[_CH]
    alpha = A / Ch
    beta = p[_CTP] / Ch
    gamma = p[_CV] / Ch
    x1 = x[0]
    x2 = x[1]
    x3 = x[2]
    x4 = x[3]
    s4 = 1.0 if x4 > 0.0 else (-1.0 if x4 < 0.0 else 0.0)
    g3 = math.sqrt(max(p[_PS] - s4 * x3, 0.0))
    dx[0] = x2
    dx[1] = (-p[_K] * x1 - p[_B] * x2 + A * x3) / m
    dx[2] = -alpha * x2 - beta * x3 + gamma * g3 * x4
    dx[3] = (-x4 + p[_KV] * u) / p[_TAU]
    dx[4] = 0.0
    dx[5] = 0.0


@njit(cache=True, error_model="numpy")
def outputs(x, p, out):
    """Derived signals at state x: out = [friction N, force N, flow m^3/s, spring force N]."""
    x4 = x[3]
    s4 = 1.0 if x4 > 0.0 else (-1.0 if x4 < 0.0 else 0.0)
    out[0] = p[_B] * x[1]
    out[1] = p[_A] * x[2] - out[0]
    out[2] = p[_CV] * x4 * math.sqrt(max(p[_PS] - s4 * x[2], 0.0))
    out[3] = p[_K] * x[0]


@njit(cache=True, error_model="numpy")
def regime(x, p):
    """The branch of eq. 2.3's one discontinuity at state x: sgn(x4) in the orifice term and its
    sqrt guard, packed in one integer (layout of hydrocli.model.plants.detailed.regime; bit 0, a
    constraint holding the state, is never set: the reduced model has none)."""
    x4 = x[3]
    s4 = 1.0 if x4 > 0.0 else (-1.0 if x4 < 0.0 else 0.0)
    code = (1 << 10) if x4 > 0.0 else ((1 << 11) if x4 < 0.0 else 0)
    if p[_PS] - s4 * x[2] <= 0.0:
        code |= 1 << 12
    return code
