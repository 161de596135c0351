"""Where the points run: a local pool of long-lived workers (default) or Dask.

Both call ``run_point`` for each point, which runs ``runner.execute`` (so a point's run is
an ordinary run) and reads the committed file back into a journal row; both report to the
parent through ``on_result(key, row)``, and only the parent writes the journal and tables.

``LocalPool``: one worker process per core (on Linux forked from the fork server that
``hydroservo sweep`` starts, hydrocli.sweep.server, which has numba set up and the judge's
kernels loaded, else from the parent, which has numba and the package imported; spawned
elsewhere), each starting numba's compiler as soon as it exists (``start_numba``: nothing to
do in a server's worker), loading the kernels once (a three-tick warm-up per kind of
experiment) and then running many points.  ``start(root, warm)`` starts them before ``run``
(``hydroservo sweep`` does so before it reads the sweep, and gives them the config to warm up
on, ``warm_up(cfg)``, once it has one); ``close`` kills them if ``run`` never comes.  A worker
says when a point starts only for a bundle's first point and one that loads kernels first
(the others start as the one before ends), and when each ends with its row.  Points go out
in bundles of about ``bundle_s`` seconds of work (estimated from the points finished so
far), one bundle queued ahead of the running point, so a pipe round trip is paid per
bundle, not per short point, and a worker never waits for the parent, which reads the
results every ``DRAIN_S`` or so rather than waking for each.  The parent
watches every worker: a point that raises is recorded as ``error``; a worker that dies
(``os._exit``, SIGKILL, a segfault) has its running point recorded as ``worker_died``
and is replaced; a point past ``timeout`` seconds has its worker killed, is recorded as
``timeout``, and the worker is replaced.  Workers ignore SIGINT: on Ctrl-C the parent
sends them SIGTERM, which ``runner.execute`` turns into an interrupted run (stored,
status ``interrupted``), and collects those rows before it re-raises.

``DaskExecutor``: ``client.submit(dask_points, ...)`` on a scheduler (``address``) or on a
LocalCluster of ``workers`` single-threaded processes.  A task is a bundle of points of about
``bundle_s`` seconds of work, sized as the local pool's are (the first points one per task;
then from the median wall time of the points finished), so the scheduler's 0.2-1 ms and
the worker's round trip per task are paid per bundle, not per 20-ms point: with one task
per point a scheduler's 1,000-5,000 tasks a second would cap a cluster at that many points
a second.  A window of tasks ahead (``DASK_WINDOW``, or ``DASK_PER_THREAD`` per worker
thread), refilled as they finish.  Each worker process loads the kernels once
(``dask_point``'s warm-up).  Results stream back as the tasks finish (``as_completed``):
the rows, and under ``keep: preview`` the previews' bytes, which the parent writes; a point
that keeps its run file (``keep: all``, or a failed or not-stable point) writes it from its
worker into the runs folder, which must then be visible to the workers (a shared file
system on a cluster).  A task whose worker died is retried by Dask; a bundle that still
fails is split and its points sent again one per task, so the point that kills its worker
is the one reported as ``worker_died``.  A point that stored its run file records its row in
the command's folder of kept rows (``KeptRows``, on the runs folder the workers share): a
bundle that Dask runs again, and the split of one that failed, take those rows instead of
running the points again, so no point leaves two run files.  ``timeout`` is not offered with
Dask: it cannot stop a running task.
"""

from __future__ import annotations

import importlib.util
import json
import multiprocessing as mp
import os
import re
import select
import shutil
import signal
import sys
import threading
import time
import traceback
from collections import deque
from multiprocessing.connection import wait
from pathlib import Path
from typing import Callable

import numpy as np

from hydrocli.sweep.manifest import FAILED, INTERRUPTED
from hydrocli import storage
from hydrocli.core.memory import keep_freed_memory
from hydrocli.judge import fit_kernels
from hydrocli.run import interrupt, runner
from hydrocli.run.engine import exc_text, interrupt_text
from hydrocli.run.interrupt import Guard
from hydrocli.sweep import keys as _keys
from hydrocli.sweep import policy
from hydrocli.sweep import server
from hydrocli.sweep.manifest import SweepDir, SweepError, result_row
from hydrocli.sweep.tasks import Task, TaskQueue, queue_of


#: Linux forks the workers from the parent, which has imported numba and the package already
#: (start-up in milliseconds); elsewhere they are spawned (each imports them once)
START_METHOD = "fork" if sys.platform.startswith("linux") else "spawn"

#: the parent reads the workers' results in batches, about this often, instead of waking for
#: each point: a wake-up per ten-second point cost it about 0.1 ms of CPU more, on a core a
#: worker needs (0.27 against 0.17 ms a result); it does not wait while a worker could run out
#: of queued points meanwhile, nor while results pour in (short points: their rows would fill
#: the pipes)
DRAIN_S = 0.05

#: the points whose median wall time sizes the bundles and the batched reads: the last this many
#: (a sorted copy per result; of every point so far, a 10,000-point sweep's parent spent seconds sorting)
RECENT = 101

#: how long the local pool waits for its first worker from the fork server before it does the
#: caller's other work meanwhile (``LocalPool._fork``): a server that has loaded forks one in
#: 5-10 ms, one that is still loading takes up to a second
SERVER_WAIT_S = 0.02

