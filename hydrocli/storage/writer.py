"""Writing a run file: ``RunWriter`` streams a run in progress (SWMR) and writes its final
file; ``write_run`` writes a run held in memory whole.

Layout (MATLAB's ``h5read`` and h5py read it in three lines):

    /                 attrs: run_id, created (ISO 8601 UTC), hydroservo_version, config (resolved
                      YAML), config_sha256, seed, backend, status, reason, way_out, name,
                      duration_s, rate_Hz, ticks, writer_pid, writer_host
    /signals/<name>   1-D float64, ``t`` first (the dimension scale of the others); attrs
                      units, description, origin (measured | sim | engine | controller: the
                      signal contract of hydrocli.model.signals); group attrs sampling_interval [s]
    /metrics/<name>   scalar float64; attr units
    /plant_params/<n> scalar float64; attrs units, source, description
    /tables/<name>    a table the run read (the reference), for ``hydroservo rerun``

Written while the run runs (``RunWriter``): before the first tick the start sidecar
``run.start.json`` (the start attributes and plant parameters, JSON; removed once the final
file is in place) is written; ``run.h5`` is created (a rig: before the first tick; a
simulation: lazily, at its first hand-over before the run's end, so a short simulation
whose rows come in one hand-over at its end never has one and writes only its final file)
with every dataset empty, chunked (4096 samples) and resizable (plain for a run within the
metrics window, gzip + shuffle beyond), and ``status = running``, beside it, then renamed into
place and opened in SWMR mode (so whenever the writer dies, every HDF5 reader opens what it
leaves once ``list`` or ``show`` has closed it: hydrocli.storage.repair), and each block of rows the engine hands over is appended and flushed (at most
every 50 ms of wall time; a rig's file is fsynced at most once a second), so a reader
(``hydroservo watch``, ``show``, ``plot``) can open it live with ``swmr=True``.  At the end
the file is rebuilt as ``run.h5.partial`` in the default (HDF5 1.8-readable) format: a run
within the metrics window from its rows kept in memory (contiguous datasets), a longer one
with its chunks copied as stored (no recompression); metrics; ``status`` written last;
renamed over ``run.h5`` (fsynced first on a rig): a file that says ``complete`` is whole.
Both files start from a file image made once per process (hydrocli.storage.image).

While it writes, the writer holds the run's lock (hydrocli.storage.folders): a file whose
status says ``running`` reads ``crashed`` once nobody holds it.  Statuses: complete | failed
| interrupted | running (only while its writer lives) | crashed (read side only).
"""

from __future__ import annotations

import errno
import json
import os
import socket
import threading
import time
from pathlib import Path

import h5py
import numpy as np

from hydrocli import __version__
from hydrocli.model import signals as _signals
from hydrocli.storage import image
from hydrocli.storage.folders import commit, fsync_path, release_lock, staged, take_lock, temporaries
from hydrocli.storage.lowlevel import (CHUNK, append_columns, copy_chunks, copy_object, new_dataset, open_dataset,
                                       put_attrs, put_changed, read_span, set_time_scale, write_whole)
from hydrocli.storage.names import FILENAME, PARTIAL, RUNNING, START
from hydrocli.storage.readers import open_read, signals_checksum

try:
    import resource
except ImportError:  # Windows: no rlimits
    resource = None

#: the streamed file is flushed (its rows made visible to readers and kept by a crash) at most
#: this often [s of wall time], and when it is closed; a rig hands its rows over once a second,
#: so each of its hand-overs is flushed; a fast simulation flushes a few times, not per block
FLUSH_EVERY_S = 0.05
#: a durable (rig) run's streamed file is fsynced at most this often [s of wall time]
FSYNC_EVERY_S = 1.0


#: room kept free beyond the data of a write, for HDF5's own metadata [bytes]
_SLACK = 256 * 1024


def check_room(directory: Path, size_now: int, extra: int) -> None:
    """Raise OSError (EFBIG or ENOSPC) *before* HDF5 writes what would not fit: a file-size
    limit or a full disk met inside HDF5 leaves its objects unable to close (h5py then
    crashes the interpreter when it collects them), so the writer refuses the write first
    and the run moves to the fallback folder with a clean file behind it."""
    if resource is not None:
        soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
        if soft != resource.RLIM_INFINITY and size_now + extra + _SLACK > soft:
            raise OSError(errno.EFBIG, f"File too large (the process's file-size limit is {soft} bytes)")
    try:
        st = os.statvfs(directory)
    except (OSError, AttributeError):
        return
    if st.f_bavail * st.f_frsize < extra + _SLACK:
        raise OSError(errno.ENOSPC, "No space left on device")


