"""A sweep on disk: ``<runs>/sweeps/<name>/``, written by one process (the sweep's parent).

    sweep.json         the definition: base config, axes, every point's key, overrides
                       and swept values, the model version (replaced atomically:
                       hydrocli.storage.atomic_write, as the tables)
    journal.jsonl      append-only, one JSON row per finished point: key, state (done |
                       failed | interrupted), class, reason, run id and path, metrics
    table.csv          the results table (see hydrocli.sweep.table), rewritten atomically
    table.jsonl        the same rows, typed; table.schema.json gives columns, types, units
    lock               held (a POSIX lock) while a sweep process runs

The runs themselves are ordinary runs, ``<runs>/<run_id>/run.h5``, each holding the
attributes ``sweep`` (the name), ``sweep_point`` (the key) and ``overrides`` (JSON list).
A point is *done* when its run file is committed (storage.write_run renames it into place)
and its row is in the journal; a run file whose row was lost (the parent was killed between
the two) is adopted on the next start, so a point is never run twice.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from hydrocli import storage

DONE, FAILED, INTERRUPTED = "done", "failed", "interrupted"
#: point classes without a result (no run file): rerun by --retry-failed
NO_RESULT = ("error", "timeout", "worker_died")


class SweepError(RuntimeError):
    """A sweep that cannot start or be found: one line for the user (exit code 2)."""


def verdict_class(attrs: dict) -> str:
    """The class of a stored run, for tables and maps.

    ``verdict`` (stable | limit_cycle | saturated | hit_limit | diverged) when the run has
    one; else ``stable``/``unstable`` from ``stability``; a failed run is ``diverged`` when
    its reason says so and ``failed`` otherwise; an interrupted run is ``interrupted``.
    """
    status = str(attrs.get("status", ""))
    if status == "interrupted":
        return "interrupted"
    verdict = str(attrs.get("verdict", "") or "")
    if verdict:
        return verdict
    if status == "failed":
        return "diverged" if "diverged" in str(attrs.get("reason", "")) else "failed"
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
            "run_id": info.run_id, "path": str(info.path), "run_status": str(a.get("status", "")),
            "metrics": {k: [v, u] for k, (v, u) in info.metrics.items()}}


@dataclass
class SweepDir:
    root: Path           # the runs folder
    name: str
    _ends_whole: bool = field(default=False, init=False, repr=False, compare=False)  # journal's last row whole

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
        try:
            return json.loads(self.spec_file.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            raise SweepError(f"{self.spec_file}: unreadable sweep definition ({exc})") from None

    def write_spec(self, doc: dict) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        storage.atomic_write(self.spec_file, json.dumps(doc, indent=1, allow_nan=True))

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
        sweep appends with ``sync=False`` and calls ``sync()`` when it rewrites its tables (at
        most once a second) and at its end: a power cut can lose the rows since the last sync,
        which the next invocation adopts back from their run files (or runs again)."""
        self.path.mkdir(parents=True, exist_ok=True)
        with open(self.journal, "ab") as f:
            if f.tell() > 0 and not self._ends_whole:
                with open(self.journal, "rb") as r:
                    r.seek(-1, os.SEEK_END)
                    if r.read(1) != b"\n":  # a row torn by a kill: end it so this one parses
                        f.write(b"\n")
            f.write((json.dumps(row, allow_nan=True) + "\n").encode())
            f.flush()
            if sync:
                os.fsync(f.fileno())
        self._ends_whole = True  # (only a kill tears a row: checked once per writer)

    def sync(self) -> None:
        """fsync the journal (the rows appended with ``sync=False`` are on the disk after this;
        ``storage.fsync_path``: a file system that cannot fsync does not end the sweep)."""
        storage.fsync_path(self.journal)

    def stored_runs(self) -> dict[str, storage.RunInfo]:
        """Run files of this sweep under the runs folder, by point key (newest finished wins)."""
        out: dict[str, storage.RunInfo] = {}
        for info in reversed(storage.list_runs(self.root)):  # oldest first: newer ones overwrite
            if info.attrs.get("status") in (storage.RUNNING, storage.CRASHED):
                continue  # a point killed while it ran (issue 6: streamed files) is not a result
            if info.attrs.get("sweep") == self.name and info.attrs.get("sweep_point"):
                key = str(info.attrs["sweep_point"])
                prev = out.get(key)
                # a finished run beats an interrupted one of the same point
                finished = info.attrs.get("status") != "interrupted"
                if prev is None or finished or prev.attrs.get("status") == "interrupted":
                    out[key] = info
        return out


def list_sweeps(root: Path) -> list[str]:
    d = root / "sweeps"
    return sorted(p.name for p in d.iterdir() if (p / "sweep.json").is_file()) if d.is_dir() else []
