"""``open_loop``: u = r, the reference voltage (MODEL.md §5; thesis Figs. 2.6-2.10, 2.16-2.19)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from hydrocli.controllers.base import Controller, register
from hydrocli.schema import Strict, VelocityConfig


class OpenLoopConfig(Strict):
    """u = r uses no estimate; the velocity estimate is still logged (``velocity_estimate``).
    A pressure filter would change nothing, so it is not an option here."""

    type: Literal["open_loop"]
    velocity: VelocityConfig = Field(default_factory=VelocityConfig)


@register
class OpenLoop(Controller):
    name = "open_loop"
    Config = OpenLoopConfig
    quantities = ("voltage",)

    def _law(self, k, z, r, r_dot, log, row):
        return r
