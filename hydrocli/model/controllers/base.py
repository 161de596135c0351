"""What every controller is: a registered name, a config section, and a step.

A controller owns the estimator chain it reads through (``Observer``: velocity
by LPD + median or the true velocity, pressure optionally low-passed), so the
engine hands it only the raw measurement ``y = [x1 m, PL Pa, xv m, v_true m/s]``
and the reference (r, r') at tick k.  ``step`` returns the command u [V] and
writes its internals into row k of its log (``begin``), named by ``self.signals``.

Subclasses set ``name``, ``Config`` (a pydantic model with ``type: Literal[name]``),
``quantities`` (reference quantities they track) and implement ``_law``.

The engine's compiled tick (hydrocli.run.engine.ticks) asks ``tick_kernel()`` for a numba kernel
``step(k, y, r, r_dot, a)`` that is this ``step`` (``a``: the controller's NamedTuple of arrays,
built by keyword): the same kernels, one compiled call.  A
subclass provides it in ``_tick_kernel``; where ``step`` or ``_law`` is not the one its class
was defined with (a subclass or a test replaced it), there is none and the interpreter runs
``step`` itself.
"""

from __future__ import annotations

import importlib
from typing import ClassVar

import numpy as np

from hydrocli.core.kernels import SIGNATURES
from hydrocli.model.estimators import Observer, ObserverConfig
from hydrocli.model.layout import PartSpec
from hydrocli.model.params import PlantParams

REGISTRY: dict[str, type["Controller"]] = {}


def register(cls: type["Controller"]) -> type["Controller"]:
    REGISTRY[cls.name] = cls
    return cls


class Controller:
    #: (step, _law) as the class was defined (``tick_kernel`` compiles exactly these)
    _as_defined: ClassVar[tuple] = ()
    name: ClassVar[str]
    Config: ClassVar[type]
    quantities: ClassVar[tuple[str, ...]]
    #: (name, unit, description) of the controller's own logged internals
    law_signals: ClassVar[tuple[tuple[str, str, str], ...]] = ()
    #: the layouts of the law's float parameters, int64 option flags and state (None: none)
    params_layout: ClassVar = None
    flags_layout: ClassVar = None
    state_layout: ClassVar = None

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls._as_defined = (cls.step, cls._law)

    def __init__(self, cfg, plant: PlantParams, T: float, quantity: str | None = None):
        self.cfg = cfg
        self.plant = plant
        self.T = T
        #: the reference quantity tracked (config reference.quantity)
        self.quantity = quantity or type(self).quantities[0]
        vel = getattr(cfg, "velocity", None)
        pf = getattr(cfg, "pressure_filter", None)
        ocfg = ObserverConfig(
            velocity=vel.estimator if vel else "lpd",
            cutoff=vel.cutoff if vel else 70.0,
            median=vel.median if vel else True,
            pressure_filter=pf.enabled if pf else False,
            pressure_cutoff=pf.cutoff if pf else 10.0,
            model=self._observer_model(),
            position_noise=vel.observer.position_noise if vel else 2.0e-5,
            force_walk=vel.observer.force_walk if vel else 1.0e3,
            force_input=vel.observer.force_input if vel else "measured",
            output_cutoff=(vel.cutoff if vel.observer.output_cutoff is None else vel.observer.output_cutoff)
            if vel else 0.0,
            output_order=vel.observer.output_order if vel else 1,
            acceleration_cutoff=vel.observer.acceleration_cutoff if vel else 0.0,
        )
        self.observer = Observer(ocfg, T)
        self.signals = Observer.signals + tuple(self.law_signal_specs())
        self.log = np.full((1, len(self.signals)), np.nan)
        self._last = 0
        self._n_obs = len(Observer.signals)

    def _observer_model(self) -> tuple[float, float, float, float]:
        """(m kg, k N/m, A m^2, x_s m) the Kalman observer is designed from: the plant's values,
        unless the controller has its own model (backstepping)."""
        P = self.plant
        return (P.m, P.k, P.A, P.x_s)

    def law_signal_specs(self) -> tuple[tuple[str, str, str], ...]:
        """The law's logged internals; a subclass may make them depend on its config."""
        return type(self).law_signals

    def closed_loop(self, reference, n_ticks: int, substeps: int, command_limit: float):
        """The controller's continuous-time dynamics for the sim backend to integrate with the
        plant (``controller.timing: continuous``), or None: the law runs once per tick (sampled)."""
        return None

    def begin(self, n_ticks: int) -> np.ndarray:
        """Allocate the log of internals, one row per tick (the engine calls this once)."""
        self.log = np.full((n_ticks, len(self.signals)), np.nan)
        return self.log

    @property
    def out(self) -> np.ndarray:
        """The internals logged by the last step."""
        return self.log[self._last]

    def init(self, y: np.ndarray) -> None:
        """Bumpless start from the first measurement."""
        self.observer.init(y)

    def step(self, k: int, y: np.ndarray, r: float, r_dot: float) -> float:
        """u_k [V] from the measurement y at t_k and the reference (r, r'); logs row
        k mod len(log): the engine hands out a block of rows and drains it before it wraps
        (row 0 when ``begin`` was not called, for standalone use; k still counts time)."""
        row = k % self.log.shape[0]
        self._last = row
        z = self.observer.step(y, self.log, row)
        return self._law(k, z, r, r_dot, self.log, row)

    def spec(self) -> PartSpec:
        """This controller's part spec: its layouts, its logged columns and its step kernel
        (none where the interpreter runs ``step``)."""
        k = self.tick_kernel()
        kernels = {} if k is None else {"step": getattr(importlib.import_module(k.module), k.name)}
        return PartSpec(name=self.name, params=self.params_layout, flags=self.flags_layout,
                        state=self.state_layout, log=self.signals, kernels=kernels,
                        signatures={"step": SIGNATURES["step"]})

    def tick_kernel(self):
        """This ``step`` as a hydrocli.core.kernels.Kernel for the engine's compiled tick, or None."""
        cls = type(self)
        if (cls.step, cls._law) != cls._as_defined:
            return None
        return self._tick_kernel()

    def _tick_kernel(self):
        """The subclass's Kernel (None: the interpreter runs ``step``)."""
        return None

    def _observer_args(self) -> dict:
        """The observer's arrays by name (op, of, ost, z), fields of a controller's tick arguments."""
        ob = self.observer
        return dict(op=ob.params, of=ob.flags, ost=ob.state, z=ob.z)

    def _law(self, k: int, z: np.ndarray, r: float, r_dot: float, log: np.ndarray, row: int) -> float:
        """u_k from the estimates z at tick k; write the law's internals to log[row, n_obs:]."""
        raise NotImplementedError  # every registered subclass implements it (contract test)
