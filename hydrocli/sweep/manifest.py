"""A sweep on disk: ``<runs>/sweeps/<name>/``, written by one process (the sweep's parent).

    sweep.json         the definition: base config, axes, every point's key, overrides
                       and swept values, the model version (replaced atomically:
                       hydrocli.storage.atomic_write, as the tables)
    points.jsonl       while a definition is not made in full (hydrocli.sweep.making): each
                       point made since sweep.json was last written, a line each, written
                       through before the point goes out; ``read_spec`` adds them
    journal.jsonl      append-only, one JSON row per finished point: key, state (done |
                       failed | interrupted), class, reason, run id and path, metrics
    table.csv          the results table (see hydrocli.sweep.table), rewritten atomically
    table.jsonl        the same rows, typed; table.schema.json gives columns, types, units
    lock               held (a POSIX lock) while a sweep process runs
    files/             the sweep's index of its run files: one append-only JSON-lines file
                       per worker process (``<host>-<pid>.jsonl``: key, run id), a line
                       written before a point's run folder is published
    previews/          ``<point>.npz``: the decimated signals of a point (keep: preview)

The runs a sweep keeps (hydrocli.sweep.policy) are ordinary runs, ``<runs>/<run_id>/run.h5``,
each holding the attributes ``sweep`` (the name), ``sweep_point`` (the key) and ``overrides``
(JSON list).  A point is *done* when its row is in the journal (and, if it keeps a run file,
that file is committed first); a run file whose row was lost (the parent was killed between
the two) is adopted on the next start, so a point is never run twice.  The run files are
found through ``files/``, never by listing the runs folder (which may hold any number of
other runs); a sweep made before ``files/`` existed (``sweep.json`` without
``"files_index"``) is looked for in the runs folder's listing, as it was stored.
"""

from __future__ import annotations

import json
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path

from hydrocli import storage
from hydrocli.judge.failure import failure

DONE, FAILED, INTERRUPTED = "done", "failed", "interrupted"
#: point classes without a result (no run file): rerun by --retry-failed
NO_RESULT = ("error", "timeout", "worker_died")


class SweepError(RuntimeError):
    """A sweep that cannot start or be found: one line for the user (exit code 2)."""


def verdict_class(attrs: dict) -> str:
    """The class of a stored run, for tables and maps.

    ``verdict`` (stable | limit_cycle | saturated | hit_limit | diverged | failed) when the run has
    one; else ``stable``/``unstable`` from ``stability``; a failed run is ``diverged`` when
    its reason is a divergence and ``failed`` otherwise (hydrocli.judge.failure, the verdict's
    own rule); an interrupted run is ``interrupted``.
    """
    status = str(attrs.get("status", ""))
    if status == "interrupted":
        return "interrupted"
    verdict = str(attrs.get("verdict", "") or "")
    if verdict:
        return verdict
    if status == "failed":
        return failure(str(attrs.get("reason", "")))
    stability = str(attrs.get("stability", ""))
    if stability == "stable":
        return "stable"
    return "unstable" if stability.startswith("unstable") else "unknown"


def result_row(info: storage.RunInfo) -> dict:
    """The journal row of a stored run (the same whether made by a worker or a rebuild)."""
    a = info.attrs
    stability = str(a.get("stability", ""))
    reason = str(a.get("verdict_reason", "") or a.get("reason", "") or ("" if stability == "stable" else stability))
    return {"key": str(a.get("sweep_point", "")), "state": INTERRUPTED if a.get("status") == "interrupted" else DONE,
            "class": verdict_class(a), "reason": reason,
            "run_id": info.run_id, "path": str(info.path) if info.path is not None else "",
            "run_status": str(a.get("status", "")),
            "metrics": {k: [v, u] for k, (v, u) in info.metrics.items()}}


