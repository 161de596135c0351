"""A run held in memory until its end, stored as an ordinary run file only if asked then.

``DeferredWriter`` has the face of ``writer.RunWriter`` that the pipeline uses (``append``,
``rows``, ``tail``, ``close_stream``, ``finish``, ``discard``, ``release``, ``attrs``): the
hand-over (``stream.FileSink``) appends the loop's blocks to it, the judge reads them with
``tail``, and ``finish`` asks ``decide(final attrs)`` whether the run is kept.  A kept run is
written exactly as ``RunWriter`` writes a short simulation (a staging folder, the start
sidecar, ``publish``, then the final file from the rows in memory): the same file, bit for
bit in its signals, attributes and metrics, as the run would have had without deferral.  A
run that is not kept touches no file at all; ``finish`` returns None and the rows stay in
``signals`` (name -> array) for the caller (a sweep's checksum and preview).

The start attributes are made when the run is kept (``start(run_id)``): a run that is not
kept spends nothing on its config text.  Only a run whose rows fit in memory is deferred
(the caller's choice: a simulation of at most the metrics window).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Callable

import numpy as np

from hydrocli.storage import folders
from hydrocli.storage.names import StoreError, os_reason
from hydrocli.storage.writer import RunWriter, _columns


class DeferredWriter:
    """The rows of a run in memory; a run file at ``finish`` only when ``decide`` says so."""

    def __init__(self, root: Path, name: str, attrs: dict, specs, plant_params: dict,
                 start: Callable[[str], dict], decide: Callable[[dict], bool], tables: dict | None = None,
                 keep: int = 0, on_store: Callable[[str], None] | None = None):
        self.root = Path(root)
        self.name = name
        self.attrs = dict(attrs)       # the start attributes but the run id and the config text
        self.specs = tuple(specs)
        self.plant_params = plant_params
        self.tables = tables or {}
        self.keep = int(keep)
        self._start = start            # run id -> the start attributes it lacks (run_id, config, ...)
        self._decide = decide
        self._on_store = on_store      # told the run id of a kept run before its folder is published
        self.rows = 0
        self._kept: list[np.ndarray] = []
        self.signals: dict[str, np.ndarray] | None = None  # every row, by signal (after ``tail``/``finish``)
        self.signals_sha256 = ""
        self.stored: Path | None = None
        self.stored_instead = ""       # '' or why the runs folder could not take the kept run
        self._started: dict = {}
        self._open = True
        self._lost_race = False
        self.dir: Path | None = None
        self.path: Path | None = None

    # ---- the pipeline's side of RunWriter
    @property
    def owned(self) -> bool:
        return self._open

    def append(self, rows: np.ndarray, owned: bool = False) -> None:
        """Keep rows (m, n_signals), by column (as ``RunWriter.append`` keeps them)."""
        if owned and rows.ndim == 2 and rows.dtype == np.float64 and rows.strides[0] == 8 and \
                (rows.base is None or rows.base.size <= 2 * rows.size):
            cols = rows.T
        else:
            cols = _columns(rows)
        self._kept.append(cols)
        self.rows += rows.shape[0]

    def read_rows(self, a: int, b: int) -> np.ndarray:
        return np.ascontiguousarray(self._whole()[:, a:b].T)

    def _whole(self) -> np.ndarray:
        if not self._kept:
            return np.empty((len(self.specs), 0))
        if len(self._kept) > 1:
            self._kept = [np.concatenate(self._kept, axis=1)]
        return self._kept[0]

    def tail(self, limit: int) -> tuple[int, dict[str, np.ndarray]]:
        a = max(0, self.rows - int(limit))
        whole = self._whole()
        out = {name: whole[i, a:] for i, (name, _, _) in enumerate(self.specs)}
        if a == 0:
            self.signals = out
        return a, out

    def close_stream(self) -> None:
        pass

    def finish(self, attrs: dict, metrics: dict[str, tuple[float, str]], last_word=None,
               dest_dir: Path | None = None) -> Path | None:
        """The run file if ``decide`` keeps the run (its path), else None (nothing written).
        ``attrs`` (the caller's final attributes) get the start attributes the run was kept with."""
        self.tail(self.rows)
        status, reason = last_word() if last_word is not None else (attrs["status"], attrs.get("reason", ""))
        final = {**attrs, "status": status, "reason": reason}
        if not self._decide(final):
            self._open = False
            return None
        try:
            path = self._store(self.root, attrs, metrics, status, reason)
        except (OSError, StoreError) as exc:  # the runs folder cannot take it: the fallback folder
            first = f"{self.root}: {os_reason(exc) if isinstance(exc, OSError) else exc}"
            path = self._store(folders.fallback_root(), attrs, metrics, status, reason)
            self.stored_instead = f"storing in {self.root} failed ({first})"
        attrs.update(self._started)  # (the caller's final attributes: now with the run id and config)
        self._open = False
        return path

    def _store(self, root: Path, attrs: dict, metrics: dict, status: str, reason: str) -> Path:
        """Write and publish the run file; another process that took the same run id in the same
        millisecond (a sweep's other workers) makes it take the next free one, as ``RunWriter``'s
        callers do."""
        for _ in range(100):
            try:
                return self._store_as(root, attrs, metrics, status, reason)
            except folders.StoreUnwritable:
                if not self._lost_race:
                    raise
        raise StoreError(f"{root}: no free run id for {self.name!r} after 100 tries")

    def _store_as(self, root: Path, attrs: dict, metrics: dict, status: str, reason: str) -> Path:
        self._lost_race = False
        run_id, staging = folders.stage(root, self.name)
        start = self._start(run_id)
        writer = None
        try:
            if self._on_store is not None:
                self._on_store(run_id)
            writer = RunWriter(staging, {**self.attrs, **start}, self.specs, self.plant_params, tables=self.tables,
                               compress=False, durable=False, keep=max(self.keep, self.rows, 1), lazy=True)
            writer._kept = [self._whole()]  # (the rows as the lazy writer keeps a short simulation's)
            writer.rows = self.rows
            try:
                writer.moved(folders.publish(staging, run_id))
            except folders.StoreUnwritable:
                self._lost_race = (root / run_id).exists()  # the id was taken between stage and publish
                raise
            path = writer.finish({**attrs, **start}, metrics, lambda: (status, reason))
        except BaseException:
            if writer is not None and writer.owned:
                writer.discard()
            shutil.rmtree(staging, ignore_errors=True)
            raise
        self._started = start
        self.attrs.update(start)
        self.signals_sha256 = writer.signals_sha256
        self.dir, self.path, self.stored = path.parent, path, path
        return path

    def discard(self) -> None:
        self._kept = []
        self._open = False

    def release(self) -> None:
        self._open = False

    def moved(self, new_dir: Path) -> None:  # (never published before its end)
        pass


__all__ = ["DeferredWriter"]
