"""``plant.initial: operating_point``: the thesis's simulations start at rest at the reference's
operating point (MODEL.md §5: ch. 4 at PL = 30 bar, ch. 6 at the equilibrium under 1013 N).

At rest (x2 = 0) with the friction balancing nothing (F_ext = 0), for the reference offset r0:

* pressure: PL0 = r0, and the spring holds the piston: x1 = x_s + (A*PL0 + F_offset)/k;
* force (the tracked F_est = k*(x1 - x_s)): x1 = x_s + r0/k, PL0 = (k*(x1 - x_s) - F_offset)/A;
* position: x1 = r0, PL0 = (k*(x1 - x_s) - F_offset)/A.

(The reduced model, eq. 2.3, has no x_s or F_offset.)  The valve is open just enough to feed
the leakage, Ch*PL' = Cv*xv*sqrt(Ps - sgn(xv)*PL0) - Ctp*PL0 = 0, and the valve's input stage
holds it: u_rl = xv/K.
"""

from __future__ import annotations

import math

import numpy as np

from hydrocli.model.params import PlantParams
from hydrocli.model.plants.integrator import N_STATE

QUANTITIES = ("pressure", "force", "position")


def operating_point(P: PlantParams, model: str, quantity: str, r0: float) -> np.ndarray:
    """Plant state [x1, x2, PL, xv, xv', u_rl] at rest at the operating point of r0 (see module doc)."""
    if quantity not in QUANTITIES:
        raise ValueError(f"the operating point is defined for {', '.join(QUANTITIES)} references, "
                         f"got {quantity!r}")
    detailed = model == "detailed"
    x_s = P.x_s if detailed else 0.0
    F_off = P.F_offset if detailed else 0.0
    if quantity == "pressure":
        PL = r0
        x1 = x_s + (P.A * PL + F_off) / P.k
    else:
        x1 = x_s + r0 / P.k if quantity == "force" else r0
        PL = (P.k * (x1 - x_s) - F_off) / P.A
    if abs(PL) >= P.Ps:
        raise ValueError(f"the operating point needs |PL| = {abs(PL):.4g} Pa, beyond the supply pressure "
                         f"{P.Ps:.4g} Pa")
    if detailed and abs(x1) >= P.x_max:
        raise ValueError(f"the operating point x1 = {x1:.4g} m is beyond the stroke limit {P.x_max:g} m")
    s = 1.0 if PL > 0 else (-1.0 if PL < 0 else 0.0)
    xv = P.Ctp * PL / (P.Cv * math.sqrt(P.Ps - s * PL))
    x0 = np.zeros(N_STATE)
    x0[0], x0[2], x0[3], x0[5] = x1, PL, xv, xv / P.K
    return x0