def write_run(run_dir: Path, attrs: dict, signals: list[tuple[str, np.ndarray, str, str]],
              metrics: dict[str, tuple[float, str]], plant_params: dict[str, tuple[float, dict]],
              tables: dict[str, tuple[np.ndarray, dict]] | None = None) -> Path:
    """Write a whole run held in memory (tests, imports) to ``run.h5.partial``, then rename it
    to ``run.h5``; the layout is the streamed one's (``RunWriter``).

    ``tables`` are extra datasets under /tables (the reference table a run read, so
    ``hydroservo rerun`` needs nothing outside the file)."""
    final = run_dir / FILENAME
    part = run_dir / PARTIAL
    data = {name: np.asarray(d, dtype=np.float64) for name, d, _, _ in signals}
    with h5py.File(part, "w") as f:
        _set_attrs(f, {k: v for k, v in attrs.items() if k != "status"})
        g = f.create_group("signals")
        for name, d in data.items():
            new_dataset(g.id, name, d.size, data=d)
        _describe_signals(g, [(name, units, desc) for name, _, units, desc in signals])
        _write_tail(f, attrs, metrics, plant_params)
        _write_tables_and_checksum(f, tables, data)
        # status is written last: a file that says complete has everything above
        put_attrs(f.id, {"status": attrs["status"]}, replace=True)
    commit(part, final, durable=False)
    return final


def _write_tables_and_checksum(f, tables: dict | None, data=None, digest=None) -> str:
    """/tables (a run's reference table, for ``rerun``) and ``signals_sha256`` over the signal
    data (checked on every read, so a flipped bit reads as damaged, never as complete);
    ``data`` (name -> array, the signals as written) spares reading them back, and ``digest()``
    (its checksum, computed meanwhile) spares computing it here."""
    for name, (d, meta) in (tables or {}).items():
        gt = f.require_group("tables")
        d = np.asarray(d, dtype=np.float64)
        did = new_dataset(gt.id, name, d.shape, data=d)
        put_attrs(did, meta)
    sha = digest() if digest is not None else signals_checksum(f["signals"] if data is None else data)
    put_attrs(f.id, {"signals_sha256": sha}, replace=True)
    return sha


class _Checksum(threading.Thread):
    """``signals_checksum`` in a thread: hashlib lets go of the GIL over large buffers, so the
    hashing runs on another core while the final file is written (same result, less wall time)."""

    def __init__(self, data: dict):
        super().__init__(name="hydroservo-checksum", daemon=True)
        self.data, self.value, self.error = data, None, None
        self.start()

    def run(self) -> None:
        try:
            self.value = signals_checksum(self.data)
        except BaseException as exc:  # noqa: BLE001 - raised in the writer's thread instead
            self.error = exc

    def __call__(self) -> str:
        self.join()
        if self.error is not None:
            raise self.error
        return self.value


# ---------------------------------------------------------------- the objects of a run file


def _set_attrs(f, attrs: dict) -> None:
    put_attrs(f.id, {**{k: v for k, v in attrs.items() if k != "status"}, "hydroservo_version": __version__})


def _describe_signals(g, specs) -> None:
    """units, description, origin of every signal in the group ``g``; ``t`` the dimension scale."""
    gid = g.id
    names = []
    for name, units, desc in specs:
        put_attrs(open_dataset(gid, name), {"units": units, "description": desc, "origin": _signals.origin(name)})
        names.append(name)
    # the time base, as NIX and CF readers expect it: t is the dimension scale of
    # every signal (xarray names the axis 't'), and the sampling interval is an attribute
    if "t" in names:
        set_time_scale(gid, names, "t")


def _write_tail(f, attrs: dict, metrics: dict, plant_params: dict | None, early: bool = False) -> None:
    g = f["signals"]
    if "rate_Hz" in attrs:
        put_attrs(g.id, {"sampling_interval": 1.0 / float(attrs["rate_Hz"]), "sampling_interval_units": "s"})
    gm = f.require_group("metrics")
    for name, (value, units) in metrics.items():
        put_attrs(new_dataset(gm.id, name, (), data=float(value), early=early), {"units": units})
    if plant_params is not None:
        gp = f.create_group("plant_params")
        for name, (value, meta) in plant_params.items():
            put_attrs(new_dataset(gp.id, name, (), data=float(value), early=early),
                       {"units": meta["unit"], "source": meta["source"], "description": meta["description"]})


