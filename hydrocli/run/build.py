"""The build step of a run: from a validated config to its parts, touching nothing on disk.

``build(cfg)`` makes the backend (hydrocli.backends.registry: whichever ``backend.type``
names, with its traits), the controller (hydrocli.model.controllers.REGISTRY) and the
reference r(t) (hydrocli.model.references); a controller with continuous timing closes the
loop inside the backend (MODEL.md §5).  Building opens no device: a rig's opens in the
loop (``begin``), so ``hydroservo validate`` can build any config.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hydrocli.backends import registry
from hydrocli.config import ConfigError, ExperimentConfig
from hydrocli.model.controllers import REGISTRY
from hydrocli.model.params import PlantParams
from hydrocli.model.references import Reference
from hydrocli.run import lifecycle


def reference(cfg: ExperimentConfig) -> Reference:
    """The reference r(t) of the config's ``reference`` section over ``duration``."""
    rc = cfg.reference
    table = cfg.table if rc.kind == "table" else ()  # read once, at validation
    return Reference(kind=rc.kind, quantity=rc.quantity, offset=rc.offset, amplitude=rc.amplitude,
                     frequency=rc.frequency, frequency_end=rc.frequency_end, phase=rc.phase,
                     duration=cfg.duration, table=table)


@dataclass
class Experiment:
    cfg: ExperimentConfig
    params: PlantParams
    backend: object
    controller: object
    ref: Reference
    ref_unit: str
    #: how the backend's runs are run and stored (durability, laziness, hand-over block, sink)
    traits: registry.Traits

    def reference_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(r, r') at the times t [s] (the engine asks one block at a time), read-only arrays.

        The same reference at the same times gives the same arrays, so a process that runs
        many points (a sweep's worker: points differing in a seed or a gain) evaluates each
        block once: the values are remembered by the reference (a frozen, hashable value)
        and the times' bytes, the same floats ``evaluate`` would compute again."""
        t = np.asarray(t, dtype=np.float64)
        key = (self.ref, t.tobytes())
        hit = _REF_CACHE.get(key)
        if hit is None:
            if len(_REF_CACHE) >= _REF_CACHE_MAX:
                _REF_CACHE.clear()
            r, rd = self.ref.evaluate(t)
            r, rd = np.array(r, dtype=np.float64), np.array(rd, dtype=np.float64)
            r.setflags(write=False)
            rd.setflags(write=False)
            hit = _REF_CACHE[key] = (r, rd)
        return hit


#: (reference, times' bytes) -> (r, r'): blocks of the references a process has run (bounded)
_REF_CACHE: dict = {}
_REF_CACHE_MAX = 64


def build(cfg: ExperimentConfig) -> Experiment:
    """The experiment's parts; ``ConfigError`` for what only building can check (a controller's
    parameters)."""
    lifecycle.resume_when_numba_compiles()  # (a CLI process, collector paused: hydrocli.run.lifecycle)
    P = cfg.plant.parameters()
    entry = registry.get(cfg.backend.type)
    backend = entry.factory(cfg, P)
    ctl_cls = REGISTRY[cfg.controller.type]
    try:
        controller = ctl_cls(cfg.controller, P, cfg.T, cfg.reference.quantity)
    except ValueError as exc:
        raise ConfigError(f"controller: {exc}") from None
    ref = reference(cfg)
    loop = controller.closed_loop(ref, cfg.n_ticks, cfg.substeps, cfg.command_limit)
    if loop is not None:  # controller.timing: continuous
        backend.close_loop(loop)
    return Experiment(cfg, P, backend, controller, ref, ref.unit, entry.traits)


__all__ = ["build", "reference", "Experiment"]