#: how many tasks the local pool makes at a time while it waits for its workers (``LocalPool._fork``):
#: a few milliseconds of work, so the workers are taken as they come
MAKE_AHEAD = 16

#: the Dask executor keeps this many tasks submitted ahead, at least, or ``DASK_PER_THREAD`` per
#: worker thread of the cluster, refilled as they finish
DASK_WINDOW, DASK_PER_THREAD = 64, 4

#: the most points a Dask task holds (``DaskExecutor``'s bundles)
DASK_BUNDLE_MAX = 256

#: how long the Dask executor tries to reach a scheduler (``--scheduler``) before it gives up
CONNECT_S = 20.0


def _one_line(exc: BaseException) -> str:
    return exc_text(exc)[:400]


def _without_addresses(text: str) -> str:
    """``text`` without the memory addresses of objects' reprs (' object at 0x7f...')."""
    return re.sub(r"<([\w.]+) object at 0x[0-9a-f]+>", r"\1", text)


def run_point(task: Task, root: str, on_store: Callable[[str], None] | None = None) -> dict:
    """Run one point and return its journal row (never raises for a point's own failure).

    The run is held in memory and stored as a run file only as the keep policy says
    (hydrocli.sweep.policy); the row has the checksum of its signals (``signals_hash``), the
    model version, and what was kept (``kept``: run, preview or none).  A kept run's file is
    recorded in the sweep's own index of files (``SweepDir.record_file``) before its folder
    is published, and then given to ``on_store(run_id)``, if given; the row carries its
    runs-index entry (``_index``) for the parent to record; a preview goes back in the row
    (``_preview``, .npz bytes) for the parent to write."""

    t0, c0 = time.perf_counter(), time.process_time()
    try:
        sd = SweepDir(Path(root), str(task.attrs.get("sweep", "")))

        def stored(run_id: str) -> None:
            sd.record_file(task.key, run_id)
            if on_store is not None:
                on_store(run_id)

        out = runner.execute(task.cfg, Path(root), extra_attrs=task.attrs, config_text=task.config_text or None,
                             keep=policy.keeps_whole(task.keep), on_store=stored)
        if out.stored and (out.stored_instead or out.storage_failed or out.attrs is None):
            row = result_row(storage.info(Path(root), out.run_id))  # not where it should be: as a reader sees it
        else:  # the attributes and metrics just written (the row a rebuild reads back from the file)
            # (in the file's order: HDF5 lists a group's members by name)
            mets = {k: (float(out.metrics[k][0]), str(out.metrics[k][1])) for k in sorted(out.metrics)}
            row = result_row(storage.RunInfo(out.run_id, out.path, out.attrs, mets))
        signals = out.signals
        if signals is None and out.stored:  # (a run too long to be held in memory: read back)
            signals = storage.load_signals(out.path)[0]
        if signals is not None:
            row["signals_hash"] = policy.signals_hash(signals)
        row["model_version"] = _keys.model_version()
        row["kept"] = "run" if out.stored else ("preview" if task.keep == "preview" and signals is not None
                                                else "none")
        if row["kept"] == "preview":
            row["_preview"] = policy.preview(signals)
        if out.stored and not out.storage_failed:
            row["_index"] = storage.entry_json(out.run_id, out.attrs, out.metrics, out.params)
        row["loop_cpu_s"] = out.loop_cpu_s
    except Exception as exc:  # a point that raises: recorded, the sweep goes on
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""
        row = {"key": task.key, "state": FAILED, "class": "error", "reason": _one_line(exc) + where}
    row["wall_s"] = time.perf_counter() - t0
    row["cpu_s"] = time.process_time() - c0
    row["key"] = task.key
    return row


#: kinds of experiment whose kernels this process has loaded (``warm_up``): a Dask worker's
#: tasks, a pool's worker, and what a worker inherits from the process it was forked from
#: (the fork server warms up on the sweep's base config, hydrocli.sweep.preload)
WARM: set = set()


def dask_point(task: Task, root: str, on_store: Callable[[str], None] | None = None) -> dict:
    """``run_point`` as a Dask task: the kernels of its kind of experiment loaded first, once
    per worker process (as the local pool's workers do), so no point's time includes them.
    The worker's allocator is left as Dask sets it (it hands freed memory back, for its own
    memory limits: hydrocli.core.memory is for the local pool's workers only)."""
    warm_up(task.cfg, WARM)
    return run_point(task, root, on_store)


def file_row(info: storage.RunInfo, model_version: str) -> dict:
    """The journal row of a point from its run file (a resume's adopted run, a rebuild, a Dask
    bundle run again after its worker died): its checksum made from the file's signals, which
    its key says ``model_version`` computed."""
    row = result_row(info)
    try:
        row["signals_hash"] = policy.signals_hash(storage.load_signals(Path(info.path))[0])
    except (OSError, storage.StoreError):
        pass
    row["model_version"], row["kept"] = model_version, "run"
    return row


