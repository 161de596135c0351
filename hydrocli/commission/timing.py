"""A rig run's measured channels on the nominal tick times.

A rig reads its channels at the start of each tick, ``t_k + tick_lateness_k`` (wall clock,
hydrocli.backends.daq), not at the nominal t_k = k*T the run's time axis holds.  On a loaded
machine a tick can start tens of milliseconds late and the ticks after it catch up back to
back, so the samples bunch in time; identification that takes them at t_k sees the motion
and the pressure change at the wrong rate (a capacitance from a stretched time axis is off
by the stretch).  ``on_tick_times(run)`` wraps a stored run (hydrocli.analysis.runs.Run) so
that every measured channel is read interpolated (linearly) from the times it was read onto
t_k; a run without ``tick_lateness`` (a simulation) is returned as it is.  The rig's own
scheduling is not in the log (the virtual rig answers a read when its process runs), so on
a loaded machine some bias stays (measured: alpha and gamma 50 % high from the nominal
times, 18 % from these).
"""

from __future__ import annotations

import numpy as np

#: the channels a rig reads at the start of its tick (the command is written after them)
MEASURED = ("position", "load_pressure", "valve_position", "load_force")


class OnTickTimes:
    """A run whose measured channels are read at the nominal tick times (module doc)."""

    def __init__(self, run):
        self._run = run
        t = np.asarray(run.read("t"), dtype=float)
        read_at = t + np.asarray(run.read("tick_lateness"), dtype=float)
        self._t = t
        self._read_at = np.maximum.accumulate(read_at)   # (each tick starts after the one before it)
        self.max_lateness = float(np.max(read_at - t)) if t.size else 0.0

    def read(self, name: str, *args, **kwargs) -> np.ndarray:
        y = self._run.read(name, *args, **kwargs)
        if name in MEASURED and not args and not kwargs and np.shape(y) == self._t.shape:
            return np.interp(self._t, self._read_at, np.asarray(y, dtype=float))
        return y

    def __contains__(self, name: str) -> bool:
        return name in self._run

    def __getattr__(self, name: str):
        return getattr(self._run, name)


def on_tick_times(run):
    """``run`` with its measured channels on the nominal tick times, if it logged its lateness."""
    return OnTickTimes(run) if "tick_lateness" in run else run


__all__ = ["on_tick_times", "OnTickTimes", "MEASURED"]