def _sampling_interval(f, attrs: dict) -> None:
    if "rate_Hz" in attrs:
        put_attrs(f["signals"].id, {"sampling_interval": 1.0 / float(attrs["rate_Hz"]),
                                    "sampling_interval_units": "s"}, replace=True)


def _parameter_values(f, plant_params: dict | None, have: dict) -> None:
    """The values of /plant_params: those that differ from ``have``, the ones the file holds
    (from the skeleton: the values of the run that made it; a sweep over gains writes none)."""
    gid = f["plant_params"].id
    for name, (value, _) in (plant_params or {}).items():
        v = float(value)
        if have.get(name) != v or v != v:  # (NaN: written)
            write_whole(open_dataset(gid, name), np.array(v))


def _pp_key(plant_params: dict | None) -> tuple:
    return tuple((k, m["unit"], m["source"], m["description"]) for k, (_, m) in (plant_params or {}).items())


#: root attributes a run writes at its very end (not in a skeleton)
_LAST = ("status", "reason", "signals_sha256")




def _json_default(v):
    """JSON for what the start attributes may hold besides str/int/float/bool (numpy scalars)."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def _columns(rows) -> np.ndarray:
    """rows (m, n) as float64 columns (n, m), C-contiguous: transposed 512 rows at a time,
    which stays in the cache (1.8x faster than one ``ascontiguousarray(rows.T)`` at 10 000 x 36)."""
    rows = np.asarray(rows, dtype=np.float64)
    if rows.ndim != 2:
        return np.ascontiguousarray(rows.T)
    m, n = rows.shape
    out = np.empty((n, m), dtype=np.float64)
    for i in range(0, m, 512):
        out[:, i:i + 512] = rows[i:i + 512].T
    return out


def _open_swmr_write(path: Path) -> h5py.File:
    """The run file at ``path`` opened for writing in SWMR mode from the start (HDF5's
    ``H5F_ACC_SWMR_WRITE``; h5py's ``swmr_mode = True`` switches a file already open for
    writing, and a process killed between the two leaves a file no reader opens), in HDF5's
    latest format, with a chunk cache of two chunks per dataset: the writer appends whole
    chunks and never reads back, and HDF5's default (8 MiB per dataset) would hold 8 MiB x
    n_signals."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_libver_bounds(h5py.h5f.LIBVER_LATEST, h5py.h5f.LIBVER_LATEST)
    mdc, slots, _, w0 = fapl.get_cache()
    fapl.set_cache(mdc, slots, 2 * CHUNK * 8, w0)
    return h5py.File(h5py.h5f.open(os.fsencode(path), h5py.h5f.ACC_RDWR | h5py.h5f.ACC_SWMR_WRITE, fapl=fapl))


