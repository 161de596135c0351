"""A Dask worker plugin of the sweep's Dask executor (imported only where Dask is installed)."""

from __future__ import annotations

import signal
import threading

from distributed.diagnostics.plugin import WorkerPlugin


class IgnoreSigint(WorkerPlugin):
    """The worker process ignores SIGINT: a local cluster's workers share the terminal's process
    group, and asyncio's runner in each turned a Ctrl-C into a KeyboardInterrupt and a traceback;
    the sweep's own process takes the Ctrl-C, cancels the points and closes the cluster."""

    def setup(self, worker) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
