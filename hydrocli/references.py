"""Reference signals r(t) and their analytic first derivatives r'(t).

Kinds (config ``reference.kind``):

* ``constant``:  r = offset
* ``sine``:      r = offset + amplitude*sin(2 pi f t + phase)
* ``square``:    r = offset + amplitude*(+1 for the first half period, -1 for the second)
                 (r' = 0 between the edges; the edges have no derivative)
* ``chirp``:     linear sweep f(t) = f0 + (f1 - f0) t/duration,
                 r = offset + amplitude*sin(2 pi (f0 t + (f1 - f0) t^2/(2 duration)) + phase)
* ``table``:     piecewise-linear through (t, value) rows of a CSV file, held at the ends
                 (r' is the slope of the segment)

The reference is a pure function of model time t_k = k*T, so the engine
evaluates it for every tick before the loop (vectorised) and reads row k.
The ``quantity`` (voltage V, position m, pressure Pa, force N) says what the
controller tracks.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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


def load_table(path: Path) -> tuple[tuple[float, float], ...]:
    """Read a two-column CSV (time s, value SI); a header row is allowed.

    Raises ValueError with a one-line reason for a malformed table.
    """
    rows: list[tuple[float, float]] = []
    with open(path, newline="") as fh:
        for lineno, rec in enumerate(csv.reader(fh), start=1):
            if not rec or all(not c.strip() for c in rec) or rec[0].lstrip().startswith("#"):
                continue
            try:
                t, v = float(rec[0]), float(rec[1])
            except (ValueError, IndexError):
                if lineno == 1 and not rows:
                    continue  # header
                raise ValueError(f"{path}:{lineno}: expected two numbers 'time,value', got {rec!r}")
            if not (math.isfinite(t) and math.isfinite(v)):
                raise ValueError(f"{path}:{lineno}: time and value must be finite numbers, got {rec!r}")
            rows.append((t, v))
    if len(rows) < 2:
        raise ValueError(f"{path}: a table needs at least two rows 'time,value'")
    times = [r[0] for r in rows]
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ValueError(f"{path}: times must increase strictly")
    return tuple(rows)