class RunWriter:
    """``run.h5`` of a run in progress: created whole but empty, appended block by block in
    SWMR mode, rebuilt and renamed at ``finish`` (see the module docstring).  Not thread-safe:
    one thread (hydrocli.storage.stream's writer) calls ``append``.

    ``compress``: gzip + shuffle the streamed chunks (a long run, whose final file is copied
    chunk for chunk); otherwise they are stored plain.  ``keep``: the rows are also kept in
    memory up to this many; when ``tail`` hands every row out (kept, or read back), the final
    file is written from them.  ``durable``: fsync the streamed file (once a second), the
    final file and the folder renames, so a power cut cannot lose what was stored; a process
    crash needs none of it (the page cache outlives the process, and the flock says crashed)."""

    def __init__(self, run_dir: Path, attrs: dict, specs, plant_params: dict, tables: dict | None = None,
                 compress: bool = True, durable: bool = True, keep: int = 0, lazy: bool = False):
        self.tables = tables or {}
        self.dir = Path(run_dir)
        self.path = self.dir / FILENAME
        self.specs = tuple(specs)
        self.attrs = dict(attrs)
        self.plant_params = plant_params
        self.signals_sha256 = ""  # the final file's checksum, once ``finish`` has written it
        self.compress = compress
        self.durable = durable
        self.rows = 0
        self.f = None
        self.made = False  # the streamed file exists (made at the start, or at the first hand-over when lazy)
        self._ids: list = []
        self._whole: dict | None = None  # every row, as given to ``tail`` (a short run)
        self._digest = None  # their checksum, hashed in a thread from ``tail`` on
        self.keep = int(keep)            # rows kept in memory too (up to this many): no read-back
        self._kept: list | None = [] if keep > 0 else None
        # lazy: the streamed file is made at the first hand-over before the run's end (a block
        # filled, or the engine's hand-over once a second); a run whose rows come in one
        # hand-over at its end (a short simulation) writes only its final file
        self.lazy = bool(lazy) and self.keep > 0
        self.planned = int(self.attrs.get("ticks_planned", 0) or 0)
        self._lock = take_lock(self.dir, socket.gethostname())
        try:
            self._write_start()
            if self.lazy:
                check_room(self.dir, 0, 4096 * (len(self.specs) + 8))
            else:
                self._create()
        except BaseException:
            self._drop_file()
            release_lock(self.dir, self._lock, remove=True)
            self._lock = None
            raise

    def _create(self) -> None:
        check_room(self.dir, 0, 4096 * (len(self.specs) + 8))
        # the objects every run of this kind has (signals described, t their scale, the plant
        # parameters named) come from a skeleton file made once per process; the run adds its
        # own attributes and parameter values.  The file is made whole beside run.h5, renamed
        # into place closed, and opened straight in SWMR mode: whenever the process dies there
        # is no run.h5 yet, a closed one, or one in SWMR mode, and every reader opens each of
        # them (``repair`` closes the last, as it marks the other two crashed)
        key = ("stream", self.specs, _pp_key(self.plant_params), self.compress)
        with staged(self.path, self.durable) as tmp:
            held = image.stream_file(tmp, key, self._skeleton,
                                     {k: float(v) for k, (v, _) in (self.plant_params or {}).items()})
            with h5py.File(tmp, "r+", libver="latest") as f:
                _set_attrs(f, {**self.attrs, "writer_pid": os.getpid(), "writer_host": socket.gethostname()})
                put_attrs(f.id, {"status": RUNNING, "reason": ""}, replace=True)
                _sampling_interval(f, self.attrs)
                _parameter_values(f, self.plant_params, held)
        # SWMR: every dataset and attribute exists; from here on only resize + write
        self.f = f = _open_swmr_write(self.path)
        gid = f["signals"].id
        self._ids = [open_dataset(gid, name) for name, _, _ in self.specs]
        self.made = True
        self._synced = self._flushed = time.monotonic()
        self._unflushed = 0

    def _write_start(self) -> None:
        """The start sidecar (``START``): what ``list`` and ``show`` need of a run that has no
        file yet (it reads ``running`` while the writer holds the lock, else ``crashed``)."""
        doc = {"format": 1,
               "attrs": {**self.attrs, "writer_pid": os.getpid(), "writer_host": socket.gethostname(),
                         "status": RUNNING, "reason": ""},
               "plant_params": {k: [float(v), str(m.get("units", "")), str(m.get("source", "")),
                                    str(m.get("description", ""))]
                                for k, (v, m) in (self.plant_params or {}).items()}}
        text = json.dumps(doc, ensure_ascii=False, default=_json_default)
        with open(self.dir / START, "w", encoding="utf-8") as fh:  # (in the staging folder: never seen half-written)
            fh.write(text)

    def _skeleton(self, f, early: bool) -> None:
        """The streamed file's objects (``image.stream_file``; nothing is allocated early)."""
        g = f.create_group("signals")
        for name, _, _ in self.specs:
            new_dataset(g.id, name, 0, resizable=True, compress=self.compress)
        _describe_signals(g, self.specs)
        _write_tail(f, {}, {}, self.plant_params)

    def _drop_file(self) -> None:
        if self.f is not None:
            try:
                self.f.close()
            except Exception:  # noqa: BLE001 - closing a file whose disk failed
                pass
            self.f = None
        for p in (self.path, self.dir / PARTIAL, *temporaries(self.dir, FILENAME)):
            try:
                p.unlink()
            except OSError:
                pass

    def append(self, rows: np.ndarray, owned: bool = False) -> None:
        """Append rows (m, n_signals) and flush: a reader sees them from now on.  A lazy writer
        whose file is not made yet keeps the last hand-over of a run (the planned ticks
        reached) in memory only; any other hand-over makes the file first.  ``owned``: the
        caller never writes into ``rows`` again, so rows laid out by column (float64, each
        signal's samples contiguous) are kept as they are, not copied."""
        m = rows.shape[0]
        a, n1 = self.rows, self.rows + m
        if owned and rows.ndim == 2 and rows.dtype == np.float64 and rows.strides[0] == 8 and \
                (rows.base is None or rows.base.size <= 2 * rows.size):  # (a short hand-over of a big buffer: copied)
            cols = rows.T  # (n_signals, m), each row contiguous
        else:
            cols = _columns(rows)  # each signal's samples contiguous
        if not self.made:
            if self.lazy and self._kept is not None and n1 >= self.planned and n1 <= self.keep:
                self._kept = self._kept + [cols]
                self.rows = n1
                return
            self._create()
            if a:  # (rows kept before the file was made: into it first)
                self._write(np.concatenate(self._kept, axis=1), 0, a)
        self._write(cols, a, n1)
        self.rows = n1
        if self._kept is not None:
            self._kept = self._kept + [cols] if n1 <= self.keep else None

    def _write(self, cols: np.ndarray, a: int, n1: int) -> None:
        # (the rows appended since the last flush may still be in HDF5's caches, not in st_size)
        check_room(self.dir, self._size() + self._unflushed, cols.nbytes + 4096 * len(self._ids))
        append_columns(self._ids, cols, a, n1)
        self._unflushed += cols.nbytes
        now = time.monotonic()
        if now - self._flushed >= FLUSH_EVERY_S:
            self.f.flush()
            self._flushed, self._unflushed = now, 0
            if self.durable and now - self._synced >= FSYNC_EVERY_S:  # to the disk: a power cut
                fsync_path(self.path)
                self._synced = now

    def _size(self) -> int:
        try:
            return os.stat(self.path).st_size
        except OSError:
            return 0

    def read_rows(self, a: int, b: int) -> np.ndarray:
        """Rows a .. b-1 as stored (to move the run elsewhere)."""
        if not self.made and self._kept is not None:  # no file made yet: the rows kept
            whole = np.concatenate(self._kept, axis=1) if self._kept else np.empty((len(self.specs), 0))
            return np.ascontiguousarray(whole[:, a:b].T)
        return np.column_stack([h5py.Dataset(did)[a:b] for did in self._ids])

    def tail(self, limit: int) -> tuple[int, dict[str, np.ndarray]]:
        """(a, {signal: rows a .. rows-1}) with a = max(0, rows - limit): the stored rows, kept
        in memory (``keep``) or read back from the file (after ``close_stream``).  When that is
        every row (a == 0), ``finish`` writes the final file from them instead of copying the
        file's chunks."""
        a = max(0, self.rows - int(limit))
        m = self.rows - a
        out: dict[str, np.ndarray] = {}
        if self._kept is not None and sum(c.shape[1] for c in self._kept) == self.rows:
            whole = (self._kept[0] if len(self._kept) == 1 else np.concatenate(self._kept, axis=1)) \
                if self._kept else np.empty((len(self.specs), 0))
            out = {name: whole[i, a:] for i, (name, _, _) in enumerate(self.specs)}
            self._whole = out if a == 0 else None
            if a == 0 and self._digest is None:  # every row: hashed meanwhile (the metrics run), for finish
                self._digest = _Checksum(out)
            return a, out
        with open_read(self.path) as f:
            out = read_span(f["signals"].id, [name for name, _, _ in self.specs], a, m)
        self._whole = out if a == 0 else None
        return a, out

    def close_stream(self) -> None:
        """End the SWMR phase (the rows stay; ``finish`` builds the final file)."""
        if self.f is not None:
            f, self.f = self.f, None
            self._ids = []
            f.close()

    def moved(self, new_dir: Path) -> None:
        """The run folder was renamed (``publish``); the open file and lock go with it."""
        self.dir = Path(new_dir)
        self.path = self.dir / FILENAME
        if self.durable:
            fsync_path(self.dir.parent)  # the new name, durably

    def finish(self, attrs: dict, metrics: dict[str, tuple[float, str]], last_word=None,
               dest_dir: Path | None = None) -> Path:
        """Write the final file: rows, attrs, metrics, status last; rename it into place (into
        ``dest_dir`` instead, a fresh run folder elsewhere, when this one cannot take it).
        ``last_word()`` -> (status, reason), asked just before the status is written."""
        self.close_stream()
        out_dir = Path(dest_dir) if dest_dir is not None else self.dir
        part = out_dir / PARTIAL
        size = self._size() or self.rows * 8 * len(self.specs)
        check_room(out_dir, 0, size + 4096 * (len(self.specs) + len(metrics) + 8))
        if self._whole is None and self._kept is not None and sum(c.shape[1] for c in self._kept) == self.rows:
            self.tail(self.rows)  # the metrics never read the rows (interrupted, or failed): they are still here
        whole = self._whole
        if whole is not None and any(v.size != self.rows for v in whole.values()):
            whole = None
        digest = self._digest if whole is not None and self._digest is not None else None
        if digest is None and whole is not None:
            digest = _Checksum(whole)
        root = {**{k: v for k, v in attrs.items() if k not in _LAST}, "ticks": attrs.get("ticks", self.rows),
                "hydroservo_version": __version__}
        if whole is not None:  # every row is in memory: a skeleton of the final file, with the run's values spliced in
            key = ("final", self.specs, self.rows, _pp_key(self.plant_params),
                   tuple((k, str(u)) for k, (_, u) in metrics.items()))
            values = {f"signals/{name}": whole[name] for name, _, _ in self.specs}
            values.update({f"metrics/{k}": np.float64(float(v)) for k, (v, _) in metrics.items()})
            values.update({f"plant_params/{k}": np.float64(float(v)) for k, (v, _) in (self.plant_params or {}).items()})
            extra, pending = image.final_file(part, key, lambda f, early: self._final_skeleton(f, root, metrics, early),
                                              values)
        with h5py.File(part, "r+" if whole is not None else "w") as dst:
            if whole is not None:
                for name, v in pending.items():  # (signals too large to splice; every value in the fallback)
                    if np.size(v):
                        write_whole(dst[name].id, v)
                put_changed(dst.id, root, extra["attrs"])
                if extra["rate"] != attrs.get("rate_Hz"):
                    _sampling_interval(dst, attrs)
            else:
                put_attrs(dst.id, root)
                g = dst.create_group("signals")
                with open_read(self.path) as src:  # (a reader of this process, e.g. a watch, may hold it open)
                    for name, _, _ in self.specs:
                        copy_chunks(src["signals"][name], g.id, name, self.rows)
                    copy_object(src.id, "plant_params", dst.id)  # the plant parameters as streamed
                _describe_signals(g, self.specs)
                _write_tail(dst, attrs, metrics, None)
            self.signals_sha256 = _write_tables_and_checksum(dst, self.tables, whole, digest)
            status, reason = last_word() if last_word is not None else (attrs["status"], attrs.get("reason", ""))
            put_attrs(dst.id, {"reason": reason})
            # status is written last: a file that says complete has everything above
            put_attrs(dst.id, {"status": status})
        final = out_dir / FILENAME
        commit(part, final, self.durable)
        if out_dir == self.dir:
            try:  # the final file is in place: the start sidecar has said its part (a copy a
                os.unlink(self.dir / START)  # power cut brings back is ignored beside run.h5)
            except OSError:
                pass
        self.release()
        return final

    def _final_skeleton(self, f, root: dict, metrics: dict, early: bool) -> dict:
        """The final file's objects (``image.final_file``): signals (contiguous, rows long,
        described, t their scale), metrics and plant parameters named, with their units, and the
        root attributes of the run that makes it (the next runs of the kind rewrite only those
        that differ: in a process, provenance and most of the config repeat).  ``early``: the
        datasets are allocated early, so their values can be spliced in (the signals only up to
        ``image.SPLICE_MAX``).  Returns the root attributes and rate it holds."""
        g = f.create_group("signals")
        signals_early = early and self.rows * len(self.specs) * 8 <= image.SPLICE_MAX
        for name, _, _ in self.specs:
            new_dataset(g.id, name, self.rows, early=signals_early)
        _describe_signals(g, self.specs)
        rate = {"rate_Hz": root["rate_Hz"]} if "rate_Hz" in root else {}
        _write_tail(f, rate, {k: (0.0, u) for k, (_, u) in metrics.items()}, self.plant_params, early=early)
        put_attrs(f.id, root)
        return {"attrs": dict(root), "rate": root.get("rate_Hz")}

    def release(self) -> None:
        """Let go of the lock (what is left reads as whatever its status says, or crashed)."""
        release_lock(self.dir, self._lock, remove=True)
        self._lock = None

    @property
    def owned(self) -> bool:
        """True while this writer holds the run's lock (neither finished, released nor discarded)."""
        return self._lock is not None

    def discard(self) -> None:
        """Remove the file and its folder (a run stopped before its first tick)."""
        self._drop_file()
        self.release()
        try:
            for p in self.dir.iterdir():
                p.unlink()
            self.dir.rmdir()
        except OSError:
            pass


