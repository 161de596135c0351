"""The local pool's fork server (Linux): every worker forked from one process that has imported
the package and set numba up, once for all of them.

A worker forked from the sweep's own process sets up numba's typing and target contexts itself
(0.07-0.10 s of CPU: numba imports its implementations) and loads h5py, the judge's kernels
and its kind of experiment's with its first point: per worker, on cores the parent needs to
read the sweep.  So when a command line runs a sweep's points on the local pool (``wanted``), the
process entry (hydrocli.launch) calls ``start`` before it imports the CLI: multiprocessing's
fork server starts and imports ``hydrocli.sweep.preload``, which does all of that once, on
another core, while this process imports the CLI and reads the sweep (on 2 cores the first
result of ``rig_ch4`` comes about 0.1 s sooner, and a worker's first point costs 28 ms of CPU
instead of 50; the server's own imports take about what the second worker's set-up saves).
``LocalPool`` forks its workers from it (``method``), each ready in milliseconds.  The server reports each worker's
exit code to the pool (multiprocessing's forkserver protocol), so a worker's death, a timeout
and Ctrl-C are handled as with a plain fork; a worker still dies with the server (its parent
death signal), and the server with this process.  At this process's exit the server is ended
at once (``stop``) rather than left to tear numba down while it holds the command's output
pipes open.

Everything else (a library user's pool, a test through CliRunner, other systems, a server that
could not start) forks from, or spawns, the calling process as before.

Imports only the standard library: the process entry calls it first.
"""

from __future__ import annotations

import atexit
import os
import signal
import sys

#: the module the server imports before it forks any worker
PRELOAD = "hydrocli.sweep.preload"

#: the ``hydroservo sweep`` commands that run no points (``sweep TARGET`` means ``sweep run TARGET``;
#: tests/test_sweep_server.py checks this against the CLI's commands)
NOT_RUN = frozenset({"status", "show", "regenerate", "plot"})

#: the environment variable that tells the server the sweep's target (``start``'s ``target``)
TARGET_ENV = "HYDROSERVO_SWEEP_TARGET"

_started = False


def after_options(argv: list[str]) -> list[str]:
    """``argv`` from its command on: the options every command takes, given before it
    (``--runs-dir DIR``, ``--runs-dir=DIR``), left out."""
    i = 0
    while i < len(argv) and argv[i].startswith("--runs-dir"):
        i += 1 if "=" in argv[i] else 2
    return argv[i:]


def target(argv: list[str]) -> str | None:
    """The sweep's TARGET in the command line ``argv`` when it comes first (``sweep [run] TARGET
    ...``, the usual spelling), else None (the server then warms up on nothing: each worker
    loads its kernels with its first point)."""
    rest = _run_args(argv)
    return rest[0] if rest and not rest[0].startswith("-") else None


def _run_args(argv: list[str]) -> list[str]:
    """The arguments of ``sweep [run]`` in ``argv`` (``--runs-dir DIR`` before or after ``sweep``
    or ``run`` left out), or [] when ``argv`` is no sweep."""
    argv = after_options(argv)
    if argv[:1] != ["sweep"]:
        return []
    rest = after_options(argv[1:])
    return after_options(rest[1:]) if rest[:1] == ["run"] else rest


def wanted(argv: list[str]) -> bool:
    """Whether the command line ``argv`` (the program's arguments) runs a sweep's points on the
    local pool: ``sweep [run] TARGET ...`` without --help, --dry-run or another executor.  When
    unsure it says no (the pool then forks its workers from this process, as a library's does)."""
    rest = _run_args(argv)
    if not rest or rest[0] in NOT_RUN or rest[0].startswith("-"):
        return False
    for i, a in enumerate(rest):
        if a in ("--help", "-h", "--dry-run"):
            return False
        if a in ("--executor", "-e"):
            executor = rest[i + 1] if i + 1 < len(rest) else ""
        elif a.startswith("--executor="):
            executor = a.split("=", 1)[1]
        elif a.startswith("-e") and not a.startswith("--") and len(a) > 2:
            executor = a[2:]
        else:
            continue
        if executor != "local":
            return False
    return True


