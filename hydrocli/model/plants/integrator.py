"""Classical RK4 over one control period in N equal substeps (MODEL.md §3), for any plant.

The command u is held (zero-order hold) over the whole period T.  Per substep h = T/N:
the plant's input stage runs first (rate limiter and amplifier saturation for
``detailed``), then one RK4 step with that input held, then the plant's
constraints (pressure clamp, stroke limit, stick hold).  The plants are
autonomous, so no time argument is needed: model time lives in the engine's
tick counter.

The kernels here are generic over ``plant``, a plant module (hydrocli.model.plants.PLANTS)
whose kernels have the signatures of hydrocli.model.plants.KERNELS: ``for_plant(plant)`` is
this module compiled for that plant (hydrocli.core.kernels.variant), and its ``advance`` calls
``plant.input_stage``, ``plant.derivatives`` and ``plant.constrain`` directly.  Every plant's
parameters ``p`` (float64) and option flags ``f`` (int64) are its own layouts (``plant.P``,
``plant.F``); the state vector is ``X`` for both.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from hydrocli.core.kernels import generic, variant
from hydrocli.model.layout import layout

#: what the kernels here are generic over (hydrocli.core.kernels.variant binds it per plant)
GENERIC = ("plant",)
#: the plant module of a variant (None here: call the kernels of ``for_plant(plant)``)
plant = None

#: the state vector shared by the plants (reduced: x3 = PL, x4 = xv; xv_dot unused, u_rl the
#: command held)
X = layout("PlantState", ("x1", "x2", "PL", "xv", "xv_dot", "u_rl"))
N_STATE = len(X)


def for_plant(plant_module):
    """This module's kernels compiled for the plant module (``advance``, ``stage_input``,
    ``rhs``, ``constrain``, ``spool``)."""
    return variant(sys.modules[__name__], plant=plant_module)


@generic(cache=True, error_model="numpy")
def advance(x, u, p, f, T, N, work):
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
        ua = plant.input_stage(x, u, p, f, h)
        plant.derivatives(x, ua, p, f, k1)
        for i in range(n):
            xs[i] = x[i] + 0.5 * h * k1[i]
        plant.derivatives(xs, ua, p, f, k2)
        for i in range(n):
            xs[i] = x[i] + 0.5 * h * k2[i]
        plant.derivatives(xs, ua, p, f, k3)
        for i in range(n):
            xs[i] = x[i] + h * k3[i]
        plant.derivatives(xs, ua, p, f, k4)
        for i in range(n):
            x[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        plant.constrain(x, p, f)
    for i in range(n):
        if not math.isfinite(x[i]):
            return False
    return True


@generic(cache=True, error_model="numpy", inline="always")
def rhs(x, ua, p, f, dx):
    """The plant's right-hand side under the input stage's output ua [V] (for closed-loop kernels)."""
    plant.derivatives(x, ua, p, f, dx)


@generic(cache=True, error_model="numpy", inline="always")
def stage_input(u_rl, u, p, f, h):
    """(input-stage state after a substep h, applied input) for command u from state u_rl:
    the rate limiter and amplifier of ``detailed``; the command itself for ``reduced``."""
    return plant.limited_input(u_rl, u, p, f, h)


@generic(cache=True, error_model="numpy", inline="always")
def constrain(x, p, f):
    """The plant's after-substep constraints (``detailed``: clamps, stroke limit, stick hold)."""
    plant.constrain(x, p, f)


@generic(cache=True, error_model="numpy", inline="always")
def spool(x, p, f):
    """Spool position seen downstream [m]: clipped in ``detailed``, the state in ``reduced``."""
    return plant.spool(x, p, f)


def derivatives(plant_module, x: np.ndarray, u: float, p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Convenience (tests, offline references): the plant's state derivative as a new array."""
    dx = np.zeros(N_STATE)
    plant_module.derivatives(np.asarray(x, dtype=np.float64), float(u), p, f, dx)
    return dx
