"""Fault injection for the sweep tests, installed in each worker by LocalPool(initializer=...).

A point's seed says how it misbehaves (the seed is part of its key, so each is a point of
its own): 101 raises, 102 calls os._exit, 103 SIGKILLs its own worker, 104 hangs, 105
kills its worker while the kernels load (the warm-up's simulate), 106 SIGTERMs its own
worker once its run has been stored (a late SIGTERM: the pool's after the process group's),
107 SIGTERMs its own worker just before its run starts, once per runs folder (the point then
runs on another worker), 108 ends its worker (os._exit) once its run is stored, once per runs
folder (before its worker reports it).
"""

from __future__ import annotations

import os
import signal
import time

RAISE, EXIT, KILL, HANG, WARMUP, LATE_TERM, EARLY_TERM, STORED_EXIT = 101, 102, 103, 104, 105, 106, 107, 108


def install() -> None:
    from hydrocli.run import runner

    execute, simulate = runner.execute, runner.simulate

    def faulty(cfg, root, progress=None, extra_attrs=None, **kw):
        if cfg.seed == RAISE:
            raise RuntimeError("injected fault")
        if cfg.seed == EXIT:
            os._exit(7)
        if cfg.seed == KILL:
            os.kill(os.getpid(), signal.SIGKILL)
        if cfg.seed == HANG:
            time.sleep(600)
        if cfg.seed == EARLY_TERM:
            try:
                os.close(os.open(os.path.join(root, ".early_term"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                os.kill(os.getpid(), signal.SIGTERM)
            except FileExistsError:
                pass
        out = execute(cfg, root, progress, extra_attrs=extra_attrs, **kw)
        if cfg.seed == LATE_TERM:
            os.kill(os.getpid(), signal.SIGTERM)
        if cfg.seed == STORED_EXIT:
            try:
                os.close(os.open(os.path.join(root, ".stored_exit"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                os._exit(8)
            except FileExistsError:
                pass
        return out

    def faulty_simulate(cfg, progress=None):
        if cfg.seed == WARMUP:
            os._exit(9)
        return simulate(cfg, progress)

    runner.execute = faulty
    runner.simulate = faulty_simulate


def dask_plugin():
    """A Dask worker plugin that installs these faults in each worker process (and in each one
    the nanny starts again after a fault killed its worker)."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class Faults(WorkerPlugin):
        def setup(self, worker):
            install()

    return Faults()