def start(target: str | None = None) -> bool:
    """Start the fork server now (Linux; idempotent); False if it cannot (the pool forks from
    this process then).  ``target``: the sweep's file or config (``target``), whose base config
    the server loads the kernels of (hydrocli.sweep.preload), so that its workers need not;
    passed in the server's environment (``TARGET_ENV``), which this process does not keep."""
    global _started
    if _started:
        return True
    if not sys.platform.startswith("linux"):
        return False
    import multiprocessing as mp
    from multiprocessing import forkserver, resource_tracker

    had = os.environ.get(TARGET_ENV)
    if target:
        os.environ[TARGET_ENV] = str(target)
    try:
        mp.get_context("forkserver").set_forkserver_preload([PRELOAD])
        resource_tracker.ensure_running()  # (first: it unblocks SIGINT once it has started its process)
        # the server starts with SIGINT blocked (a mask survives exec), as multiprocessing starts its
        # resource tracker: a Ctrl-C while it imports the preload would print its traceback
        # after this process's one line; here the signal waits until the spawn has returned
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            forkserver.ensure_running()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    except (OSError, ValueError):
        return False
    finally:
        if had is None:
            os.environ.pop(TARGET_ENV, None)
        else:
            os.environ[TARGET_ENV] = had
    _started = True
    atexit.register(stop)
    return True


def die_with_parent() -> None:
    """Linux: have the kernel SIGKILL this process when its parent dies (``PR_SET_PDEATHSIG``):
    a pool's worker, and the fork server, whose workers hold its pipe open."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


#: SIGTERM's disposition before ``ignore_sigterm`` (this process is the fork server), else None
_sigterm_before = None


def ignore_sigterm() -> None:
    """The fork server ignores SIGTERM: one sent to the whole process group (a service manager's
    stop, ``kill -- -PGID``) would end it, and its workers with it (their parent death signal),
    taking the busy points' interrupted runs along; the command's own SIGTERM handling decides
    (it stops the server at exit, with SIGKILL, and the server dies with it)."""
    global _sigterm_before
    if _sigterm_before is None:
        _sigterm_before = signal.signal(signal.SIGTERM, signal.SIG_IGN)


def restore_sigterm() -> None:
    """In a worker forked from the fork server: SIGTERM as it was before ``ignore_sigterm``."""
    global _sigterm_before
    if _sigterm_before is not None:
        signal.signal(signal.SIGTERM, _sigterm_before)
        _sigterm_before = None


def started() -> bool:
    return _started


def pid() -> int | None:
    """The process id of the fork server running now (None if this process started none)."""
    if not _started:
        return None
    from multiprocessing import forkserver

    return getattr(forkserver._forkserver, "_forkserver_pid", None)


def ended(server_pid: int | None, within: float = 0.0) -> bool:
    """Whether the fork server ``server_pid`` (``pid``: the one that forked a given worker) has
    ended, waiting up to ``within`` seconds for it (its workers' pipes close while it is still
    exiting).  It is not reaped here: multiprocessing reaps it, and starts another for the next
    worker."""
    if server_pid is None:
        return False
    import time

    deadline = time.monotonic() + within
    while True:
        try:
            if os.waitid(os.P_PID, server_pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None:
                return True
        except (ChildProcessError, OSError):  # (reaped already: multiprocessing saw it gone)
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)


def method(default: str) -> str:
    """The start method the local pool uses: the fork server's when it was started, else ``default``."""
    return "forkserver" if _started else default


def stop() -> None:
    """End the server now and fork from this process again (the pool's default): SIGKILL, then
    multiprocessing's own stop, which reaps it and removes its socket.  Called at this process's
    exit too: the server holds nothing but imported modules, and the pool has stopped its
    workers; left to itself it would exit after this process, tearing numba's modules down
    (0.1-0.2 s) with the command's stdout and stderr still open (a pipe reader,
    ``hydroservo sweep ... | jq``, would wait for it)."""
    global _started
    if not _started:
        return
    from multiprocessing import forkserver

    running = pid()
    _started = False
    if running is not None:
        try:
            os.kill(running, signal.SIGKILL)
        except OSError:
            pass
    try:
        forkserver._forkserver._stop()
    except (AttributeError, OSError):
        pass
