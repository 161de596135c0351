"""Ctrl-C and SIGTERM while a run is made: one exception, raised only where it is safe.

``Guard`` installs one handler for SIGINT and SIGTERM.  Outside a critical section the
handler raises ``Interrupted`` (a ``KeyboardInterrupt`` carrying ``way_out`` = ``sigint``
or ``sigterm``), which the engine turns into an ``interrupted`` run with its rows.  Inside
``critical()`` (handing a block to the writer, creating or finishing the run file) the
signal is only recorded, and raised when the outermost section ends, so a file is never
left half-made by a signal; ``hold()`` records without ever raising (the final write:
the caller reads ``pending``).

A SIGTERM sent while Python starts, before the handler is installed, still ends the
process with 143: ``install_early`` is called first thing by the CLI to keep that window
to the interpreter's own start-up.
"""

from __future__ import annotations

import signal as _signal
import threading
from contextlib import contextmanager

WAY_OUT = {_signal.SIGINT: "sigint", _signal.SIGTERM: "sigterm"}


class Interrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM; ``way_out`` says which."""

    def __init__(self, way_out: str = "sigint"):
        super().__init__(way_out)
        self.way_out = way_out


def _early(signum, frame):
    """Before a run has started there is nothing to keep: say so and leave at once (typer would
    swallow a KeyboardInterrupt raised during its start-up and exit 130 without a word)."""
    import os
    import sys

    way = WAY_OUT.get(signum, "sigint")
    text = before_run_line(Interrupted(way)) if sys.argv[1:2] == ["run"] else \
        f"interrupted ({'SIGTERM' if way == 'sigterm' else 'Ctrl-C'})"
    try:
        os.write(2, (text + "\n").encode())
    finally:
        os._exit(130)


def install_early() -> None:
    """Ctrl-C and SIGTERM before a run starts: one line and exit 130 (never 143, never a
    traceback).  ``Guard`` takes over while a run is made, and gives these back after."""
    if threading.current_thread() is threading.main_thread():
        _signal.signal(_signal.SIGTERM, _early)
        _signal.signal(_signal.SIGINT, _early)


#: how many frames up the stack ``_in_c_callback`` looks for a finalizer
FINALIZER_DEPTH = 64


def _in_c_callback(frame) -> bool:
    """True where an exception raised by a signal handler would be printed ("Exception ignored
    in ...", a traceback) and dropped rather than raised: inside a ctypes callback of llvmlite
    (numba compiling or caching a kernel), or anywhere within an object's finalizer
    (``__del__``, up to ``FINALIZER_DEPTH`` frames up: llvmlite frees its LLVM objects so, with
    numba's event hooks running inside).  The signal is held for the next safe point instead
    (the end of the block being logged, or the end of the loop)."""
    if frame is None:
        return False
    if "llvmlite" in frame.f_code.co_filename:
        return True
    f = frame
    for _ in range(FINALIZER_DEPTH):
        if f is None:
            return False
        if f.f_code.co_name == "__del__":
            return True
        f = f.f_back
    return False


#: the way of the first SIGINT or SIGTERM this process received since ``defer_signals`` (None:
#: none yet, or the process does not defer); [False] while it does not defer
_deferred: list = [False]


#: [True] while a deferring process waits for work (``idle``): a signal then raises at once
_idle: list = [False]


def _record(signum, frame) -> None:
    way = WAY_OUT.get(signum, "sigint")
    if _deferred[0] is None:
        _deferred[0] = way
    if _idle[0]:
        raise Interrupted(way)


def defer_signals() -> None:
    """From now on, a SIGTERM (or SIGINT) that comes while no run's ``Guard`` is installed is only
    recorded (``deferred``), and one that comes during a run is recorded as well as acted on:
    a sweep's worker, which must report the point it ran before it stops, and must not start
    another once told to stop.  A ``Guard`` entered after one was recorded starts with it
    pending, so a run that was about to start when the signal came stops before its first tick
    (hydrocli.run.runner: nothing stored).  Main thread only."""
    if threading.current_thread() is threading.main_thread():
        _deferred[0] = None
        for s in (_signal.SIGINT, _signal.SIGTERM):
            if _signal.getsignal(s) is not _signal.SIG_IGN:
                _signal.signal(s, _record)


def deferred() -> str | None:
    """The way (``sigint``/``sigterm``) of the first signal recorded since ``defer_signals``, or None."""
    return _deferred[0] or None


@contextmanager
def idle():
    """While a deferring process waits for its next work: a signal raises ``Interrupted`` at once
    (one recorded before raises on entry), as there is nothing to report."""
    if _deferred[0]:
        raise Interrupted(_deferred[0])
    _idle[0] = True
    try:
        yield
    finally:
        _idle[0] = False


class Guard:
    """Signal handling for one run (a context manager; puts the previous handlers back)."""

    def __init__(self):
        self.depth = 0
        self.holding = 0
        self.pending: str | None = None
        self._prev: dict = {}

    def _handler(self, signum, frame):
        way = WAY_OUT.get(signum, "sigint")
        if _deferred[0] is None:  # (a deferring process: it stops once this run is reported)
            _deferred[0] = way
        if self.depth or self.holding or _in_c_callback(frame):
            self.pending = self.pending or way
            return
        raise Interrupted(way)

    def __enter__(self) -> "Guard":
        if threading.current_thread() is threading.main_thread():
            for s in (_signal.SIGINT, _signal.SIGTERM):
                self._prev[s] = _signal.signal(s, self._handler)
            if _deferred[0]:  # (recorded before this run's handler was installed: see ``defer_signals``)
                self.pending = self.pending or _deferred[0]
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._prev.items():
            _signal.signal(s, h)
        self._prev.clear()

    @contextmanager
    def critical(self):
        """Hold signals back; raise the first one held when the outermost section ends."""
        self.depth += 1
        try:
            yield
        finally:
            self.depth -= 1
        if self.depth == 0 and not self.holding and self.pending:
            way, self.pending = self.pending, None
            raise Interrupted(way)

    @contextmanager
    def hold(self):
        """Hold signals back and never raise them: the caller reads (and clears) ``pending``."""
        self.holding += 1
        try:
            yield
        finally:
            self.holding -= 1

    def take(self) -> str | None:
        way, self.pending = self.pending, None
        return way


def hold_from_now() -> Guard:
    """A Guard that holds every signal from now on (the run is stored; what is left is to
    report it): read ``pending`` at the end.  It stays installed until the process exits."""
    g = Guard()
    g.holding = 1
    g.__enter__()
    return g


def before_run_line(exc: BaseException) -> str:
    way = getattr(exc, "way_out", "sigint")
    return f"interrupted ({'SIGTERM' if way == 'sigterm' else 'Ctrl-C'}) before the run started: nothing stored"
