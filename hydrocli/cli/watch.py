"""``hydroservo watch RUN``: a live summary of a run while it is written.

Every ``interval`` seconds the run file is opened for reading (SWMR: the writer keeps
writing), and one line says the model time reached, the progress against the planned
ticks, the lateness of the loop when the backend logs it, and the last value of the key
signals (a simulation's file appears at its first hand-over: until then the run is read
from its start sidecar, 0 ticks).  On a terminal the line is redrawn in place; in a pipe one line per update.  It
ends when the run does (complete, failed, interrupted, or crashed: its writer is gone)
with a last line, and its exit code is the run's: 0 complete, 1 failed or crashed, 130
interrupted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from hydrocli import storage
from hydrocli.core import units

#: the signals summarised, where the run has them: (name, label, stored SI unit); shown in the
#: display units of hydrocli.core.units (mm, bar, N or kN, V)
KEY_SIGNALS = (("position", "x1", "m"), ("load_pressure", "PL", "Pa"), ("force", "F", "N"), ("command", "u", "V"))
#: lateness signals a backend may log (the DAQ backend: lateness of each tick) [s]
LATENESS = ("lateness", "tick_lateness")
#: rows read back per update to summarise lateness
_TAIL = 1024

EXIT = {"complete": 0, "failed": 1, "crashed": 1, "interrupted": 130}


@dataclass
class Snapshot:
    status: str
    rows: int
    planned: int
    t: float
    values: dict[str, float]
    lateness: tuple[float, float] | None  # (p50, max) over the last rows [s]
    reason: str = ""


def snapshot(path: Path) -> Snapshot:
    """What the file holds right now (raises OSError/KeyError if it cannot be read yet)."""
    early = storage.start_attrs(path)  # no file yet: a run before its first hand-over (or crashed then)
    if early is not None:
        return _from_sidecar(early)
    try:
        f = storage.open_read(path)
    except OSError:  # (a file HDF5 cannot open yet: between two writes, or its writer died making it)
        dead = storage.sidecar_attrs(path)
        if dead is not None and dead["status"] != storage.RUNNING:  # died making it: crashed, as list says
            return _from_sidecar(dead)
        raise
    with f:
        attrs = storage.live_attrs(f, path)
        g = f["signals"]
        n = min((ds.shape[0] for ds in g.values()), default=0)
        values = {}
        for name, *_ in KEY_SIGNALS:
            if name in g and n:
                values[name] = float(g[name][n - 1])
        late = None
        for name in LATENESS:
            if name in g and n:
                tail = g[name][max(0, n - _TAIL):n]
                tail = tail[np.isfinite(tail)]
                if tail.size:
                    late = (float(np.median(tail)), float(tail.max()))
                break
        t = float(g["t"][n - 1]) if n else 0.0
    return Snapshot(str(attrs.get("status", "?")), n, int(attrs.get("ticks_planned", 0) or 0), t, values, late,
                    str(attrs.get("reason", "")))


def _from_sidecar(a: dict) -> Snapshot:
    return Snapshot(str(a["status"]), 0, int(a.get("ticks_planned", 0) or 0), 0.0, {}, None, str(a.get("reason", "")))


def line(s: Snapshot) -> str:
    pct = f"{100.0 * s.rows / s.planned:5.1f} %" if s.planned else "  ?  %"
    parts = [f"{s.status:<11}", f"t {s.t:9.3f} s", pct, f"{s.rows} ticks"]
    if s.lateness is not None:
        parts.append(f"late p50 {1e6 * s.lateness[0]:.0f} us max {1e6 * s.lateness[1]:.0f} us")
    for name, label, unit in KEY_SIGNALS:
        if name in s.values:
            parts.append(f"{label} {units.fmt(s.values[name], unit, digits=4, of=name)}")
    return "  ".join(parts)


def watch(path: Path, echo: Callable[[str], None], redraw: Callable[[str], None] | None = None,
          interval: float = 0.5, timeout: float | None = None, sleep=time.sleep) -> Snapshot:
    """Print a summary every ``interval`` s until the run ends (or ``timeout`` s pass); return the
    last snapshot.  ``redraw`` (a terminal) rewrites one line; else ``echo`` prints one per update."""
    start = time.monotonic()
    last_err = None
    snap = None
    failures = 0
    while True:
        try:
            snap = snapshot(path)
            last_err, failures = None, 0
        except (OSError, KeyError) as exc:  # between two writes, or while the final file replaces it
            last_err, failures = exc, failures + 1
            if failures >= 5 and not storage.writer_alive(Path(path).parent):
                raise storage.StoreError(f"{path}: not a readable hydroservo run ({last_err})") from None
        if snap is not None and last_err is None:
            text = line(snap)
            if snap.status not in (storage.RUNNING,):
                if redraw is not None:
                    redraw("")
                echo(text + (f"  ({snap.reason})" if snap.reason else ""))
                return snap
            (redraw or echo)(text)
        if timeout is not None and time.monotonic() - start > timeout:
            if snap is None:
                raise storage.StoreError(f"{path}: not readable ({last_err})")
            return snap
        sleep(interval)
