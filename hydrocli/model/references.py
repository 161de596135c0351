"""Reference signals r(t) and their analytic first derivatives r'(t).

Kinds (config ``reference.kind``):

* ``constant``:  r = offset
* ``sine``:      r = offset + amplitude*sin(2 pi f t + phase)
* ``square``:    r = offset + amplitude*(+1 for the first half period, -1 for the second)
                 (r' = 0 between the edges; the edges have no derivative)
* ``chirp``:     linear sweep f(t) = f0 + (f1 - f0) t/duration,
                 r = offset + amplitude*sin(2 pi (f0 t + (f1 - f0) t^2/(2 duration)) + phase)
* ``table``:     piecewise-linear through (t, value) rows of a CSV file (r' is the slope of the
                 segment); the table must cover the run, or ``reference.hold: true`` holds its
                 end values (checked in hydrocli.config)

The reference is a pure function of model time t_k = k*T, so the engine
evaluates it for every tick before the loop (vectorised) and reads row k.
The ``quantity`` (voltage V, position m, pressure Pa, force N) says what the
controller tracks.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hydrocli.core.inputs import MAX_TABLE_BYTES, decode, read_file, short

QUANTITY_UNITS = {"voltage": "V", "position": "m", "pressure": "Pa", "force": "N"}
KINDS = ("constant", "sine", "square", "chirp", "table")


@dataclass(frozen=True)
class Reference:
    kind: str = "sine"
    quantity: str = "voltage"
    offset: float = 0.0
    amplitude: float = 1.0
    frequency: float = 1.0      # Hz (sine, square; chirp start f0)
    frequency_end: float = 10.0  # Hz (chirp f1)
    phase: float = 0.0           # rad
    duration: float = 10.0       # s (chirp sweep length)
    table: tuple[tuple[float, float], ...] = ()

    @property
    def unit(self) -> str:
        return QUANTITY_UNITS[self.quantity]

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(r, r') at times t [s]."""
        t = np.asarray(t, dtype=np.float64)
        A, off, ph = self.amplitude, self.offset, self.phase
        if self.kind == "constant":
            return np.full_like(t, off), np.zeros_like(t)
        if self.kind == "sine":
            w = 2.0 * np.pi * self.frequency
            return off + A * np.sin(w * t + ph), A * w * np.cos(w * t + ph)
        if self.kind == "square":
            cycles = self.frequency * t + ph / (2.0 * np.pi)
            frac = cycles - np.floor(cycles)
            return off + np.where(frac < 0.5, A, -A), np.zeros_like(t)
        if self.kind == "chirp":
            f0, f1, D = self.frequency, self.frequency_end, self.duration
            arg = 2.0 * np.pi * (f0 * t + (f1 - f0) * t * t / (2.0 * D)) + ph
            rate = 2.0 * np.pi * (f0 + (f1 - f0) * t / D)
            return off + A * np.sin(arg), A * rate * np.cos(arg)
        if self.kind == "table":
            tt = np.array([row[0] for row in self.table])
            vv = np.array([row[1] for row in self.table])
            r = np.interp(t, tt, vv)
            slopes = np.diff(vv) / np.diff(tt)
            seg = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(slopes) - 1)
            inside = (t >= tt[0]) & (t < tt[-1])
            return off + r, np.where(inside, slopes[seg], 0.0)
        raise ValueError(f"reference.kind: unknown {self.kind!r} (allowed: {', '.join(KINDS)})")


def read_table(path: Path) -> tuple[tuple[tuple[float, float], ...], str]:
    """(rows, sha256 of the file's bytes) of a reference table CSV; see ``parse_table``.

    Only a regular file of at most ``inputs.MAX_TABLE_BYTES`` is read (a FIFO or a device is
    refused before it is opened).  Raises ValueError with a one-line reason.
    """
    data = read_file(Path(path), "reference table (CSV)", MAX_TABLE_BYTES)
    return parse_table(data, Path(path)), hashlib.sha256(data).hexdigest()


def load_table(path: Path) -> tuple[tuple[float, float], ...]:
    """The rows of a reference table CSV (``read_table`` without the hash)."""
    return read_table(path)[0]


def parse_table(data: bytes, path: Path) -> tuple[tuple[float, float], ...]:
    """Rows (time s, value SI) of a two-column CSV.

    * UTF-8, a leading byte-order mark is ignored (so a first row after it is data, not a header);
    * one header row is allowed, as the first non-empty row, when it is not two numbers;
    * blank rows and rows starting with ``#`` are skipped;
    * exactly two columns on every row (a third column is an error, not ignored);
    * times and values finite, times strictly increasing, every step long enough that the
      segment's slope r' is a finite number (``MIN_STEP``).
    """
    text = decode(data, path, "CSV table of time,value")
    rows: list[tuple[float, float]] = []
    seen_content = False
    try:
        reader = csv.reader(io.StringIO(text, newline=""))
        for lineno, rec in enumerate(reader, start=1):
            if not rec or all(not c.strip() for c in rec) or rec[0].lstrip().startswith("#"):
                continue
            first = not seen_content
            seen_content = True
            if len(rec) != 2:
                if first and not _numbers(rec):
                    raise ValueError(f"{path}:{lineno}: the header has {len(rec)} columns; "
                                     "expected two: time,value")
                raise ValueError(f"{path}:{lineno}: {len(rec)} columns; expected two: time,value")
            vals = _numbers(rec)
            if vals is None:
                if first:
                    continue  # the header row
                raise ValueError(f"{path}:{lineno}: expected two numbers 'time,value', got {short(rec)}")
            t, v = vals
            if not (math.isfinite(t) and math.isfinite(v)):
                raise ValueError(f"{path}:{lineno}: time and value must be finite numbers, got {short(rec)}")
            rows.append((t, v))
    except csv.Error as exc:
        raise ValueError(f"{path}: not a readable CSV table ({short(str(exc))[1:-1]})") from None
    if len(rows) < 2:
        raise ValueError(f"{path}: a table needs at least two rows 'time,value'")
    for (t0, v0), (t1, v1) in zip(rows, rows[1:]):
        if not t1 > t0:
            raise ValueError(f"{path}: times must increase strictly (got {t0!r} then {t1!r})")
        if t1 - t0 < MIN_STEP or not math.isfinite((v1 - v0) / (t1 - t0)):
            raise ValueError(f"{path}: the step from t = {t0!r} to {t1!r} s is degenerate "
                             f"(allowed: steps >= {MIN_STEP:g} s with a finite slope)")
    return tuple(rows)


#: the shortest time step of a table [s]
MIN_STEP = 1e-9


def _numbers(rec: list[str]) -> tuple[float, float] | None:
    try:
        return float(rec[0]), float(rec[1])
    except (ValueError, IndexError):
        return None
