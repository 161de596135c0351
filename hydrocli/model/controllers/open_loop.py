"""``open_loop``: u = r, the reference voltage (MODEL.md §5; thesis Figs. 2.6-2.10, 2.16-2.19)."""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
from pydantic import Field

from hydrocli.core.jit import njit
from hydrocli.model.controllers.base import Controller, register
from hydrocli.model.estimators import observe_step
from hydrocli.core.schema import Strict, VelocityConfig
from hydrocli.core.kernels import Kernel


class OpenLoopConfig(Strict):
    """u = r uses no estimate; the velocity estimate is still logged (``velocity_estimate``).
    A pressure filter would change nothing, so it is not an option here."""

    type: Literal["open_loop"]
    velocity: VelocityConfig = Field(default_factory=VelocityConfig)


class TickArgs(NamedTuple):
    """``tick``'s arrays: the observer's parameters, flags, state and estimates, the log block."""

    op: np.ndarray
    of: np.ndarray
    ost: np.ndarray
    z: np.ndarray
    log: np.ndarray


@njit(cache=True, inline="always")
def tick(k, y, r, r_dot, a):
    """``OpenLoop.step`` as one kernel (the engine's compiled tick): the estimates logged, u = r."""
    observe_step(a.op, a.of, a.ost, y, a.z, a.log, k % a.log.shape[0])
    return r


@register
class OpenLoop(Controller):
    name = "open_loop"
    Config = OpenLoopConfig
    quantities = ("voltage",)

    def _law(self, k, z, r, r_dot, log, row):
        return r

    def _tick_kernel(self):
        return Kernel(__name__, "tick", lambda k0: TickArgs(**self._observer_args(), log=self.log))
