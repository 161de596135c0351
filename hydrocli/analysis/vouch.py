"""Vouching for run files while a reader works: the check of ``storage.check_readable``, in
two steps that a reader can overlap with its own work.

A run file is read by a forked child with deadlines (a damaged HDF5 file can make the
library loop forever: hydrocli.storage.readers): first its metadata (root and dataset attributes, metrics,
plant parameters: where such damage hangs), then every signal against the file's
``signals_sha256``.  ``hydroservo plot`` starts the child, waits for the first step (a few
ms), draws while the child reads and hashes the signals, and waits for the second step
before it reports the figures: a damaged file still ends in the same one-line error and
leaves no figure, but the checksum of a one-hour run (every signal read, about 5 s) costs
no wall time on a second core.  A file the runs folder's index already vouches for
(fresh stamp) needs no child at all.
"""

from __future__ import annotations

import os
from pathlib import Path

from hydrocli import storage

#: seconds the metadata step may take before the file counts as hung
META_DEADLINE_S = 10.0


def _child(paths: list[str], conn) -> None:
    try:
        for p in paths:
            try:
                storage.read_metadata(Path(p))
                conn.send((p, "meta", ""))
            except storage.StoreError as exc:
                conn.send((p, "meta", str(exc).split(": ", 1)[-1]))
                continue
        for p in paths:
            conn.send((p, "sum", storage.verify_file(Path(p))))
    finally:
        conn.close()


class Vouch:
    """The check of some run files, under way in a child process (``start``)."""

    def __init__(self, paths: list[Path]):
        self.paths = [Path(p) for p in paths]
        self.todo: list[Path] = []
        self.child = None
        self.recv = None
        self.meta_done: set[str] = set()
        for p in self.paths:
            e = storage.cached_entry(p.parent)  # fresh in the runs folder's index: already vouched for
            if e is not None and e.status in ("unreadable", "damaged"):
                raise storage.StoreError(f"{p}: {e.problem}")
            if e is None:
                self.todo.append(p)

    def start(self) -> "Vouch":
        if not self.todo:
            return self
        import multiprocessing

        try:
            ctx = multiprocessing.get_context("fork")
        except ValueError:   # no fork: the check as it is, before anything is read
            for p in self.todo:
                e = storage.check_readable(p.parent)
                if e.status in ("unreadable", "damaged"):
                    raise storage.StoreError(f"{p}: {e.problem}")
            self.todo = []
            return self
        self.recv, send = ctx.Pipe(duplex=False)
        self.child = ctx.Process(target=_child, args=([str(p) for p in self.todo], send), daemon=True)
        self.child.start()
        send.close()
        return self

    def _next(self, deadline: float, step: str) -> tuple[str, str, str]:
        if not self.recv.poll(deadline):
            self.close()
            raise storage.StoreError(f"{self._current(step)}: reading the file does not finish (damaged HDF5 metadata)")
        try:
            return self.recv.recv()
        except (EOFError, OSError):
            self.close()
            raise storage.StoreError(f"{self._current(step)}: not a readable hydroservo run (its reader died)") from None

    def _current(self, step: str) -> Path:
        if step == "meta":
            return next((p for p in self.todo if str(p) not in self.meta_done), self.todo[-1])
        return self.todo[0]

    def metadata(self) -> None:
        """Wait for the metadata step of every file; StoreError (one line) if one is unsound."""
        while self.child is not None and len(self.meta_done) < len(self.todo):
            p, step, problem = self._next(META_DEADLINE_S, "meta")
            if problem:
                self.close()
                raise storage.StoreError(f"{p}: {problem}")
            self.meta_done.add(p)

    def signals(self) -> None:
        """Wait for the checksum of every file; StoreError (one line) if one is damaged."""
        if self.child is None:
            return
        self.metadata()
        try:
            for p in list(self.todo):
                _, _, problem = self._next(storage.deadline(p), "sum")
                if problem:
                    raise storage.StoreError(f"{p}: {problem}")
                self.todo.remove(p)
        finally:
            self.close()

    def close(self) -> None:
        if self.child is not None:
            if self.child.is_alive():
                self.child.kill()
            self.child.join()
            self.child = None
        if self.recv is not None:
            self.recv.close()
            self.recv = None


def cpu_count() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


__all__ = ["Vouch", "cpu_count"]
