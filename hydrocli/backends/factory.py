"""The backend of an experiment config: ``make(cfg, P, x0)`` (used by hydrocli.run.runner.build).

Building opens nothing: a ``daq`` backend opens its device in ``begin`` (so
``hydroservo validate`` never touches a rig).
"""

from __future__ import annotations

import numpy as np

from hydrocli.model import sensors as _sensors

#: a sim run is declared diverged when |x1| or |PL| exceeds this multiple of x_max or Ps
DIVERGENCE_FACTOR = 10.0


def make(cfg, P, x0: np.ndarray):
    """The backend named by ``cfg.backend.type``; ``P`` the plant parameters, ``x0`` the sim's state at t = 0."""
    if cfg.backend.type == "daq":
        from hydrocli.backends.daq import DaqBackend
        from hydrocli.backends.drivers import make_driver

        return DaqBackend(cfg.backend, cfg.T, make_driver(cfg))
    from hydrocli.backends.sim import SimBackend
    from hydrocli.model.plants import PLANTS, adaptive, pack

    chans = cfg.sensors.channels()
    enabled = cfg.sensors.enabled
    sa = cfg.substeps_auto  # substeps: auto (None for a fixed N)
    p, f = pack(cfg.plant.model, P, cfg.plant.valve, cfg.plant.spring)
    return SimBackend(
        PLANTS[cfg.plant.model], p, f, x0, cfg.T, sa.base if sa else cfg.substeps, _sensors.pack(chans, enabled),
        _sensors.NoiseStream(chans, enabled, cfg.seed),
        bounds=(DIVERGENCE_FACTOR * P.x_max, DIVERGENCE_FACTOR * P.Ps),
        auto=adaptive.settings(sa.base, sa.max, sa.tol, P) if sa else None)
