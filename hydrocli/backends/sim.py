"""``sim`` backend: the plant integrated in model time (MODEL.md §3), sensors per §2.5.

``sample`` measures the state at t_k through the sensor model (or ideally when
sensors are off), ``advance`` integrates to t_k+1 with RK4 in N substeps under
the held command.  The true states, the friction and force, and the measured
channels are recorded every tick.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hydrocli.plants import integrator
from hydrocli.sensors import measure

SIGNALS = (
    ("position", "m", "x1: piston position"),
    ("velocity", "m/s", "x2: piston velocity"),
    ("load_pressure", "Pa", "x3: load pressure PL = P1 - P2"),
    ("valve_position", "m", "x4: spool displacement xv (clipped to the spool stroke)"),
    ("command_applied", "V", "u_a: command after rate limiter and amplifier saturation"),
    ("friction", "N", "Ff: friction force on the piston"),
    ("force", "N", "F = PL*A - Ff: actuator output force"),
    ("flow", "m^3/s", "Q: load flow through the valve"),
    ("position_measured", "m", "x1 as measured by the LVDT channel"),
    ("load_pressure_measured", "Pa", "PL as measured by the pressure channel"),
    ("valve_position_measured", "m", "xv as measured by the valve channel"),
)


@njit(cache=True)
def _sample(model, x, p, cal, noise, y):
    y[0] = measure(x[0], cal, noise, 0)
    y[1] = measure(x[2], cal, noise, 1)
    y[2] = measure(integrator.spool(model, x, p), cal, noise, 2)
    y[3] = x[1]


@njit(cache=True)
def _record(model, x, p, y, u_applied, aux, row):
    integrator.outputs(model, x, p, aux)
    row[0] = x[0]
    row[1] = x[1]
    row[2] = x[2]
    row[3] = integrator.spool(model, x, p)
    row[4] = u_applied
    row[5] = aux[0]
    row[6] = aux[1]
    row[7] = aux[2]
    row[8] = y[0]
    row[9] = y[1]
    row[10] = y[2]


@njit(cache=True)
def _applied(model, x, u, usat):
    """The command the valve sees at t_k: the rate limiter's state, saturated (detailed)."""
    if model == 1:
        return min(max(x[5], -usat), usat)
    return u


class SimBackend:
    signals = SIGNALS
    kind = "sim"

    def __init__(self, model: int, p: np.ndarray, x0: np.ndarray, T: float, substeps: int,
                 cal: np.ndarray, noise: np.ndarray, u_sat: float):
        self.model = model
        self.p = p
        self.x = np.array(x0, dtype=np.float64)
        self.T = float(T)
        self.N = int(substeps)
        self.cal = cal
        self.noise = noise
        self.u_sat = float(u_sat)
        self.u = 0.0
        self.y = np.zeros(4)
        self.aux = np.zeros(4)
        self.work = np.zeros((5, integrator.N_STATE))

    def sample(self, k: int) -> np.ndarray:
        _sample(self.model, self.x, self.p, self.cal, self.noise[k], self.y)
        return self.y

    def record(self, row: np.ndarray) -> None:
        ua = _applied(self.model, self.x, self.u, self.u_sat)
        _record(self.model, self.x, self.p, self.y, ua, self.aux, row)

    def apply(self, u: float) -> None:
        self.u = u

    def advance(self) -> str | None:
        if integrator.advance(self.model, self.x, self.u, self.p, self.T, self.N, self.work):
            return None
        return "plant state became non-finite (diverged)"

    def stop(self) -> None:
        self.u = 0.0
