"""The fixed-rate loop (MODEL.md §3): the one place where time advances.

Tick k at t_k = k*T:
  1. sample the sensors at t_k, log the backend's row k  backend.sample(k)
  2.-4. estimators, reference r(t_k), command u_k       controller.step(k, y, r_k, r'_k)
        u_k is clipped to +/- command_limit [V]
  5. log row k                                          u_k (internals: in step)
  6. hold u_k while the plant goes to t_{k+1}           backend.apply(u_k); backend.advance()

The controller never reads a clock: model time comes from k.  The loop does not
know which backend it drives.

Streaming, in bounded memory: every part logs into a block of B rows (row k mod B,
the log protocol); the reference r, r' of a block is evaluated when the block starts.
Every B ticks, and at least once a second of wall time, the rows filled since the last
hand-over are copied into a preallocated buffer of the ``sink`` (hydrocli.stream: a
writer thread appends them to the run file, or memory for ``runner.simulate``).  The
loop itself never touches the file.

Ways out (``LoopResult.way_out``), each calling ``backend.stop()`` (the safe output)
first, before anything is logged or written:

    completion   all ticks ran                                  status complete
    fault        advance() reported one, a BackendFault, or a   status failed
                 non-finite command
    exception    any other exception, from any part             status failed ("Class: message at t")
    sigint       Ctrl-C                                         status interrupted
    sigterm      SIGTERM (hydrocli.interrupt turns it into an   status interrupted
                 Interrupted exception)

Every row logged before the way out is kept.
"""

from __future__ import annotations

import math
import time
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Callable

import numpy as np

from hydrocli.backends import BackendFault

COMPLETE, FAILED, INTERRUPTED = "complete", "failed", "interrupted"
WAYS_OUT = ("completion", "fault", "exception", "sigint", "sigterm")

#: rows per log block (also the HDF5 chunk length: 4096 float64 = 32 KiB, ECOSYSTEM.md)
BLOCK = 4096
#: hand the rows over at least this often [s of wall time], whatever B is
FLUSH_EVERY_S = 1.0
#: ticks between two looks at the wall clock (a power of two minus one, for a mask)
_CLOCK_MASK = 63


@dataclass
class LoopResult:
    names: list[str]
    units: list[str]
    descriptions: list[str]
    data: np.ndarray | None     # (ticks_done, n_signals) when the sink keeps the rows in memory
    status: str
    reason: str = ""
    ticks_done: int = 0
    way_out: str = "completion"

    def signal(self, name: str) -> np.ndarray:
        return self.data[:, self.names.index(name)]

    def as_dict(self) -> dict[str, np.ndarray]:
        return {n: self.data[:, i] for i, n in enumerate(self.names)}


def signal_specs(backend, controller, ref_unit: str) -> tuple[tuple[str, str, str], ...]:
    """(name, unit, description) of every logged column, in order: t, the backend's, the
    engine's (reference, reference_rate, command), the controller's."""
    return ((("t", "s", "model time t_k = k*T"),) + tuple(backend.signals)
            + (("reference", ref_unit, "r(t_k)"), ("reference_rate", ref_unit + "/s", "r'(t_k)"),
               ("command", "V", "u_k: controller output, clipped, held over the period"))
            + tuple(controller.signals))


class MemorySink:
    """Keeps every row in memory (``runner.simulate``: tests, benchmarks, sweeps)."""

    def __init__(self, n_cols: int, block: int):
        self._buf = np.empty((block, n_cols))
        self._parts: list[np.ndarray] = []
        self.n_cols = n_cols

    def acquire(self) -> np.ndarray:
        return self._buf

    def submit(self, buf: np.ndarray, m: int) -> None:
        self._parts.append(buf[:m].copy())

    def data(self) -> np.ndarray:
        return np.concatenate(self._parts) if self._parts else np.zeros((0, self.n_cols))


class _Stop(Exception):
    """A fault the loop itself found (non-finite command, advance() fault string)."""


