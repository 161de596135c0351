"""The CLI process's start and end: what a short process skips (a run in under a second).

**The collector.**  A command's start-up imports numba, pydantic and h5py and loads kernels:
hundreds of thousands of objects, nearly all of them alive until the process ends.  With
CPython's default thresholds (700, 10, 10) the collector walks them again and again: for a
10 s ``hydroservo run`` about 300 young, 26 middle and 2 full collections, 100-140 ms of a
1 s process, for about a thousand objects of garbage (numba's loading of cached kernels;
reference counting frees the rest), which then stay frozen.  A numba compile (a cache miss)
is different: it leaves some 100 000 objects in cycles, so ``resume_when_numba_compiles``
(``hydrocli.run.build.build``) resumes the collector the moment one starts.
So ``hydrocli.cli.entry`` calls ``pause`` first thing, and the collector is resumed, with
everything made so far frozen (``gc.freeze``: never walked again), where a command's own
work begins:

* at once (the CLI's root callback) for every command that may run long or allocate
  reference cycles: plot (matplotlib's figures are cyclic), sweep, watch, the analysis
  commands, import, export, rig;
* after the loop for ``run`` and ``rerun`` (``hydrocli.run.runner``): the loop makes no cyclic
  garbage on any shipped preset (tests/test_lifecycle.py), and a rig's loop runs with the
  collector off anyway (``realtime.gc_off``, hydrocli.backends.pacing);
* never for the short ones (``SHORT``: validate, params, list, show, rm, tag, note; ``--help``).

**The exit.**  After ``main`` has flushed its output, the interpreter's finalization (module
teardown of every numba, LLVM and pydantic object, HDF5's and LLVM's C exit handlers) costs
another 100-200 ms (the numba floor pays about 0.2 s of it too).  ``exit_now`` skips it for
the short commands, run/rerun and sweep (``ENDS_NOW``): it runs the Python exit handlers (``atexit``), flushes
stdout and stderr and ends the process with ``os._exit`` -- only when nothing can need the
rest: no other live thread that is not a daemon, no child process, no HDF5 file still open,
and no tracer or profiler (coverage, cProfile, a debugger) installed.  Otherwise it returns
and the interpreter exits as usual.

A process that never called ``pause`` (a library user's script or notebook, a script that
calls ``hydrocli.cli.main()``, a sweep's worker, tests through CliRunner) is never touched:
``resume`` then does nothing, and only ``hydrocli.cli.entry`` (the console script and
``python -m hydrocli``) pauses and may call ``exit_now``.
"""

from __future__ import annotations

import gc
import os
import sys
import threading

from hydrocli.core import jit

#: commands that keep the collector paused to their end, and may end with ``exit_now``: the
#: short ones, and run/rerun, whose runner resumes the collector after the loop
SHORT = frozenset({"run", "rerun", "validate", "params", "list", "show", "rm", "tag", "note"})
#: commands that may end with ``exit_now``: the short ones, and sweep (its workers, and the
#: pool's fork server, are stopped by then: the server at exit, by its exit handler; a Dask
#: cluster's processes are children and keep the usual exit)
ENDS_NOW = SHORT | {"sweep"}

_paused = False
#: the command the CLI runs (``command``); None before its root callback (``--help``)
_command: str | None = None


def command(name: str | None) -> None:
    """The CLI's root callback: ``name`` runs now; resume the collector unless it is ``SHORT``."""
    global _command
    _command = name
    if name not in SHORT:
        resume()


def pause() -> None:
    """Stop automatic collection, if it runs (the CLI's start-up)."""
    global _paused
    if gc.isenabled():
        gc.disable()
        _paused = True


def resume() -> None:
    """Freeze what exists and collect again, if ``pause`` stopped it; otherwise nothing."""
    global _paused
    if _paused:
        _paused = False
        gc.freeze()
        gc.enable()


def paused() -> bool:
    """True between ``pause`` and ``resume``."""
    return _paused


_listening = False


def resume_when_numba_compiles() -> None:
    """While paused, resume the collector as soon as numba starts compiling (a cache miss: the
    first run after install or an edit).  A compile takes seconds and leaves some 100 000
    objects in reference cycles; paused through it, a cold run's peak memory grew by about
    100 MB (283 -> 388 MB on rig_ch4), and freezing would keep that garbage to the end."""
    global _listening
    if not _paused or _listening:
        return
    _listening = True
    jit.when_imported(_listen)  # (a command that builds and runs nothing, validate, imports no numba)


def _listen() -> None:
    from numba.core import event

    class _Resume(event.Listener):
        def on_start(self, ev):
            resume()

        def on_end(self, ev):
            pass

    event.register("numba:compile", _Resume())


def why_not_exit_now() -> str:
    """'' if the process may end without the interpreter's finalization, else why not."""
    if _command is not None and _command not in ENDS_NOW:
        return f"'{_command}' is not a command that ends without it"
    if sys.gettrace() is not None or sys.getprofile() is not None or _monitored():
        return "a tracer or profiler is installed"
    main = threading.main_thread()
    if any(t is not main and t.is_alive() and not t.daemon for t in threading.enumerate()):
        return "a thread that is not a daemon is alive"
    mp = sys.modules.get("multiprocessing")
    if mp is not None and mp.active_children():
        return "a child process is alive"
    h5f = getattr(sys.modules.get("h5py"), "h5f", None)
    if h5f is not None and h5f.get_obj_count(h5f.OBJ_ALL, h5f.OBJ_FILE):
        return "an HDF5 file is open"
    return ""


def _monitored() -> bool:
    """A tool registered with ``sys.monitoring`` (Python 3.12+: cProfile, coverage's sysmon
    core and debuggers use it, and ``sys.getprofile()`` no longer shows them)."""
    mon = getattr(sys, "monitoring", None)
    if mon is None:
        return False
    return any(mon.get_tool(i) is not None for i in range(6))  # (ids 0-5: debugger .. optimizer)


def exit_code(code) -> int:
    """The exit status Python gives ``sys.exit(code)``: None 0, an int itself, else 1 (printed)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    try:
        if sys.stderr is not None:
            print(code, file=sys.stderr)
    except (OSError, ValueError):
        pass
    return 1


def exit_now(code) -> None:
    """End the process now with ``sys.exit(code)``'s status, after the Python exit handlers and
    a flush of stdout and stderr, if ``why_not_exit_now`` finds nothing against it; else return
    (the caller then exits as usual).  A flush that fails ends it normally too, so the caller
    reports it."""
    if why_not_exit_now():
        return
    import atexit

    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)  # (CPython's; elsewhere the usual exit)
    if run_exit_handlers is None:
        return
    run_exit_handlers()
    if why_not_exit_now():  # (an exit handler started something)
        return
    try:
        for stream in (sys.stdout, sys.stderr):
            if stream is not None:  # (None: the process started with it closed)
                stream.flush()
    except (OSError, ValueError):
        return
    status = exit_code(code)
    try:
        if sys.stderr is not None:
            sys.stderr.flush()
    except (OSError, ValueError):
        pass
    os._exit(status)