@dataclass
class SweepDir:
    root: Path           # the runs folder
    name: str
    _ends_whole: bool = field(default=False, init=False, repr=False, compare=False)  # journal's last row whole
    _fh: object = field(default=None, init=False, repr=False, compare=False)  # journal handle of a stream of rows
    _points_fh: object = field(default=None, init=False, repr=False, compare=False)  # the points log's handle

    @property
    def path(self) -> Path:
        return self.root / "sweeps" / self.name

    @property
    def spec_file(self) -> Path:
        return self.path / "sweep.json"

    @property
    def journal(self) -> Path:
        return self.path / "journal.jsonl"

    def exists(self) -> bool:
        return self.spec_file.is_file()

    def read_spec(self) -> dict | None:
        """The definition: sweep.json, with the points of ``points.jsonl`` made since it was
        written when it is not made in full (their ``made`` the last one's)."""
        try:
            doc = json.loads(self.spec_file.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            raise SweepError(f"{self.spec_file}: unreadable sweep definition ({exc})") from None
        if "made" in doc:
            try:
                text = self.points_log.read_text()
            except OSError:
                text = ""
            have = {p["key"] for p in doc["points"]}
            for line in text.splitlines():
                try:
                    entry = json.loads(line)
                    made = int(entry.pop("made"))
                except (ValueError, KeyError, TypeError):
                    continue  # (a line torn by a kill)
                if made > int(doc["made"]) and entry.get("key") not in have:
                    have.add(entry["key"])
                    doc["points"].append(entry)
                    doc["made"] = made
        return doc

    def write_spec(self, doc: dict) -> None:
        """Write the definition whole (the points log, whose points it now has, goes)."""
        self.path.mkdir(parents=True, exist_ok=True)
        storage.atomic_write(self.spec_file, json.dumps(doc, indent=1, allow_nan=True))
        self.close_points()
        self.points_log.unlink(missing_ok=True)

    @property
    def points_log(self) -> Path:
        return self.path / "points.jsonl"

    def log_point(self, entry: dict, made: int) -> None:
        """Append a point just made (its definition entry, and how many combinations are made
        with it) to the points log, written through: on the disk's cache before it goes out."""
        f = self._points_fh
        if f is None:
            f = self._points_fh = open(self.points_log, "ab")
            if f.tell() > 0:
                with open(self.points_log, "rb") as r:
                    r.seek(-1, os.SEEK_END)
                    if r.read(1) != b"\n":  # a line torn by a kill: end it so the next one parses
                        f.write(b"\n")
        f.write((json.dumps({**entry, "made": made}, allow_nan=True) + "\n").encode())
        f.flush()

    def close_points(self) -> None:
        if self._points_fh is not None:
            self._points_fh.close()
            self._points_fh = None

    def lock(self):
        """Hold the sweep's lock for this process (SweepError if another process holds it)."""
        self.path.mkdir(parents=True, exist_ok=True)
        f = open(self.path / "lock", "a+")
        try:
            import fcntl

            # a POSIX record lock: held by this process only, not by the workers it forks
            fcntl.lockf(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # Windows: no flock; one sweep per folder is the user's care
            return f
        except OSError:
            f.close()
            raise SweepError(f"sweep {self.name}: another hydroservo process is running it "
                             f"({self.path}/lock is held)") from None
        return f

    def discard_if_empty(self) -> None:
        """Remove this sweep's folder if it holds nothing but its lock (a new sweep refused
        before its definition was written leaves nothing behind)."""
        try:
            if {p.name for p in self.path.iterdir()} <= {"lock"}:
                (self.path / "lock").unlink(missing_ok=True)
                self.path.rmdir()
        except OSError:  # (another process came meanwhile, or it is gone already: leave it)
            pass

    def is_running(self) -> bool:
        try:
            import fcntl
        except ImportError:
            return False
        try:
            with open(self.path / "lock", "a+") as f:
                fcntl.lockf(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                fcntl.lockf(f, fcntl.LOCK_UN)
            return False
        except OSError:
            return True

    def rows(self) -> dict[str, dict]:
        """The latest journal row of every point (a torn last line is ignored)."""
        out: dict[str, dict] = {}
        try:
            text = self.journal.read_text()
        except FileNotFoundError:
            return out
        for line in text.splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue
            if isinstance(row, dict) and "key" in row:
                out[row["key"]] = row
        return out

    def append(self, row: dict, sync: bool = True) -> None:
        """Append one row: the single writer's commit.  Written through at once (a killed
        parent loses nothing); ``sync`` makes it durable on the disk too (fsync).  A running
        sweep appends with ``sync=False`` and calls ``sync()`` at most once a second (and at
        its end): a power cut can lose the rows since the last sync,
        which the next invocation adopts back from their run files (or runs again).  Rows
        appended with ``sync=False`` go through one handle kept open until ``close()`` (or
        the next ``append`` with ``sync``), so a stream of them costs a write each, not an
        open of the file."""
        f = self._fh
        if f is None:
            self.path.mkdir(parents=True, exist_ok=True)
            f = open(self.journal, "ab")
            if f.tell() > 0 and not self._ends_whole:
                with open(self.journal, "rb") as r:
                    r.seek(-1, os.SEEK_END)
                    if r.read(1) != b"\n":  # a row torn by a kill: end it so this one parses
                        f.write(b"\n")
            self._ends_whole = True  # (only a kill tears a row: checked once per writer)
        f.write((json.dumps(row, allow_nan=True) + "\n").encode())
        f.flush()
        if sync:
            os.fsync(f.fileno())
            f.close()
            self._fh = None
        else:
            self._fh = f

    def close(self) -> None:
        """Close the journal's handle kept open by ``append(..., sync=False)`` (its rows were
        written through already; ``sync`` first to make them durable)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        self.close_points()

    def sync(self) -> None:
        """fsync the journal (the rows appended with ``sync=False`` are on the disk after this;
        ``storage.fsync_path``: a file system that cannot fsync does not end the sweep)."""
        storage.fsync_path(self.journal)

    def write_preview(self, key: str, data: bytes) -> str:
        """Write a point's preview (.npz bytes) as ``previews/<key[:16]>.npz``; its path,
        relative to the sweep's folder."""
        rel = f"previews/{key[:16]}.npz"
        (self.path / "previews").mkdir(parents=True, exist_ok=True)
        storage.atomic_write(self.path / rel, data, durable=False)
        return rel

    @property
    def files_dir(self) -> Path:
        return self.path / "files"

    @property
    def kept_dir(self) -> Path:
        """Where a Dask command records the rows of the points that stored their run files
        (hydrocli.sweep.executors.KeptRows): one folder per command, gone when it ends."""
        return self.path / "kept"

    def record_file(self, key: str, run_id: str) -> None:
        """Record the run id of a run file of point ``key`` before its folder is published (a
        worker): one line appended to this process's own file under ``files/``; a run id
        whose run never was stored reads as no result."""
        self.files_dir.mkdir(parents=True, exist_ok=True)
        line = json.dumps({"key": key, "run_id": run_id}) + "\n"
        fd = os.open(self.files_dir / f"{socket.gethostname()}-{os.getpid()}.jsonl",
                     os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())
        finally:
            os.close(fd)

    def recorded_files(self) -> dict[str, list[str]]:
        """Point key -> the run ids recorded under ``files/`` (oldest first; a torn line ignored)."""
        out: dict[str, list[str]] = {}
        try:
            parts = sorted(self.files_dir.iterdir())
        except OSError:
            return out
        for p in parts:
            try:
                text = p.read_text()
            except OSError:
                continue
            for line in text.splitlines():
                try:
                    d = json.loads(line)
                    out.setdefault(str(d["key"]), []).append(str(d["run_id"]))
                except (ValueError, KeyError, TypeError):
                    continue
        for ids in out.values():
            ids.sort()  # (run ids begin with their UTC time: oldest first)
        return out

    def stored_runs(self, keys=None, indexed: bool = True,
                    recorded: dict[str, list[str]] | None = None) -> dict[str, storage.RunInfo]:
        """Run files of this sweep, by point key (newest finished wins); only of ``keys`` when
        given.  ``indexed``: from the sweep's own index of files (``files/``, or ``recorded``:
        what ``recorded_files`` gave), reading only the files of those points; else (a sweep
        stored without that index) every run of the runs folder is listed."""
        if not indexed:
            return {k: v for k, v in self._listed_runs().items() if keys is None or k in keys}
        out: dict[str, storage.RunInfo] = {}
        for key, ids in (self.recorded_files() if recorded is None else recorded).items():
            if keys is not None and key not in keys:
                continue
            for rid in ids:
                try:
                    info = storage.info(self.root, rid)
                except storage.StoreError:
                    continue  # removed since (hydroservo rm), or damaged: not a result
                self._take(out, info)
        return out

    @staticmethod
    def _take(out: dict, info) -> None:
        if info.attrs.get("status") in (storage.RUNNING, storage.CRASHED):
            return  # a point killed while it ran (streamed files) is not a result
        key = str(info.attrs.get("sweep_point", ""))
        if not key:
            return
        prev = out.get(key)
        # a finished run beats an interrupted one of the same point
        finished = info.attrs.get("status") != "interrupted"
        if prev is None or finished or prev.attrs.get("status") == "interrupted":
            out[key] = info

    def _listed_runs(self) -> dict[str, storage.RunInfo]:
        out: dict[str, storage.RunInfo] = {}
        for info in reversed(storage.list_runs(self.root)):  # oldest first: newer ones overwrite
            if info.attrs.get("sweep") == self.name:
                self._take(out, info)
        return out


def list_sweeps(root: Path) -> list[str]:
    d = root / "sweeps"
    return sorted(p.name for p in d.iterdir() if (p / "sweep.json").is_file()) if d.is_dir() else []