def run_loop(backend, controller, reference: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], n: int,
             T: float, command_limit: float, ref_unit: str, sink=None, block: int = BLOCK,
             progress: Callable[[int], None] | None = None, progress_every: int = 500,
             guard=None) -> LoopResult:
    """Run n ticks of period T [s].

    ``reference(t)`` gives (r, r') at the times t of one block; ``sink`` receives the rows
    (``acquire() -> buffer``, ``submit(buffer, rows)``; a ``MemorySink`` when None, and then
    ``LoopResult.data`` holds them).  ``guard`` (hydrocli.interrupt.Guard) holds a signal back
    while a block is handed over and while the loop winds down, so a second Ctrl-C cannot
    skip the safe stop or tear a block.
    """
    critical = guard.critical if guard is not None else nullcontext
    hold = guard.hold if guard is not None else nullcontext
    specs = signal_specs(backend, controller, ref_unit)
    n = int(n)
    B = max(1, min(int(block), n))
    memory = sink is None
    if memory:
        sink = MemorySink(len(specs), B)
    nb = len(backend.signals)
    c_u = 1 + nb + 2  # column of the command
    # each part logs into its own preallocated block, row k - k0 per tick (no allocation in the loop)
    b_log = backend.begin(B)
    c_log = controller.begin(B)
    u_log = np.full(B, np.nan)
    t_blk = np.zeros(B)
    r_blk = np.zeros(B)
    rd_blk = np.zeros(B)
    handed = [0]  # ticks handed to the sink so far

    def hand(k0: int, upto: int) -> None:
        """Copy rows handed[0] .. upto-1 (all in the block that starts at k0) to the sink."""
        with critical():
            a = handed[0]
            if upto <= a:
                return
            i, j = a - k0, upto - k0
            buf = sink.acquire()
            m = j - i
            buf[:m, 0] = t_blk[i:j]
            buf[:m, 1:1 + nb] = b_log[i:j]
            buf[:m, 1 + nb] = r_blk[i:j]
            buf[:m, 2 + nb] = rd_blk[i:j]
            buf[:m, c_u] = u_log[i:j]
            buf[:m, c_u + 1:] = c_log[i:j]
            sink.submit(buf, m)
            handed[0] = upto

    # the hot loop touches only locals and Python floats (numpy scalar indexing and
    # attribute lookups would cost more than the plant itself)
    sample, step, apply, advance = backend.sample, controller.step, backend.apply, backend.advance
    lim = float(command_limit)
    clock = time.monotonic
    status, reason, way, k, k0, done = COMPLETE, "", "completion", 0, 0, 0
    bad_u = None
    try:
        controller.init(sample(0))
        last = clock()
        for k0 in range(0, n, B):
            m = min(B, n - k0)
            t_blk[:m] = np.arange(k0, k0 + m) * T
            r_b, rd_b = reference(t_blk[:m])
            r_blk[:m], rd_blk[:m] = r_b, rd_b
            r_list, rd_list = r_b.tolist(), rd_b.tolist()
            u_log[:] = np.nan
            for k in range(k0, k0 + m):
                j = k - k0
                y = sample(k)
                u = step(k, y, r_list[j], rd_list[j])
                if not math.isfinite(u):
                    bad_u, done = u, k + 1
                    raise _Stop(f"controller returned a non-finite command at t = {k * T:.4f} s")
                u = lim if u > lim else (-lim if u < -lim else u)
                u_log[j] = u
                apply(u)
                fault = advance()
                if fault is not None:
                    done = k + 1
                    raise _Stop(f"{fault} at t = {(k + 1) * T:.4f} s")
                if progress is not None and k % progress_every == 0:
                    progress(k)
                if k & _CLOCK_MASK == _CLOCK_MASK and clock() - last >= FLUSH_EVERY_S:
                    hand(k0, k + 1)
                    last = clock()
            k = k0 + m
            if k < n:  # the last block is handed over after the safe stop
                hand(k0, k)
                last = clock()
        done = k = n
    except BaseException as exc:  # every way out: the safe output first
        with hold():
            stop_error = _stop(backend)
            status, way, reason, done = _classify(exc, k, done, T)
            if bad_u is not None:
                u_log[done - 1 - k0] = bad_u
            if stop_error:
                reason += f"; the safe stop failed too ({stop_error})"
            try:
                hand(k0, max(done, handed[0]))
            except Exception as store_exc:  # noqa: BLE001 - the sink could not take the last rows
                if not reason.startswith(type(store_exc).__name__):
                    reason += f"; the last rows were not stored ({type(store_exc).__name__}: {one_line(store_exc)})"
            done = max(done, handed[0])
    else:
        with hold():
            stop_error = _stop(backend)
            if stop_error:
                status, way, reason = FAILED, "exception", f"the safe stop failed ({stop_error})"
            try:
                hand(k0, n)
            except Exception as store_exc:  # noqa: BLE001 - the sink could not take the last rows
                status, way = FAILED, "exception"
                reason = f"the last rows were not stored ({type(store_exc).__name__}: {one_line(store_exc)})"
                done = handed[0]
    if progress is not None:
        try:
            with critical():
                progress(done)
        except KeyboardInterrupt as exc:
            if status == COMPLETE:
                way = getattr(exc, "way_out", "sigint")
                status, reason = INTERRUPTED, f"{interrupt_text(way)} at t = {done * T:.4f} s"
        except Exception:
            pass  # a progress display is not the run
    return LoopResult(
        names=[s[0] for s in specs], units=[s[1] for s in specs], descriptions=[s[2] for s in specs],
        data=sink.data() if memory else None, status=status, reason=reason, ticks_done=done, way_out=way,
    )


def _classify(exc: BaseException, k: int, done: int, T: float) -> tuple[str, str, str, int]:
    """(status, way out, reason, ticks done) of an exception that ended the loop at tick k."""
    if isinstance(exc, _Stop):
        return FAILED, "fault", str(exc), done
    if isinstance(exc, BackendFault):  # its own message (it says when, or is given the tick's time)
        text = one_line(exc)
        return FAILED, "fault", text if "t = " in text else f"{text} at t = {k * T:.4f} s", k
    if isinstance(exc, KeyboardInterrupt):
        way = getattr(exc, "way_out", "sigint")
        return INTERRUPTED, way, f"{interrupt_text(way)} at t = {k * T:.4f} s", k
    if isinstance(exc, Exception):
        return FAILED, "exception", f"{type(exc).__name__}: {one_line(exc)} at t = {k * T:.4f} s", k
    raise exc  # SystemExit, GeneratorExit: not ours to swallow


def _stop(backend) -> str:
    """backend.stop(); '' or why it failed (the run ends anyway)."""
    try:
        backend.stop()
        return ""
    except BaseException as exc:  # noqa: BLE001 - reported in the run's reason
        return f"{type(exc).__name__}: {one_line(exc)}"


def interrupt_text(way: str) -> str:
    return {"sigterm": "interrupted by SIGTERM"}.get(way, "interrupted by the user (Ctrl-C)")


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 300 else text[:297] + "..."
