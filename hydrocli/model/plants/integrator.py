"""Classical RK4 over one control period in N equal substeps (MODEL.md §3), for any plant.

The command u is held (zero-order hold) over the whole period T.  Per substep h = T/N:
the plant's input stage runs first (``input_stage``: rate limiter and amplifier
saturation for ``detailed``), then one RK4 step with that input held (``derivatives``),
then the plant's constraints (``constrain``: pressure clamp, stroke limit, stick hold).
The plants are autonomous, so no time argument is needed: model time lives in the
engine's tick counter.

A plant is a module with the kernels every plant module exports, each taking the plant's
parameter vector p and option flags f (hydrocli.model.plants.detailed, .reduced):
``input_stage(x, u, p, f, h)``, ``limited_input(u_rl, u, p, f, h)``,
``derivatives(x, u_a, p, f, dx)``, ``constrain(x, p, f)``, ``outputs(x, p, f, out)``,
``spool(x, p, f)``, ``regime(x, p, f)``, ``ramp_time(x, u, p, f)`` and
``command_applied(x, p, f)``.  ``for_plant(plant)`` is the integrator of one plant, a
namespace (hydrocli.model.kernels.namespace) holding ``plant`` and ``advance``, compiled over
that module's kernels: the loop calls the plant's own kernels and never branches on which plant
it is.
"""

from __future__ import annotations

import math
import types

import numpy as np
from numba import njit

from hydrocli.model.kernels import namespace
from hydrocli.model.plants import detailed, reduced
from hydrocli.model.plants.state import N_STATE, X

#: the plant modules, by config name (``plant.model``)
PLANTS = {"reduced": reduced, "detailed": detailed}
#: kernels every plant module exports (the plant contract)
KERNELS = ("input_stage", "limited_input", "derivatives", "constrain", "outputs", "spool", "regime",
           "ramp_time", "command_applied")


def _make(plant):
    @njit(cache=True, error_model="numpy")
    def advance(x, u, p, f, T, N, work):
        """Integrate state ``x`` in place from t_k to t_k + T under held command u [V], in N RK4
        substeps.  ``work`` is a (5, 6) scratch array.  Returns False if the state became non-finite."""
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

    return advance


def for_plant(plant) -> types.ModuleType:
    """The integrator of the plant module ``plant``: a namespace with ``plant`` and
    ``advance(x, u, p, f, T, N, work)`` (made once per plant and process)."""
    ns = namespace(__name__, plant.__name__.rsplit(".", 1)[-1])
    if getattr(ns, "advance", None) is None:
        missing = [k for k in KERNELS if not callable(getattr(plant, k, None))]
        if missing:
            raise TypeError(f"{plant.__name__}: not a plant module, it lacks the kernels {missing}")
        ns.plant = plant
        ns.advance = _make(plant)
    return ns


def derivatives(plant, x: np.ndarray, u: float, p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Convenience (tests, offline references): the plant's state derivative as a new array."""
    dx = np.zeros(N_STATE)
    plant.derivatives(np.asarray(x, dtype=np.float64), float(u), p, f, dx)
    return dx


__all__ = ["PLANTS", "KERNELS", "N_STATE", "X", "for_plant", "derivatives"]
