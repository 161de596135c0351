"""Pacing a software-timed loop to the wall clock, and the optional real-time set-up.

Deadlines are absolute: tick k is due at d_k = t0 + k*T (t0: the first sample), so a late
tick does not shift the ones after it (no drift; after a stall the loop catches up).
``Pacer.wait(k)`` sleeps until ``spin`` seconds before d_k, then spins on the
high-resolution clock (ECOSYSTEM.md: plain sleep is ~95 us late at the median on Linux,
sleep-then-spin ~0.1 us).  The lateness of tick k is (start of its sample) - d_k.

``realtime(cfg)`` applies what ``backend.timing.realtime`` asks, best effort, and returns
what was achieved (recorded in the run as root attributes ``rt_*``) and an undo.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time
from typing import Callable

clock = time.perf_counter


class Pacer:
    """Absolute deadlines t0 + k*T with a sleep-then-spin wait."""

    def __init__(self, T: float, spin: float):
        self.T = float(T)
        self.spin = float(spin)
        self.t0 = clock()

    def start(self) -> float:
        """Tick 0 is now."""
        self.t0 = clock()
        return self.t0

    def deadline(self, k: int) -> float:
        return self.t0 + k * self.T

    def wait(self, k: int) -> float:
        """Return at (or as soon as possible after) d_k; returns the clock then."""
        d = self.t0 + k * self.T
        now = clock()
        rest = d - now - self.spin
        if rest > 0:
            time.sleep(rest)
        now = clock()
        while now < d:
            now = clock()
        return now


_MCL_CURRENT, _MCL_FUTURE = 1, 2


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def realtime(rt) -> tuple[dict[str, str], Callable[[], None]]:
    """Apply ``backend.timing.realtime`` (rt) as far as the OS allows.

    Returns ({rt_sched_fifo, rt_lock_memory, rt_cpu_affinity, rt_gc_off: what was achieved},
    undo).  Nothing here raises: a refusal is recorded as ``no: <reason>``.
    """
    got: dict[str, str] = {}
    undo: list[Callable[[], None]] = []
    if rt.sched_fifo:
        try:
            prev_policy, prev_param = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt.priority))
            got["rt_sched_fifo"] = f"yes (priority {rt.priority})"
            undo.append(lambda: os.sched_setscheduler(0, prev_policy, prev_param))
        except (OSError, AttributeError) as exc:
            got["rt_sched_fifo"] = f"no: {getattr(exc, 'strerror', None) or exc}"
    else:
        got["rt_sched_fifo"] = "not requested"
    if rt.lock_memory:
        try:
            libc = _libc()
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            got["rt_lock_memory"] = "yes (mlockall current and future)"
            undo.append(libc.munlockall)
        except (OSError, AttributeError) as exc:
            got["rt_lock_memory"] = f"no: {getattr(exc, 'strerror', None) or exc}"
    else:
        got["rt_lock_memory"] = "not requested"
    if rt.cpu is not None:
        try:
            prev_cpus = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {rt.cpu})
            got["rt_cpu_affinity"] = f"yes (cpu {rt.cpu})"
            undo.append(lambda: os.sched_setaffinity(0, prev_cpus))
        except (OSError, AttributeError) as exc:
            got["rt_cpu_affinity"] = f"no: {getattr(exc, 'strerror', None) or exc}"
    else:
        got["rt_cpu_affinity"] = "not requested"
    if rt.gc_off:
        was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        got["rt_gc_off"] = "yes (frozen and disabled in the loop)"

        def _gc_back():
            gc.unfreeze()
            if was_enabled:
                gc.enable()
        undo.append(_gc_back)
    else:
        got["rt_gc_off"] = "not requested"

    def undo_all() -> None:
        for f in reversed(undo):
            try:
                f()
            except OSError:
                pass
        undo.clear()

    return got, undo_all
