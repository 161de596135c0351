"""Classical RK4 over one control period in N equal substeps (MODEL.md §3).

The command u is held (zero-order hold) over the whole period T.  Per substep h = T/N:
the plant's input stage runs first (rate limiter and amplifier saturation for
``detailed``), then one RK4 step with that input held, then the plant's
constraints (pressure clamp, stroke limit, stick hold).  The plants are
autonomous, so no time argument is needed: model time lives in the engine's
tick counter.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydrocli.model.plants import detailed, reduced

REDUCED = 0
DETAILED = 1
N_STATE = 6


@njit(cache=True, error_model="numpy", inline="always")
def _rhs(model, x, u, p, dx):
    if model == DETAILED:
        detailed.derivatives(x, u, p, dx)
    else:
        reduced.derivatives(x, u, p, dx)


@njit(cache=True, error_model="numpy")
def advance(model, x, u, p, T, N, work):
    """Integrate state ``x`` in place from t_k to t_k + T under held command u [V].

    ``work`` is a (5, 6) scratch array.  Returns False if the state became non-finite.
    """
    h = T / N
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xs = work[4]
    n = x.shape[0]
    for _ in range(N):
        if model == DETAILED:
            ua = detailed.input_stage(x, u, p, h)
        else:
            ua = u
            x[5] = u  # reduced: no rate limiter; the state slot holds the applied command
        _rhs(model, x, ua, p, k1)
        for i in range(n):
            xs[i] = x[i] + 0.5 * h * k1[i]
        _rhs(model, xs, ua, p, k2)
        for i in range(n):
            xs[i] = x[i] + 0.5 * h * k2[i]
        _rhs(model, xs, ua, p, k3)
        for i in range(n):
            xs[i] = x[i] + h * k3[i]
        _rhs(model, xs, ua, p, k4)
        for i in range(n):
            x[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if model == DETAILED:
            detailed.constrain(x, p)
    for i in range(n):
        if not math.isfinite(x[i]):
            return False
    return True


@njit(cache=True, error_model="numpy", inline="always")
def rhs(model, x, ua, p, dx):
    """The plant's right-hand side under the input stage's output ua [V] (for closed-loop kernels)."""
    _rhs(model, x, ua, p, dx)


@njit(cache=True, error_model="numpy", inline="always")
def stage_input(model, u_rl, u, p, h):
    """(input-stage state after a substep h, applied input) for command u from state u_rl:
    the rate limiter and amplifier of ``detailed``; the command itself for ``reduced``."""
    if model == DETAILED:
        return detailed.limited_input(u_rl, u, p, h)
    return u, u


@njit(cache=True, error_model="numpy", inline="always")
def constrain(model, x, p):
    """The plant's after-substep constraints (``detailed``: clamps, stroke limit, stick hold)."""
    if model == DETAILED:
        detailed.constrain(x, p)


@njit(cache=True, error_model="numpy")
def outputs(model, x, p, out):
    """Derived signals: out = [friction N, force N, flow m^3/s, spring force N]."""
    if model == DETAILED:
        detailed.outputs(x, p, out)
    else:
        reduced.outputs(x, p, out)


@njit(cache=True, error_model="numpy", inline="always")
def spool(model, x, p):
    """Spool position seen downstream [m]: clipped in ``detailed``, the state in ``reduced``."""
    if model == DETAILED:
        return detailed.spool(x, p)
    return x[3]


def derivatives(model: int, x: np.ndarray, u: float, p: np.ndarray) -> np.ndarray:
    """Convenience (tests, offline references): the state derivative as a new array."""
    dx = np.zeros(N_STATE)
    _rhs(model, np.asarray(x, dtype=np.float64), float(u), p, dx)
    return dx


@njit(cache=True, error_model="numpy")
def regime(model, x, p):
    """The plant's branch code at state x (``detailed.regime`` / ``reduced.regime``): a step whose
    two ends have different codes crossed a discontinuity of the right-hand side; bit 0 set
    means a constraint holds the state (projected after every substep, so first order)."""
    if model == DETAILED:
        return detailed.regime(x, p)
    return reduced.regime(x, p)


@njit(cache=True, error_model="numpy")
def ramp_time(model, x, u, p):
    """Time [s] over which the input stage ramps toward the held command u (``detailed``: the
    rate limiter, ``detailed.ramp_time``; ``reduced`` has no input stage: 0)."""
    if model == DETAILED:
        return detailed.ramp_time(x, u, p)
    return 0.0
