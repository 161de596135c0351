"""``position_p``: proportional position feedback u = Kp*(r - x1) (MODEL.md §5).

The thesis's closed-loop check (Figs. 2.11-2.15, 2.20-2.23) is "unit negative
feedback" on the LVDT voltage, i.e. Kp = 1/c1 = 1/0.0075 V/m with the
reference given in metres (1 V on the LVDT = 7.5 mm).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from hydrocli.controllers.base import Controller, register
from hydrocli.schema import PressureFilterConfig, Strict, VelocityConfig


class PositionPGains(Strict):
    Kp: float = Field(1.0 / 0.0075, gt=0, description="proportional gain [V/m]")


class PositionPConfig(Strict):
    type: Literal["position_p"]
    gains: PositionPGains = Field(default_factory=PositionPGains)
    velocity: VelocityConfig = Field(default_factory=VelocityConfig)
    pressure_filter: PressureFilterConfig = Field(default_factory=PressureFilterConfig)


@register
class PositionP(Controller):
    name = "position_p"
    Config = PositionPConfig
    quantities = ("position",)
    law_signals = (("position_error", "m", "e = r - x1"),)

    def _law(self, k, z, r, r_dot, log, row):
        e = r - z[0]
        log[row, self._n_obs] = e
        return self.cfg.gains.Kp * e
