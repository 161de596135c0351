"""The layouts every plant shares: its state vector and its derived outputs (MODEL.md §2).

    X    [x1 m, x2 m/s, PL Pa, xv m, xv' m/s, u_rl V]   the state (``reduced`` names them
         x1..x4 in eq. 2.3; its u_rl slot holds the command applied, it has no rate limiter)
    OUT  [friction Ff N, force F = A*PL - Ff N, flow Q m^3/s, spring force N]
"""

from __future__ import annotations

from hydrocli.model.layout import layout

#: plant state (MODEL.md §2.1/§2.2)
X = layout("PlantState", ("x1", "x2", "PL", "xv", "xv_dot", "u_rl"))
N_STATE = len(X)
#: a plant's derived signals (``outputs``)
OUT = layout("PlantOutputs", ("friction", "force", "flow", "spring"))
N_OUT = len(OUT)
