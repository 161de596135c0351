"""The fixed-rate loop (MODEL.md §3): the one place where time advances.

Tick k at t_k = k*T:
  1. sample the sensors at t_k, log the backend's row k  backend.sample(k)
  2.-4. estimators, reference r(t_k), command u_k       controller.step(k, y, r_k, r'_k)
        u_k is clipped to +/- command_limit [V]
  5. log row k                                          u_k (internals: in step)
  6. hold u_k while the plant goes to t_{k+1}           backend.apply(u_k); backend.advance()

The controller never reads a clock: model time comes from k.  The loop does not
know which backend it drives.

The tick is one function, ``ticks``, run two ways: compiled, when both parts provide numba
kernels for their pieces (``compiled_tick``: every sim preset; the kernels are the ones the
parts' own methods call, composed into one cached kernel by hydrocli.core.kernels.tick_runner), or
by the interpreter over the parts' methods (a rig, a part without kernels).  The ticks of a
block run in chunks (compiled: up to COMPILED_CHUNK ticks; interpreted: 64), and between
chunks the loop looks at the wall clock, reports progress and lets a signal through, so the
ways out below stay here, the same for both.

Streaming, in bounded memory: every part logs into a block of B rows (row k mod B,
the log protocol); the reference r, r' of a block is evaluated when the block starts.
Every B ticks, and at least once a second of wall time, the rows filled since the last
hand-over are copied into a preallocated buffer of the ``sink`` (hydrocli.storage.stream: a
writer thread appends them to the run file, or memory for ``runner.simulate``).  The
loop itself never touches the file.

Ways out (``LoopResult.way_out``), each calling ``backend.stop()`` (the safe output)
first, before anything is logged or written:

    completion   all ticks ran                                  status complete
    fault        advance() reported one, a BackendFault, or a   status failed
                 non-finite command
    exception    any other exception, from any part             status failed ("Class: message at t")
    sigint       Ctrl-C                                         status interrupted
    sigterm      SIGTERM (hydrocli.run.interrupt turns it into an   status interrupted
                 Interrupted exception)

Every row logged before the way out is kept.
"""

from __future__ import annotations

import math
import time
import types
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Callable

import numpy as np

from hydrocli.backends import BackendFault
from hydrocli.core.kernels import tick_runner

COMPLETE, FAILED, INTERRUPTED = "complete", "failed", "interrupted"
WAYS_OUT = ("completion", "fault", "exception", "sigint", "sigterm")

#: rows per log block (also the HDF5 chunk length: 4096 float64 = 32 KiB, ECOSYSTEM.md)
BLOCK = 4096
#: hand the rows over at least this often [s of wall time], whatever B is
FLUSH_EVERY_S = 1.0
#: ticks between two looks at the wall clock in the interpreted tick (a power of two minus one)
_CLOCK_MASK = 63
#: ticks of one compiled chunk at most (between two looks at the clock, progress and signals:
#: 4096 ticks of the detailed plant take about 10 ms)
COMPILED_CHUNK = 4096
#: why ``ticks`` returned
OK, BAD_COMMAND, FAULT = 0, 1, 2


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
    """Keeps every row in memory (``runner.simulate``: tests, benchmarks, sweeps): one array of
    all the run's rows, each hand-over written in place (no copy beyond the engine's own)."""

    def __init__(self, n_cols: int, block: int, n_rows: int | None = None):
        self._all = np.empty((int(n_rows) + block if n_rows is not None else block, n_cols))
        self._rows = 0
        self.n_cols = n_cols
        self._block = block

    def acquire(self) -> np.ndarray:
        if self._rows + self._block > self._all.shape[0]:  # more rows than announced: grow
            grown = np.empty((max(2 * self._all.shape[0], self._rows + self._block), self.n_cols))
            grown[:self._rows] = self._all[:self._rows]
            self._all = grown
        return self._all[self._rows:self._rows + self._block]

    def submit(self, buf: np.ndarray, m: int) -> None:
        self._rows += m

    def data(self) -> np.ndarray:
        return self._all[:self._rows]


class _Stop(Exception):
    """A fault the loop itself found (non-finite command, advance() fault string)."""


