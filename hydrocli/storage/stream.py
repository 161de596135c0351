"""The hand-over between the loop and the run file: on a rig a writer thread (ECOSYSTEM.md:
keep h5py out of a real-time loop thread); in a simulation the hand-over itself.

The engine fills a preallocated buffer (``acquire``) with the rows of a block and hands
it over (``submit``); the writer thread appends it to the ``writer.RunWriter``, then gives
the buffer back.  A pool of ``POOL`` buffers bounds the memory whatever the run's
duration; if the disk is slower than the loop for longer than the pool lasts, ``acquire``
waits.  A simulation's loop thread holds the GIL, so a thread would overlap nothing and
cost its hand-offs: there ``submit`` appends (``threaded=False``, one buffer), inside the
engine's critical section, so a signal waits for the end of the append.

A storage error (full disk, a file-size limit, a folder gone read-only) does not lose the
run: the file so far is copied to a fresh run in ``folders.fallback_root()`` and the rows
go on there (``moved_to`` and ``storage_error`` say so).  Only when that fails too does
``submit`` raise ``StorageError``, which ends the run as failed with the rows stored.
"""

from __future__ import annotations

import queue
import shutil
import signal as _signal
import threading
from pathlib import Path

import numpy as np

from hydrocli.storage import folders
from hydrocli.storage.names import os_reason
from hydrocli.storage.writer import RunWriter

POOL = 4
#: rows copied at a time when a run is moved to the fallback folder
_MOVE_ROWS = 65536


class StorageError(OSError):
    """The run file and its fallback both failed: the run cannot be stored any further."""


class FileSink:
    """``threaded=False`` (a simulation: its loop thread holds the GIL, so a writer thread
    overlaps nothing and costs its hand-offs) appends in ``submit`` itself, which the engine
    calls in its critical section (signals wait for the end of the append)."""

    def __init__(self, writer: RunWriter, n_cols: int, block: int, pool: int = POOL,
                 threaded: bool = True):
        self.writer = writer
        self.block = block
        self.threaded = threaded
        self.n_cols = n_cols
        self._free: queue.Queue = queue.Queue()
        for _ in range(pool if threaded else 0):
            self._free.put(np.empty((block, n_cols)))
        self._todo: queue.Queue = queue.Queue()
        self.error: BaseException | None = None  # the fallback failed too: nothing more is stored
        self.storage_error: str = ""             # the first storage error (the run moved)
        self.moved_from: Path | None = None
        self._thread = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="hydroservo-writer", daemon=True)
            self._thread.start()

    # ---- the loop thread's side
    def acquire(self) -> np.ndarray:
        """A buffer for one block's rows.  Threaded: one of the pool's, given back once written.
        Not threaded: a fresh one laid out by column (each signal's samples contiguous), handed
        over to the writer for good, so it keeps the columns as they are instead of copying
        them out of a row-major buffer (a 10-s simulation's 2.9 MB)."""
        if self.threaded:
            return self._free.get()
        return np.empty((self.n_cols, self.block)).T

    def submit(self, buf: np.ndarray, m: int) -> None:
        if self.error is not None:
            if self.threaded:
                self._free.put(buf)
            raise StorageError(f"storing the run failed ({self.error})")
        if self.threaded:
            self._todo.put((buf, m))
            return
        try:
            self._append(buf[:m], owned=True)
        except BaseException as exc:  # noqa: BLE001 - the run ends failed with the rows stored so far
            self.error = exc
            raise StorageError(f"storing the run failed ({exc})") from None

    def close(self) -> None:
        """Wait until every row handed over is written."""
        if self._thread is not None:
            self._todo.put(None)
            self._thread.join()

    # ---- the writer thread
    def _run(self) -> None:
        if hasattr(_signal, "pthread_sigmask"):  # signals are the main thread's business
            _signal.pthread_sigmask(_signal.SIG_BLOCK, {_signal.SIGINT, _signal.SIGTERM})
        while True:
            item = self._todo.get()
            if item is None:
                return
            buf, m = item
            try:
                if self.error is None:
                    self._append(buf[:m])
            except BaseException as exc:  # noqa: BLE001 - reported through submit
                self.error = exc
            finally:
                self._free.put(buf)

    def _append(self, rows: np.ndarray, owned: bool = False) -> None:
        try:
            self.writer.append(rows, owned=owned)
        except (OSError, RuntimeError) as exc:  # h5py reports some write failures as RuntimeError
            if self.moved_from is not None:
                raise
            self.storage_error = f"{self.writer.path}: {os_reason(exc) if isinstance(exc, OSError) else exc}"
            self._move()
            self.writer.append(rows, owned=owned)

    def _move(self) -> None:
        """Copy the run so far into a fresh run folder under the fallback root; go on there."""
        old = self.writer
        run_id, staging = folders.stage(folders.fallback_root(), "", run_id=old.dir.name)
        new = RunWriter(staging, old.attrs, old.specs, old.plant_params, tables=old.tables,
                              compress=old.compress, durable=old.durable, keep=old.keep)
        try:
            for a in range(0, old.rows, _MOVE_ROWS):
                new.append(old.read_rows(a, min(old.rows, a + _MOVE_ROWS)))
            new.moved(folders.publish(staging, run_id))
        except BaseException:
            new.discard()
            raise
        self.writer, self.moved_from = new, old.dir
        try:
            old.close_stream()
        except Exception:  # noqa: BLE001 - the old disk is the one that failed
            pass
        old.release()
        shutil.rmtree(old.dir, ignore_errors=True)  # every row is in the new place
