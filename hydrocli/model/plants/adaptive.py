"""``substeps: auto``: RK4 substeps refined where the fixed-N scheme loses its order.

The plant is not stiff (largest eigenvalue about 507 1/s, |lambda|*h = 0.17 at h = T/3), so a few
equal RK4 substeps per period are accurate wherever the right-hand side is smooth.  The error
of fixed N (MODEL.md §3) comes from three places, where it is first order in h:

* steps that cross a discontinuity: a friction branch (stick, breakaway, Stribeck edge,
  velocity reversal), the spool clamp, the orifice's sgn(xv), the sqrt guard, the flow limit;
* steps that end on a constraint projected after every substep (the stroke limit, the
  pressure clamp): a piston held on its stop;
* the rate limiter's ramp toward a new command, which substeps hold piecewise constant.

So, per period T with the command u held:

1. the ramp, tau = |u - u_rl| / R (``plant.ramp_time``; none if shorter than T/max), is
   one piece, always error-checked (step 3);
2. the rest of the period is ``base`` equal pieces, each one RK4 step of the fixed-N
   integrator (``integrator.advance(x, u, p, f, h, 1, work)``: the same input stage, RK4
   and constraints as fixed N, no copy);
3. a piece whose two ends have different branch codes (``plant.regime``), or that ends on
   a constraint (bit 0 of the code), is redone from its start in m = 2, 4, 8, ... equal parts
   until two successive results differ by at most ``tol`` in every state (scaled by the
   plant's ranges; the difference estimates the error of the finer one, the scheme being
   first order there) or the parts reach T/``max``.

With no ramp and no refinement this is fixed N = base, bit for bit (tests/test_substeps.py).
The kernels are generic over the plant: ``for_plant(plant).advance`` (hydrocli.core.kernels.variant).
``substeps_used`` (logged per tick) counts every RK4 step computed over the period,
rejected attempts included, so its mean compares directly with a fixed N.
"""

from __future__ import annotations

import sys

import numpy as np

from hydrocli.core.kernels import generic, variant
from hydrocli.model.layout import layout, pack
from hydrocli.model.plants import integrator

#: what the kernels here are generic over (hydrocli.core.kernels.variant binds it per plant)
GENERIC = ("plant",)
#: the plant module of a variant (None here: call the kernels of ``for_plant(plant)``)
plant = None

#: the per-tick signal a backend running auto logs (name, unit, description)
SIGNAL = ("substeps_used", "1", "RK4 substeps computed over t_k..t_k+1 by substeps: auto, "
          "refinements and rejected attempts included")

#: settings vector of ``advance``
AP = layout("AutoParams", ("base", "max", "tol", "scale_x1", "scale_x2", "scale_PL", "scale_xv"))


def settings(base: int, max_substeps: int, tol: float, params) -> np.ndarray:
    """The settings vector: base substeps, the finest grid T/max, the tolerance and the state
    scales it is relative to (stroke x_max [m], no-load speed Q_max/A [m/s], supply pressure
    Ps [Pa], spool stroke xv_max [m], from the PlantParams ``params``)."""
    return pack(AP, {"base": base, "max": max_substeps, "tol": tol, "scale_x1": params.x_max,
                     "scale_x2": params.Q_max / params.A, "scale_PL": params.Ps,
                     "scale_xv": params.xv_max})


def for_plant(plant_module):
    """This module's kernels compiled for the plant module (``advance``)."""
    return variant(sys.modules[__name__], plant=plant_module)


@generic(cache=True, error_model="numpy")
def _piece(x, u, p, f, h, check, r0, ap, finest, work, start, coarse):
    """Integrate x over one piece of length h [s]: one RK4 step, redone in 2, 4, ... equal parts
    (at most ``finest``) while two successive results differ by more than tol, when ``check``
    or when the step crossed a branch (r0: the branch code at its start) or ended on a
    constraint.  Returns (RK4 steps computed, negated if the state became non-finite; the
    branch code at the end)."""
    n = x.shape[0]
    for i in range(n):
        start[i] = x[i]
    if not integrator.advance(x, u, p, f, h, 1, work):
        return -1, r0
    used = 1
    r1 = plant.regime(x, p, f)
    if not check and r1 == r0 and not r1 & 1:
        return used, r1
    tol = ap[AP.tol]
    m = 2
    while m <= finest:
        for i in range(n):
            coarse[i] = x[i]
            x[i] = start[i]
        ok = integrator.advance(x, u, p, f, h, m, work)
        used += m
        if not ok:
            return -used, r0
        err = max(abs(x[0] - coarse[0]) / ap[AP.scale_x1], abs(x[1] - coarse[1]) / ap[AP.scale_x2],
                  abs(x[2] - coarse[2]) / ap[AP.scale_PL], abs(x[3] - coarse[3]) / ap[AP.scale_xv])
        if err <= tol:
            break
        m *= 2
    return used, plant.regime(x, p, f)


@generic(cache=True, error_model="numpy")
def advance(x, u, p, f, T, ap, work, start, coarse):
    """Integrate x in place from t_k to t_k + T under the held command u [V] (see the module
    docstring).  ``work`` is the integrator's (5, 6) scratch, ``start`` and ``coarse`` two
    6-vectors.  Returns the number of RK4 steps computed, negated if the state became
    non-finite."""
    base = int(ap[AP.base])
    finest = max(int(ap[AP.max]) // base, 1)
    used = 0
    r = plant.regime(x, p, f)
    # the input stage's ramp toward u (rate limiter) first, as one always-checked piece
    tau = min(plant.ramp_time(x, u, p, f), T)
    if tau * ap[AP.max] < T:  # shorter than the finest piece: nothing to resolve
        tau = 0.0
    if tau > 0.0:
        n, r = _piece(x, u, p, f, tau, True, r, ap, int(ap[AP.max]), work, start, coarse)
        if n < 0:
            return n
        used += n
    if tau < T:
        h0 = (T - tau) / base if tau > 0.0 else T / base
        for _ in range(base):
            n, r = _piece(x, u, p, f, h0, False, r, ap, finest, work, start, coarse)
            if n < 0:
                return n - used
            used += n
    return used
