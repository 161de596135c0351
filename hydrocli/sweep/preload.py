"""What the local pool's fork server (hydrocli.sweep.server) does once, for every worker it
forks: importing this module imports the workers' modules (the package's run, storage and
judge, numba, h5py), sets up numba's typing and target contexts (``executors.start_numba``)
and loads the judge's fit kernels on a small design (``load_fit_kernels``), with the
collector paused and what was made frozen (as the CLI's start-up, hydrocli.run.lifecycle).
It also sets the allocator's thresholds the workers inherit (hydrocli.core.memory: a
point's large blocks reuse the last point's pages), and loads the kernels of the sweep's base
config when the command line names it (``warm_target``; hydrocli.sweep.server.start).  A
worker forked from the server has all of that already; a point of another kind of experiment
loads its kernels first (``executors.warm_up``).

First of all it has the kernel SIGKILL the server when the process that started it dies
(``PR_SET_PDEATHSIG``): the workers hold the server's "alive" pipe open, so a sweep killed
with SIGKILL would otherwise leave the server, and its workers running their points to the
end; the workers die with the server (their own parent death signal).

Only the fork server imports it.  It never raises: the server must come up whatever happens
here (a worker then does what is missing with its first point).
"""

import gc
import os
from pathlib import Path

from hydrocli.sweep import server

server.die_with_parent()  # (if the parent is already gone, the server ends by itself: nothing holds its pipe yet)
server.ignore_sigterm()  # (a SIGTERM to the process group would take the workers' runs along: see there)
gc.disable()
try:  # (the workers inherit it: a point's blocks reuse the last one's pages, hydrocli.core.memory)
    from hydrocli.core.memory import keep_freed_memory

    keep_freed_memory()
except Exception:  # noqa: BLE001 - see the module docstring
    pass
try:
    import numpy as np

    from hydrocli import storage
    from hydrocli.judge import tracking_metrics
    from hydrocli.sweep import executors
    from hydrocli.sweep import spec as sweep_spec

    import numpy.fft  # noqa: F401 - (numpy loads it on first use: a point's verdict)

    # (the store's face loads their modules, and h5py, on first use)
    _ = (storage.DeferredWriter, storage.RunWriter, storage.FileSink)
except Exception:  # noqa: BLE001 - see the module docstring
    executors = None


def load_fit_kernels() -> None:
    """The compiled kernels a point's metrics and verdict use (the harmonic design's columns,
    its Gram matrix, the fits' coefficients and residuals) and the libm probe, on 64 samples."""
    t = np.arange(64) * 1e-3
    y = np.sin(2.0 * np.pi * t)
    tracking_metrics.harmonic_fit(t, 1.0, 2).residuals([y, y])
    tracking_metrics.fit_sinusoids(t, [y, y], 1.0)


def warm_target(target: str) -> None:
    """Load the kernels of the sweep's base config (its file, or the config of a sweep file,
    with the sweep file's fixed overrides): the kind of experiment the points usually are
    (``executors.warm_up``, recorded in the set the workers inherit).  A target that does not
    load is left to the points (a worker warms up on its first point's config)."""
    executors.warm_up(sweep_spec.base_config(Path(target)), executors.WARM)


if executors is not None:
    try:
        executors.start_numba()
        load_fit_kernels()
    except Exception:  # noqa: BLE001 - see the module docstring
        pass
    _target = os.environ.pop(server.TARGET_ENV, None)
    if _target:
        try:
            warm_target(_target)
        except Exception:  # noqa: BLE001 - see the module docstring
            pass
gc.freeze()
gc.enable()