def run_loop(backend, controller, reference: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], n: int,
             T: float, command_limit: float, ref_unit: str, sink=None, block: int = BLOCK,
             progress: Callable[[int], None] | None = None, progress_every: int = 500,
             guard=None, tick: str = "auto") -> LoopResult:
    """Run n ticks of period T [s].

    ``reference(t)`` gives (r, r') at the times t of one block; ``sink`` receives the rows
    (``acquire() -> buffer``, ``submit(buffer, rows)``; a ``MemorySink`` when None, and then
    ``LoopResult.data`` holds them).  ``guard`` (hydrocli.run.interrupt.Guard) holds a signal back
    while a block is handed over and while the loop winds down, so a second Ctrl-C cannot
    skip the safe stop or tear a block.

    ``tick``: ``auto`` runs the tick compiled when both parts provide a kernel for it
    (``compiled_tick``), else in the interpreter; ``python`` always in the interpreter;
    ``compiled`` requires the kernels.  Either way the tick is the one function ``ticks``, and
    the rows are the same, bit for bit (tests/test_tick.py).
    """
    critical = guard.critical if guard is not None else nullcontext
    hold = guard.hold if guard is not None else nullcontext
    specs = signal_specs(backend, controller, ref_unit)
    n = int(n)
    B = max(1, min(int(block), n))
    memory = sink is None
    if memory:
        sink = MemorySink(len(specs), B, n)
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

    # the tick itself: compiled over the parts' kernels when both provide one, else the
    # interpreter runs the same function (``ticks``) over their methods
    if tick not in ("auto", "python", "compiled"):
        raise ValueError(f"tick: {tick!r} (allowed: auto, python, compiled)")
    if tick == "compiled" and compiled_tick(backend, controller, probe=True) is None:
        raise ValueError("tick: compiled: a part of this run provides no compiled tick")
    pe = int(progress_every) if progress is not None else 0
    at = np.zeros(1, dtype=np.int64)  # the tick a chunk is at (where an exception came from)
    lim = float(command_limit)
    clock = time.monotonic
    status, reason, way, k, k0, done = COMPLETE, "", "completion", 0, 0, 0
    try:  # (composing the compiled tick is inside: a failure there ends the run like any other)
        fast = None if tick == "python" else compiled_tick(backend, controller)
        py_ticks = python_tick(backend, controller) if fast is None else None
        chunk = COMPILED_CHUNK if fast is not None else _CLOCK_MASK + 1
        controller.init(backend.sample(0))
        last = clock()
        for k0 in range(0, n, B):
            m = min(B, n - k0)
            t_blk[:m] = np.arange(k0, k0 + m) * T
            r_b, rd_b = reference(t_blk[:m])
            r_blk[:m], rd_blk[:m] = r_b, rd_b
            u_log[:] = np.nan
            if fast is not None:  # run(S, C, A, ...): the parts' kernel arguments for this block
                run, head = fast.block(k0)
                r_in, rd_in = r_blk, rd_blk
            else:  # ticks over the parts' methods
                run, head = py_ticks, (None, None, None)
                r_in, rd_in = r_b.tolist(), rd_b.tolist()
            j = 0
            while j < m:
                j1 = _chunk_end(k0, j, m, chunk, pe)
                try:
                    jj, why, fault = run(*head, k0, j, j1, r_in, rd_in, lim, u_log, at)
                except BaseException:
                    k = k0 + int(at[0])
                    raise
                if why != OK:
                    k, done = k0 + jj, k0 + jj + 1
                    if why == BAD_COMMAND:
                        raise _Stop(f"controller returned a non-finite command at t = {k * T:.4f} s")
                    text = fault if isinstance(fault, str) else backend.fault_text(int(fault))
                    raise _Stop(f"{text} at t = {(k + 1) * T:.4f} s")
                k = k0 + j1
                if pe and (k - 1) % pe == 0:
                    progress(k - 1)
                if clock() - last >= FLUSH_EVERY_S:
                    hand(k0, k)
                    last = clock()
                j = j1
            if k < n:  # the last block is handed over after the safe stop
                hand(k0, k)
                last = clock()
        done = k = n
    except BaseException as exc:  # every way out: the safe output first
        with hold():
            stop_error = _stop(backend)
            status, way, reason, done = _classify(exc, k, done, T)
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


#: the parts' pieces of the tick, global names in ``ticks``: ``bind_tick`` gives a copy of ``ticks``
#: that sees the parts' methods under them, hydrocli.core.kernels.tick_runner one that sees their kernels
sample = step = advance = None


