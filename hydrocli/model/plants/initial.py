"""The plant's state at t = 0 (config ``plant.initial``), for the sim backend and the virtual rig.

``equilibrium``: at rest with PL = 0 and xv = 0; the detailed plant's piston where the linear
spring balances the force offset (x1 = x_s + F_offset/k, Fig. 2.4), or clear of a contact
spring (x1 = min(0, x_s)).  ``operating_point``: at rest at the reference's operating point
(hydrocli.model.plants.operating_point, MODEL.md §5).  An explicit state gives x1 [m], x2 [m/s],
PL [Pa] and xv [m]; the other states start at 0.
"""

from __future__ import annotations

import numpy as np

from hydrocli.model.params import PlantParams
from hydrocli.model.plants.integrator import N_STATE
from hydrocli.model.plants.operating_point import operating_point


def initial_state(cfg, P: PlantParams) -> np.ndarray:
    """The state vector (hydrocli.model.plants.integrator.N_STATE) at t = 0 for an experiment
    config ``cfg`` (its ``plant`` and ``reference`` sections) on the plant parameters ``P``."""
    x0 = np.zeros(N_STATE)
    init = cfg.plant.initial
    if init == "operating_point":
        return operating_point(P, cfg.plant.model, cfg.reference.quantity, cfg.reference.offset)
    if init == "equilibrium":
        if cfg.plant.model == "detailed":
            if cfg.plant.spring == "linear" and P.k > 0:
                x0[0] = P.x_s + P.F_offset / P.k
            else:
                x0[0] = min(0.0, P.x_s)
        return x0
    x0[0], x0[1], x0[2], x0[3] = init.position, init.velocity, init.load_pressure, init.valve_position
    return x0


__all__ = ["initial_state"]