class RecentWalls:
    """The wall times of the last ``RECENT`` points finished, and their median (sorted once per
    point added, however often it is asked for): what both executors size their bundles by."""

    def __init__(self):
        self._walls: deque[float] = deque(maxlen=RECENT)
        self._median: float | None = None

    def add(self, wall_s: float) -> None:
        self._walls.append(float(wall_s))
        self._median = None

    def median(self) -> float | None:
        """None before the first point."""
        if self._median is None and self._walls:
            self._median = sorted(self._walls)[len(self._walls) // 2]
        return self._median


def bundle_size(bundle_s: float, est: float | None, left: int, slots: int, most: int | None = None) -> int:
    """Points for the next bundle: ``bundle_s`` seconds of work at ``est`` s a point (the median
    point's: one before any has finished, or with ``bundle_s`` 0), at most ``most``, and no more
    than leaves each of ``slots`` two bundles of the ``left`` points (one each once they are fewer
    than the slots)."""
    if est is None or not bundle_s or left <= slots:
        return 1
    n = max(1, int(bundle_s / max(est, 1e-3)))
    return min(n if most is None else min(n, most), max(1, left // (2 * slots)))


def dask_points(tasks: list[Task], root: str, kept: str | None = None, bundle: str = "") -> list[dict]:
    """``dask_point`` over a bundle of points, as one Dask task: their rows, in order.

    ``kept``: the command's folder of kept points' rows (``KeptRows``), or None.  A point's run
    id is written there before its run file is published, and the row of a point that stored
    its run file as the point ends; a bundle that runs again (Dask retries a task whose worker
    died: the whole bundle) takes the rows found there, or makes a point's row from the run
    file it published before its worker died, instead of running those points again, so no
    point leaves two run files.  A worker that does not see the folder (no shared file
    system: then no point's run file is seen either) runs every point."""
    book = KeptRows(kept) if kept else None
    again = book is not None and book.attempted(bundle)
    rows = []
    for t in tasks:
        row = book.row(t.key, root) if again else None
        if row is None:
            row = dask_point(t, root, (lambda run_id, key=t.key: book.storing(key, run_id)) if book else None)
            if book is not None and row.get("kept") == "run":
                book.keep(t.key, row)
        rows.append(row)
    return rows


class KeptRows:
    """A Dask command's record of the points that stored their run files: per point, its run id
    before the run file is published (``<key>.run``) and its row once the point has ended
    (``<key>.json``), under a folder of the sweep that the command makes and removes
    (``folder``), and one empty file per bundle that has started (``attempted``)."""

    def __init__(self, folder):
        self.folder = Path(folder)

    def make(self) -> None:
        """The command's folder, empty (another command's, left by a kill, removed first)."""
        shutil.rmtree(self.folder.parent, ignore_errors=True)
        (self.folder / "bundles").mkdir(parents=True, exist_ok=True)

    def remove(self) -> None:
        shutil.rmtree(self.folder.parent, ignore_errors=True)

    def attempted(self, bundle: str) -> bool:
        """Whether bundle ``bundle`` has started before (this call marks it started); False when
        the folder cannot be seen from here."""
        try:
            os.close(os.open(self.folder / "bundles" / bundle, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
        except FileExistsError:
            return True
        except OSError:
            return False
        return False

    def keep(self, key: str, row: dict) -> None:
        """Record the row of point ``key``, whose run file is stored (whole, or not at all)."""
        self._write(f"{key}.json", json.dumps(row, allow_nan=True))

    def storing(self, key: str, run_id: str) -> None:
        """Record that point ``key`` is about to publish the run file ``run_id``."""
        self._write(f"{key}.run", run_id)

    def _write(self, name: str, text: str) -> None:
        path = self.folder / name
        tmp = path.with_name(f".{name}.{os.getpid()}.tmp")
        try:
            tmp.write_text(text)
            os.replace(tmp, path)
        except OSError:  # (not seen from here: the point then runs again if its bundle does)
            tmp.unlink(missing_ok=True)

    def row(self, key: str, root=None) -> dict | None:
        """The recorded row of point ``key``; else, with the runs folder ``root``, the row of the
        run file it published before its worker died (``file_row``: whole and finished, of this
        point), or None (nothing recorded, or never published: the point runs again)."""
        try:
            return json.loads((self.folder / f"{key}.json").read_text())
        except (OSError, ValueError):
            pass
        if root is None:
            return None
        try:
            run_id = (self.folder / f"{key}.run").read_text()
            info = storage.info(Path(root), run_id)
        except (OSError, storage.StoreError):
            return None
        if info.attrs.get("status") not in ("complete", "failed") or str(info.attrs.get("sweep_point", "")) != key:
            return None  # (a streamed run's file killed with its worker, or another point's)
        return file_row(info, _keys.model_version())


def failure(key: str, cls: str, reason: str) -> dict:
    return {"key": key, "state": INTERRUPTED if cls == "interrupted" else FAILED, "class": cls, "reason": reason}


# ---------------------------------------------------------------- local pool


def _worker_main(conn, root: str, initializer: Callable | None, model_version: str = "") -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    server.restore_sigterm()  # (forked from the fork server, which ignores it)
    # a SIGTERM outside a run no longer ends the worker on the spot: it would lose the row of a
    # run that has just been stored (the pool's SIGTERM after the process group's), or go on with
    # its next point (``_serve``)
    interrupt.defer_signals()
    server.die_with_parent()  # (the kernel SIGKILLs this worker when its parent dies: no orphans)
    keep_freed_memory()  # (a point's blocks reuse the last one's pages: hydrocli.core.memory)
    if model_version:  # (its parent's: the sources need not be hashed again with the first point)
        _keys.adopt_model_version(model_version)
    if initializer is not None:
        initializer()
    start_numba()
    try:
        conn.send(("ready", os.getpid(), time.monotonic()))  # (one clock for every process: Linux's CLOCK_MONOTONIC)
        _serve(conn, root)
    except (KeyboardInterrupt, ConnectionError, EOFError):  # SIGTERM between points, or the parent left
        return


def start_numba() -> None:
    """Start numba's compiler in this process: its first kernel, whichever it is, first sets up
    numba's typing and target contexts (0.07-0.10 s of CPU, most of it numba importing its
    implementations; hydrocli.core.kernels keeps scipy.linalg out), which needs no config; a
    worker does it as soon as it is forked, while the parent still reads the sweep, with a
    verdict kernel that every point then uses."""
    fit_kernels.all_finite(np.zeros(1))


def _kind(cfg) -> tuple:
    """The kind of experiment of a config: configs of one kind use the same kernels."""
    return cfg.plant.model, cfg.plant.valve, cfg.plant.spring, cfg.controller.type, cfg.sensors.enabled


def warm_up(cfg, seen: set) -> None:
    """Load the kernels a config uses with a three-tick run, once per kind of experiment, so a
    point's time (and its --timeout) does not include loading them."""

    kind = _kind(cfg)
    if kind in seen:
        return
    seen.add(kind)
    try:
        runner.simulate(cfg.model_copy(update={"duration": 3.0 / cfg.rate}))
    except Exception:  # the point itself will report what is wrong
        pass


def _serve(conn, root: str) -> None:
    """A worker's loop: bundles of points in, a row per point out.  Told to stop (SIGTERM, from
    the pool on Ctrl-C or to the process group; signals are deferred here: ``_worker_main``),
    it reports the point it is running (its run interrupted and stored as such), starts no
    other and says ``("stopped",)``: the rest of its bundle goes back to the pool.  Waiting
    for a bundle, it stops at once."""
    seen = WARM
    while True:
        try:
            with interrupt.idle():
                bundle = conn.recv()
        except EOFError:
            return
        if bundle is None:
            return
        if isinstance(bundle, tuple):  # ("warm", cfg): load the kernels before the first point comes
            warm_up(bundle[1], seen)
            continue
        for i, task in enumerate(bundle):
            if interrupt.deferred():
                conn.send(("stopped",))
                return
            # a point starts as the one before it ends, unless it is a bundle's first or has
            # kernels to load first: then it says so (its --timeout counts from its "start")
            if _kind(task.cfg) not in seen:
                conn.send(("warming", task.key))
                warm_up(task.cfg, seen)
                conn.send(("start", task.key))
            elif i == 0:
                conn.send(("start", task.key))
            try:
                row = run_point(task, root)
            except KeyboardInterrupt:  # a signal just before its first tick: nothing ran, nothing stored
                conn.send(("stopped",))
                return
            conn.send(("done", task.key, row))
        if interrupt.deferred():
            conn.send(("stopped",))
            return
        conn.send(("idle",))


class _Worker:
    def __init__(self, ctx, root: str, initializer, warm=None):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, root, initializer, _keys.model_version()),
                                daemon=True)
        self.proc.start()
        #: the fork server that forked it (None: forked or spawned by this process), which reports its exit
        self.server = server.pid() if ctx.get_start_method() == "forkserver" else None
        child.close()
        self.warmed = False
        if warm is not None:
            self.warm(warm)
        self.ready = False
        self.ready_at = 0.0  # (time.monotonic() when it said so)
        self.bundle: deque[Task] = deque()   # sent, not yet reported done
        self.current: str | None = None
        self.started = 0.0
        self.stopped = False  # it said ("stopped",): told to stop, it runs nothing more and exits

    def warm(self, cfg) -> None:
        """Send the config to load the kernels of (once; a small message: the pipe's buffer takes
        it before the worker reads)."""
        if not self.warmed:
            self.warmed = True
            try:
                self.conn.send(("warm", cfg))
            except OSError:  # (it died: run() finds that out and replaces it)
                pass

    @property
    def busy(self) -> bool:
        return bool(self.bundle)


class _Waiter:
    """``multiprocessing.connection.wait`` over the live workers' pipes and process sentinels,
    and ``Connection.poll()`` of one pipe, with poll objects kept while the workers stay the
    same (both make and fill a selector per call: about 40 us of the parent's CPU each time,
    three times a result)."""

    def __init__(self):
        self._conns: list = []  # (the pipes the poll objects are for: kept, so their ids are not reused)
        self._poll = None
        self._fds: dict[int, object] = {}
        self._one: dict[int, object] = {}  # id(pipe) -> a poll object of that pipe alone

    def readable(self, conn) -> bool:
        """``conn.poll()``: a message (or the end of the pipe) is there to read, now."""
        one = self._one.get(id(conn))
        if one is None:
            if not hasattr(select, "poll") or not any(c is conn for c in self._conns):
                return conn.poll()
            one = self._one[id(conn)] = select.poll()
            one.register(conn.fileno(), select.POLLIN)
        return bool(one.poll(0))

    def wait(self, live: list, timeout: float) -> set:
        """The pipes and sentinels of ``live`` (workers) that are readable, waiting up to ``timeout`` s."""
        if not hasattr(select, "poll"):  # (not on every system)
            return set(wait([w.conn for w in live] + [w.proc.sentinel for w in live], timeout=timeout))
        conns = [w.conn for w in live]
        if self._poll is None or len(conns) != len(self._conns) or any(a is not b for a, b in zip(conns, self._conns)):
            self._poll, self._fds, self._conns, self._one = select.poll(), {}, conns, {}
            for w in live:
                for fd, obj in ((w.conn.fileno(), w.conn), (w.proc.sentinel, w.proc.sentinel)):
                    self._fds[fd] = obj
                    self._poll.register(fd, select.POLLIN)
        return {self._fds[fd] for fd, _ in self._poll.poll(max(0, int(timeout * 1000)))}


class LocalPool:
    """A pool of long-lived worker processes (see the module docstring)."""

    name = "local"

    def __init__(self, workers: int | None = None, timeout: float | None = None, bundle_s: float = 0.5,
                 initializer: Callable | None = None):
        self.n = max(1, workers or os.cpu_count() or 1)
        self.timeout = timeout
        self.bundle_s = bundle_s
        self.initializer = initializer
        self.startup_s = 0.0
        self._started: tuple | None = None  # (root, workers, t0) of ``start``

    def start(self, root: Path, warm=None) -> None:
        """Start the workers now, each starting numba and then loading the kernels of ``warm``
        (a config; or of the config ``warm_up`` gives later), while the caller prepares the
        points; ``run`` then uses them (``close`` if it is not called).  With the fork server
        running (hydrocli.sweep.server) it does nothing: the workers ``run`` forks from it are
        ready in milliseconds."""
        if self._started is None and not server.started():
            ctx = mp.get_context(START_METHOD)
            t0 = time.monotonic()
            self._started = (str(root), [_Worker(ctx, str(root), self.initializer, warm) for _ in range(self.n)], t0)

    @property
    def started(self) -> bool:
        return self._started is not None

    def warm_up(self, cfg) -> None:
        """Have the started workers that were given no config yet load the kernels of ``cfg``."""
        if self._started is not None:
            for w in self._started[1]:
                w.warm(cfg)

    def close(self) -> None:
        """Stop the workers that ``start`` started and ``run`` did not use (they hold no point:
        killed at once, whatever they are loading)."""
        if self._started is not None:
            _discard(self._started[1])
            self._started = None

    def _fork(self, ctx, root: str, n: int, meanwhile: Callable[[], None] | None,
              tasks: TaskQueue | None = None) -> tuple[list, object]:
        """(``n`` new workers, ``meanwhile`` or None once it was called).  Forked from the fork
        server, the workers come once it has loaded (hydrocli.sweep.preload: up to a second after
        the command started, while this process read the sweep); when the first has not come
        within ``SERVER_WAIT_S``, ``meanwhile()`` (the caller's work that need not delay them:
        the first tables, 0.07-0.12 s) runs while a thread waits for them, not once they are
        ready and idle, and then ``tasks`` made as they are needed are made ahead, until the
        workers have come (on a core that is idle now, and the workers' later).  A server
        that is ready forks a worker in milliseconds: then the points go out first, and
        ``run`` calls ``meanwhile`` after.

        An exception or a Ctrl-C meanwhile, or while the workers come, goes on up at once: the
        workers forked so far are stopped here, and the thread stops the one it is forking
        when it comes (the server is still loading), and forks no other."""
        if meanwhile is None or ctx.get_start_method() != "forkserver":
            return [_Worker(ctx, root, self.initializer) for _ in range(n)], meanwhile
        made: list[_Worker] = []
        failed: list[BaseException] = []
        first, done, cancelled = threading.Event(), threading.Event(), threading.Event()
        lock = threading.Lock()

        def fork() -> None:
            try:
                for _ in range(n):
                    w = _Worker(ctx, root, self.initializer)
                    with lock:
                        if cancelled.is_set():
                            _discard([w])
                            return
                        made.append(w)
                    first.set()
            except BaseException as exc:  # noqa: BLE001 - raised again by the caller's thread
                failed.append(exc)
            finally:
                first.set()
                done.set()

        threading.Thread(target=fork, name="hydroservo-pool-fork", daemon=True).start()
        try:
            if not first.wait(SERVER_WAIT_S):
                meanwhile()
                meanwhile = None
                while tasks is not None and not tasks.exhausted and not done.is_set():
                    tasks.make(tasks.ready + MAKE_AHEAD)
            done.wait()
        except BaseException:
            # (not a join: one that a KeyboardInterrupt ended returns at once the next time)
            with lock:
                cancelled.set()
                came = list(made)
            _discard(came)
            raise
        if failed:
            _discard(made)
            raise failed[0]
        return made, meanwhile

    def _wait_s(self, live: list) -> float:
        """How long the pool may wait for its workers' messages: 0.2 s, or less when a running
        point's --timeout falls due sooner (it is killed then, not at the next wake-up)."""
        wait_s = 0.2
        if self.timeout:
            now = time.monotonic()
            due = [w.started + self.timeout - now for w in live if w.current is not None]
            if due:
                wait_s = min(wait_s, max(0.0, min(due)) + 0.001)
        return wait_s

    def run(self, tasks: "TaskQueue | list[Task]", root: Path, on_result: Callable[[str, dict], None],
            on_start: Callable[[str], None] | None = None, on_running: Callable[[], None] | None = None) -> None:
        """Run ``tasks``, reporting each result to ``on_result``; ``on_running()`` is called
        once, for work of the caller's that need not delay the workers: when the first points
        have gone out to them (ready, their kernels loaded), or, while the fork server still
        loads, before they come (``_fork``)."""
        if not tasks:
            self.close()
            if on_running is not None:
                on_running()
            return
        ctx = mp.get_context(server.method(START_METHOD))
        pending = queue_of(tasks)
        n = min(self.n, len(pending))
        started, self._started = self._started, None
        if started is not None and started[0] == str(root):
            workers, t0 = started[1], started[2]
            _discard(workers[n:])
            workers = workers[:n]
        else:
            if started is not None:
                _discard(started[1])
            t0 = time.monotonic()
            workers, on_running = self._fork(ctx, str(root), n, on_running, pending)
        walls = RecentWalls()

        def send(w: _Worker) -> None:
            size = bundle_size(self.bundle_s, walls.median(), len(pending), len(workers))
            pending.make(size)  # (points made as they are needed: hydrocli.sweep.making)
            # (whole, or not at all, for a Ctrl-C: a bundle the worker has but its record lacks would
            # report points the parent does not know it sent)
            with guard.critical():
                bundle = pending.take(size)
                if not bundle:
                    return
                try:
                    w.conn.send(bundle)
                except OSError:  # (BrokenPipeError) it died since it was last heard from: the points go
                    pending.extendleft(reversed(bundle))  # back, and its death is handled below like any
                    return
                w.bundle.extend(bundle)

        failed_starts = [0]

        def replace(w: _Worker, cls: str, reason: str) -> None:
            # (a worker that said "stopped" was ready and holds nothing: it is blamed for nothing
            # and gives nothing back, and another takes its place if points are left)
            if not w.ready:
                failed_starts[0] += 1
                if failed_starts[0] >= 3:
                    raise SweepError(f"the local pool's workers exit before they are ready ({reason}); "
                                     "a script that starts a sweep needs an  if __name__ == '__main__':  guard")
            # a worker that dies before its next point's "start" died loading that point's
            # kernels (the warm-up): blame that point, or a deterministic crash would loop
            culprit = w.current if w.current is not None or cls != "worker_died" else \
                (w.bundle[0].key if w.bundle else None)
            with guard.critical():  # (its row and its points' return, whole: see ``send``)
                if culprit is not None:
                    on_result(culprit, failure(culprit, cls, reason))
                    w.bundle.popleft()
                pending.extendleft(reversed(w.bundle))  # the rest of its bundle goes back
                w.bundle.clear()
                w.conn.close()
                workers[workers.index(w)] = _Worker(ctx, str(root), self.initializer) if pending else None

        def handle(w: _Worker, msg) -> None:
            kind = msg[0]
            if kind == "ready":
                w.ready = True
                # (when the last said it was ready, by its own clock: the parent may have read the
                # message later, after the first tables or points it made meanwhile)
                w.ready_at = msg[2] if len(msg) > 2 else time.monotonic()
                if not self.startup_s and all(x is None or x.ready for x in workers):
                    self.startup_s = max(x.ready_at for x in workers if x is not None) - t0
            elif kind == "warming":  # (loading the kernels of its next point: not running it yet)
                w.current = None
            elif kind == "start":
                if on_start and w.current != msg[1]:
                    on_start(msg[1])
                w.current, w.started = msg[1], time.monotonic()
            elif kind == "stopped":  # told to stop: it ran its last point, and runs none of the rest
                pending.extendleft(reversed(w.bundle))
                w.bundle.clear()
                w.current, w.stopped = None, True
            elif kind == "done":
                row = msg[2]
                if row.get("wall_s"):
                    walls.add(row["wall_s"])
                w.bundle.popleft()
                # the next point of its bundle starts now (a "start" follows if it loads kernels first)
                w.current, w.started = (w.bundle[0].key, time.monotonic()) if w.bundle else (None, 0.0)
                if w.current is not None and on_start:
                    on_start(w.current)
                on_result(msg[1], row)

        # a signal while a worker's message is half read would leave its pipe out of step (the
        # next read takes the rest as a message): each message is read and handled whole, and
        # the signal raised after it
        guard = Guard()
        waiter = _Waiter()
        try:
            with guard:
                while pending or any(w is not None and w.busy for w in workers):
                    for w in workers:  # one bundle queued ahead of the running point hides the round trip
                        if w is not None and w.ready and not w.stopped and len(w.bundle) <= (1 if w.current else 0) \
                                and pending:
                            send(w)
                    # (once the first points have gone out: the workers are ready within milliseconds,
                    # and what ``on_running`` does, the first tables, must not keep them waiting)
                    if on_running is not None and (not pending or any(w is not None and w.busy for w in workers)):
                        on_running, call = None, on_running
                        call()
                    live = [w for w in workers if w is not None]
                    if not live:
                        break
                    ready = waiter.wait(live, self._wait_s(live))
                    got = 0
                    for w in live:  # (only what wait() says is ready: a system call per worker and message saved)
                        if w.conn in ready or w.proc.sentinel in ready:
                            try:
                                while waiter.readable(w.conn):
                                    with guard.critical():
                                        handle(w, w.conn.recv())
                                    got += 1
                            except (EOFError, OSError):
                                pass
                        if w.proc.sentinel in ready:  # (readable once the process has exited)
                            w.proc.join(1)
                            code = w.proc.exitcode
                            why = f"killed by signal {signal.Signals(-code).name}" if code is not None and code < 0 \
                                else f"exited with code {code}"
                            if code == 255 and server.ended(w.server, within=0.5):  # (no report from it: 255)
                                why = "ended with the pool's fork server, which died (a new one starts the next worker)"
                            replace(w, "worker_died", f"the worker process {why}" +
                                    (" while running this point" if w.current else " while preparing its next point"))
                        elif self.timeout and w.current is not None and time.monotonic() - w.started > self.timeout:
                            w.proc.kill()
                            w.proc.join(5)
                            replace(w, "timeout", f"no result within --timeout {self.timeout:g} s (worker killed)")
                    if workers and all(w is None for w in workers) and pending:
                        workers[0] = _Worker(ctx, str(root), self.initializer)
                    est = walls.median() if 0 < got < 8 else None
                    if est is not None and any(w is not None and w.busy for w in workers) and \
                            all(w is None or (len(w.bundle) - 1) * est >= DRAIN_S for w in workers) and \
                            self._wait_s([w for w in workers if w is not None]) >= DRAIN_S:
                        time.sleep(DRAIN_S)
        except KeyboardInterrupt as exc:
            self._interrupt([w for w in workers if w is not None], handle, on_result, getattr(exc, "way_out", "sigint"))
            raise
        finally:
            _stop(workers)

    def _interrupt(self, workers: list[_Worker], handle, on_result, way: str = "sigint") -> None:
        """Ctrl-C or SIGTERM (``way``): SIGTERM the busy workers, keep their interrupted runs, mark
        the rest as interrupted the way the sweep was."""
        for w in workers:
            if w.busy and w.proc.is_alive():
                os.kill(w.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        try:
            while time.monotonic() < deadline and any(w.current is not None and w.proc.is_alive() for w in workers):
                wait([w.conn for w in workers], timeout=0.2)
                for w in workers:
                    try:
                        while w.conn.poll():
                            handle(w, w.conn.recv())  # an interrupted run, or one that just finished
                    except (EOFError, OSError):
                        pass
        except KeyboardInterrupt:
            pass
        for w in workers:
            if w.current is not None:
                on_result(w.current, failure(w.current, "interrupted", interrupt_text(way)))
                w.current = None
            w.bundle.clear()
            if w.proc.is_alive():
                w.proc.kill()


def _discard(workers: list) -> None:
    """Kill workers that were never given a point (they may be starting numba or warming up)."""
    live = [w for w in workers if w is not None]
    for w in live:
        if w.proc.is_alive():
            w.proc.kill()
    for w in live:
        w.proc.join(2)
        w.conn.close()


def _stop(workers: list) -> None:
    """Tell each worker to exit (after its current point), then wait for it (kill after 2 s)."""
    live = [w for w in workers if w is not None]
    for w in live:
        if w.proc.is_alive():
            try:
                w.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
    for w in live:
        w.proc.join(2)
        if w.proc.is_alive():
            w.proc.kill()
            w.proc.join(2)


# ---------------------------------------------------------------- dask


NO_DASK = ("--executor dask: Dask is not installed (pip install 'hydroservo[sweep]'; in a checkout "
           "pip install -e '.[sweep]')")


class DaskExecutor:
    """Points as Dask tasks (see the module docstring)."""

    name = "dask"

    def __init__(self, address: str | None = None, workers: int | None = None, bundle_s: float = 0.5):
        """``bundle_s``: the seconds of work a task is sized to (0: one point per task)."""
        if importlib.util.find_spec("distributed") is None:  # (said before the sweep is read or written)
            raise SweepError(NO_DASK)
        self.address = address
        self.n = max(1, workers or os.cpu_count() or 1)
        self.bundle_s = float(bundle_s)
        self.startup_s = 0.0
        self._client = self._cluster = None

    def connect(self, points: int | None = None) -> None:
        """Connect to the scheduler (``address``), or start a LocalCluster of ``n`` workers (at
        most ``points``), once; a SweepError if the scheduler cannot be reached.  A new sweep
        connects before it writes its definition, so one that cannot reach its cluster leaves
        nothing behind; ``close`` (or the end of ``run``) disconnects."""
        if self._client is not None:
            return
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise SweepError(NO_DASK) from None
        t0 = time.perf_counter()
        if self.address:
            try:
                self._client = Client(self.address, timeout=CONNECT_S)
            except OSError as exc:  # (refused, unreachable, timed out: distributed raises OSError)
                raise SweepError(f"--scheduler {self.address}: cannot connect to the Dask scheduler within "
                                 f"{CONNECT_S:g} s ({_without_addresses(_one_line(exc))})") from None
        else:
            # the cluster's processes, and its thread that starts them, with SIGINT blocked: a Ctrl-C
            # in the terminal reaches the process group, and each worker printed its traceback; this
            # process takes it once the cluster is up and cancels the points (it closes the cluster)
            masked = hasattr(signal, "pthread_sigmask")
            cluster = None
            try:  # (a Ctrl-C while it starts comes when SIGINT is unblocked: the cluster is closed)
                if masked:
                    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
                try:
                    # (no dashboard; the scheduler's HTTP server, which it starts anyway, on a
                    # free local port: on its default 8787, taken by another cluster, it warned)
                    cluster = LocalCluster(n_workers=min(self.n, points or self.n), threads_per_worker=1,
                                           processes=True, silence_logs=50, dashboard_address=None,
                                           scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
                finally:
                    if masked:
                        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
                client = Client(cluster)
                # (and each worker ignores it, however it was started: asyncio's runner in a Dask
                # worker turns a SIGINT into a KeyboardInterrupt and a traceback)
                from hydrocli.sweep.dask_plugin import IgnoreSigint

                client.register_plugin(IgnoreSigint(), name="hydroservo-ignore-sigint")
            except BaseException:
                if cluster is not None:
                    cluster.close()
                raise
            self._client, self._cluster = client, cluster
        self.startup_s = time.perf_counter() - t0

    def close(self) -> None:
        """Disconnect (and close the LocalCluster this executor started)."""
        client, cluster, self._client, self._cluster = self._client, self._cluster, None, None
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()

    def run(self, tasks: "TaskQueue | list[Task]", root: Path, on_result: Callable[[str, dict], None],
            on_start: Callable[[str], None] | None = None, on_running: Callable[[], None] | None = None) -> None:
        pending = queue_of(tasks)
        if not pending:
            if on_running is not None:
                on_running()
            return
        from distributed import as_completed

        self.connect(len(pending))
        client = self._client
        first = pending.peek()
        # (the rows of the points that stored their run files, for a bundle run again: ``dask_points``)
        book = None
        if first is not None and first.attrs.get("sweep"):
            kept = SweepDir(Path(root), str(first.attrs["sweep"])).kept_dir
            book = KeptRows(kept / f"{os.getpid()}-{time.time_ns()}")
        try:
            if book is not None:
                book.make()
            # a submitted task's Dask key -> (its tasks, its future)
            by_key: dict[str, tuple[list[Task], object]] = {}
            count = [0]
            threads = max(1, sum(client.nthreads().values()))
            walls = RecentWalls()

            def send(bundle: list[Task]) -> object:
                key = f"hydroservo-points-{bundle[0].key[:16]}-{len(bundle)}-{count[0]}"
                f = client.submit(dask_points, bundle, root=str(root), kept=str(book.folder) if book else None,
                                  bundle=key, pure=False, key=key)
                count[0] += 1
                by_key[f.key] = (bundle, f)
                return f

            # the points of a failed bundle, each to go again in a task of its own, first, as the window
            # allows: sent all at once they would queue on the workers beside the point that kills
            # its worker, and Dask counts every death against the tasks queued there too (three, and
            # an innocent point is refused as KilledWorker)
            alone: deque[Task] = deque()

            def submit(n: int) -> list:
                """Up to ``n`` more tasks submitted (their points made as they are needed)."""
                out = []
                for _ in range(n):
                    if alone:
                        out.append(send([alone.popleft()]))
                        continue
                    b = bundle_size(self.bundle_s, walls.median(), len(pending), threads, DASK_BUNDLE_MAX)
                    pending.make(b)
                    bundle = pending.take(b)
                    if not bundle:
                        break
                    out.append(send(bundle))
                return out

            # the points go to the scheduler a window at a time, refilled as they finish: a sweep of
            # 100,000 points neither waits for all of them to be made nor holds all their futures
            futs = submit(max(DASK_WINDOW, DASK_PER_THREAD * threads))
            if on_running is not None:
                on_running()
            # (no other reference to a task once its rows are read: Dask would run a finished task
            # again, to make its result anew, when the worker that holds it dies)
            running, futs = as_completed(futs), None
            try:
                for fut in running:
                    bundle = by_key.pop(fut.key)[0]
                    try:
                        rows = fut.result()
                    except Exception as exc:  # KilledWorker, a lost worker, a pickling error
                        if len(bundle) > 1:  # (each point again in a task of its own: the one that fails is named;
                            for t in bundle:  # one that stored its run file before is taken from its record)
                                row = book.row(t.key, root) if book is not None else None
                                if row is not None:
                                    on_result(t.key, row)
                                else:
                                    alone.append(t)
                            for f in submit(1):  # (the failed bundle's place in the window)
                                running.add(f)
                            continue
                        cls = "worker_died" if type(exc).__name__ == "KilledWorker" else "error"
                        rows = [failure(bundle[0].key, cls, _one_line(exc))]
                    for t, row in zip(bundle, rows):
                        if "wall_s" in row:
                            walls.add(row["wall_s"])
                        on_result(t.key, row)
                    for f in submit(1):
                        running.add(f)
            except KeyboardInterrupt as exc:
                said = interrupt_text(getattr(exc, "way_out", "sigint"))
                for bundle, _ in by_key.values():  # (submitted, not reported: run again on resume, but
                    for t in bundle:  # a point that has stored its run file is taken from its record)
                        row = book.row(t.key, root) if book is not None else None
                        on_result(t.key, row if row is not None else failure(t.key, "interrupted", said))
                client.cancel([f for _, f in by_key.values()])
                raise
        finally:
            self.close()
            if book is not None:
                book.remove()