def ticks(S, C, A, k0, j0, j1, r, rd, lim, u_log, at):
    """Ticks k0+j0 .. k0+j1-1 of the block that starts at k0: THE tick (module docstring, 1.-6.).

    The one copy of it, run two ways (one code object; only the functions its globals
    ``sample``, ``step``, ``advance`` name differ): by the interpreter over the parts' methods
    (``python_tick``), or compiled by numba over the parts' kernels, each given its arguments
    S, C, A (hydrocli.core.kernels.tick_runner: numba caches a kernel that calls kernels named as
    globals, not one that takes them as arguments).  r, rd are the block's reference, u_log its
    command column; at[0] is the tick under way, so an exception can say where.  Returns
    (j1, OK, 0) after the last tick, or at tick k0+j (j, BAD_COMMAND, 0) for a non-finite
    command (logged) and (j, FAULT, fault) for a fault from advance (a string, or a backend's
    code for ``fault_text``).
    """
    for j in range(j0, j1):
        k = k0 + j
        at[0] = j
        y = sample(k, S)
        u = step(k, y, r[j], rd[j], C)
        if not math.isfinite(u):
            u_log[j] = u
            return j, BAD_COMMAND, 0
        u = lim if u > lim else (-lim if u < -lim else u)
        u_log[j] = u
        fault = advance(k, u, A)
        if fault:
            return j, FAULT, fault
    at[0] = j1  # all done: an interrupt from here on is after these ticks
    return j1, OK, 0


def bind_tick(sample_, step_, advance_):
    """``ticks`` seeing the given functions as ``sample(k, S)``, ``step(k, y, r, r', C)`` and
    ``advance(k, u, A)``."""
    g = dict(ticks.__globals__, sample=sample_, step=step_, advance=advance_)
    return types.FunctionType(ticks.__code__, g, "ticks", ticks.__defaults__, ticks.__closure__)


def python_tick(backend, controller):
    """``ticks`` over the parts' methods (the Backend and Controller protocols)."""
    sample_, step_, apply_, advance_ = backend.sample, controller.step, backend.apply, backend.advance

    def sample_k(k, S):
        return sample_(k)

    def step_k(k, y, r, r_dot, C):
        return step_(k, y, r, r_dot)

    def advance_k(k, u, A):
        apply_(u)
        return advance_()

    return bind_tick(sample_k, step_k, advance_k)


def _chunk_end(k0: int, j: int, m: int, chunk: int, pe: int) -> int:
    """End (exclusive, in the block) of the chunk from row j: at the block's end, at the next
    multiple of ``chunk`` ticks, or just after the next tick that reports progress (k % pe == 0)."""
    k = k0 + j
    end = min(m, (k // chunk + 1) * chunk - k0)
    if pe:
        kp = -(-k // pe) * pe  # the next k >= this tick with k % pe == 0
        end = min(end, kp - k0 + 1)
    return end


class _Compiled:
    """The compiled tick of one run: the composed kernel and the parts' kernel arguments."""

    def __init__(self, run, sample, step, advance):
        self.run, self.sample, self.step, self.advance = run, sample, step, advance

    def block(self, k0: int):
        """(run, (S, C, A)) for the ticks of the block that starts at k0."""
        return self.run, (self.sample.args(k0), self.step.args(k0), self.advance.args(k0))


def compiled_tick(backend, controller, probe: bool = False) -> _Compiled | bool | None:
    """The compiled tick when both parts provide kernels for it (``backend.tick_kernels()`` ->
    (sample, advance), ``controller.tick_kernel()`` -> step, each a hydrocli.core.kernels.Kernel or
    None), else None: the interpreter runs the tick (a rig backend, a part without kernels).
    ``probe``: only say whether there is one (True or None), composing nothing."""
    bk = getattr(backend, "tick_kernels", None)
    ck = getattr(controller, "tick_kernel", None)
    if bk is None or ck is None:
        return None
    parts, step = bk(), ck()
    if parts is None or step is None:
        return None
    if probe:
        return True
    sample, advance = parts

    return _Compiled(tick_runner(sample, step, advance), sample, step, advance)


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
        return FAILED, "exception", f"{exc_text(exc)} at t = {k * T:.4f} s", k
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


def exc_text(exc: BaseException) -> str:
    """'<type>: <message>' of an exception, with the one it came from (its cause, or the one
    being handled when it was raised): a SystemError that CPython raises for a C function
    that returned with an exception pending names that exception only there."""
    text = f"{type(exc).__name__}: {one_line(exc)}"
    cause = exc.__cause__ if exc.__cause__ is not None else (None if exc.__suppress_context__ else exc.__context__)
    if cause is not None and cause is not exc:
        text += f" (from {type(cause).__name__}: {one_line(cause)})"
    return text
