"""``position_p``: proportional position feedback u = Kp*(r - x1) (MODEL.md §5).

The thesis's closed-loop check (Figs. 2.11-2.15, 2.20-2.23) is "unit negative
feedback" on the LVDT voltage, i.e. Kp = 1/c1 = 1/0.0075 V/m with the
reference given in metres (1 V on the LVDT = 7.5 mm).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
from pydantic import Field

from hydrocli.core.jit import njit
from hydrocli.model.controllers.base import Controller, register
from hydrocli.model.estimators import observe_step
from hydrocli.core.schema import PressureFilterConfig, Strict, VelocityConfig
from hydrocli.core.kernels import Kernel


class PositionPGains(Strict):
    Kp: float = Field(1.0 / 0.0075, gt=0, description="proportional gain [V/m]")


class PositionPConfig(Strict):
    type: Literal["position_p"]
    gains: PositionPGains = Field(default_factory=PositionPGains)
    velocity: VelocityConfig = Field(default_factory=VelocityConfig)
    pressure_filter: PressureFilterConfig = Field(default_factory=PressureFilterConfig)


@njit(cache=True)
def law(Kp, z, r, log, row, c0):
    """u = Kp*(r - x1); the error into log[row, c0]."""
    e = r - z[0]
    log[row, c0] = e
    return Kp * e


class TickArgs(NamedTuple):
    """``tick``'s arrays: the observer's parameters, flags, state and estimates, the log block, the
    column of the law's signal and the gain Kp [V/m]."""

    op: np.ndarray
    of: np.ndarray
    ost: np.ndarray
    z: np.ndarray
    log: np.ndarray
    c0: int
    Kp: float


@njit(cache=True, inline="always")
def tick(k, y, r, r_dot, a):
    """``PositionP.step`` as one kernel (the engine's compiled tick)."""
    log = a.log
    row = k % log.shape[0]
    observe_step(a.op, a.of, a.ost, y, a.z, log, row)
    return law(a.Kp, a.z, r, log, row, a.c0)


@register
class PositionP(Controller):
    name = "position_p"
    Config = PositionPConfig
    quantities = ("position",)
    law_signals = (("position_error", "m", "e = r - x1"),)

    def _law(self, k, z, r, r_dot, log, row):
        return law(float(self.cfg.gains.Kp), z, r, log, row, self._n_obs)

    def _tick_kernel(self):
        return Kernel(__name__, "tick", lambda k0: TickArgs(**self._observer_args(), log=self.log, c0=self._n_obs,
                                                            Kp=float(self.cfg.gains.Kp)))
