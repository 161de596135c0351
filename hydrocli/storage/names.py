"""The names of the store: run ids, statuses, the files of a run folder, the errors.

Standard library only (``hydroservo list`` imports this before anything heavy).
"""

from __future__ import annotations

import datetime as _dt
import errno

#: the run file of a run folder
FILENAME = "run.h5"
#: the final file while it is written (renamed over ``FILENAME`` once whole)
PARTIAL = FILENAME + ".partial"
#: held (flock) by a run's writer for as long as it lives
LOCKNAME = "run.lock"
#: the start sidecar: a run's start attributes and plant parameters (JSON), written before its
#: first tick and removed once the final file is in place; a run whose streamed file was never
#: made (a short simulation writes only its final file) is listed and shown from it
START = "run.start.json"
#: the sidecar of a run folder: tags and notes, changed without touching run.h5
META = "meta.json"
#: the index of a runs folder (hydroservo list), rebuilt entry by entry when stale
INDEX = ".hydroservo-index.json"
INDEX_FORMAT = 1
#: the longest run id (a folder name) [characters]
MAX_ID = 200
#: folders of a runs folder that hold no run: sweep state (hydrocli.sweep), plot overlays,
#: commissionings and the maps of ``hydroservo analyze --sweep``
NOT_RUNS = frozenset({"sweeps", "overlays", "commissions", "analyze"})

RUNNING, CRASHED = "running", "crashed"
#: the statuses a finished run file may have (written last)
STATUSES = ("complete", "failed", "interrupted")


class StoreError(LookupError):
    """Unknown run id or unreadable run: one line for the user (exit code 2)."""


class StoreUnwritable(StoreError):
    """The runs folder exists (or could) but cannot take a run: read-only, full, a limit."""


def new_run_id(name: str, now: _dt.datetime | None = None) -> str:
    """``20261212T081530123Z_<name>``: ids sort by creation time (UTC, milliseconds)."""
    now = now or _dt.datetime.now(_dt.timezone.utc)
    return now.strftime("%Y%m%dT%H%M%S") + f"{now.microsecond // 1000:03d}Z_{name}"


def utc_now_iso() -> str:
    """The time now, ISO 8601 UTC to the second (``2026-12-12T08:15:30Z``)."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")


def os_reason(exc: OSError) -> str:
    """The one-line reason of an OSError (its strerror, else its errno's name)."""
    return exc.strerror or (errno.errorcode.get(exc.errno, "") if exc.errno else "") or str(exc) or type(exc).__name__


def short(text: str, limit: int = 60) -> str:
    """``repr(text)``, cut to ``limit`` characters (for messages that quote user input)."""
    r = repr(text)
    return r if len(r) <= limit else r[: limit - 4] + " ..."
