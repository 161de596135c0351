"""The run store: ``runs/<run_id>/run.h5``, one HDF5 file per run (h5py).

Layout (MATLAB's ``h5read`` and h5py read it in three lines):

    /                 attrs: run_id, created (ISO 8601 UTC), hydroservo_version, config (resolved
                      YAML), config_sha256, seed, backend, status, reason, way_out, name,
                      duration_s, rate_Hz, ticks, writer_pid, writer_host
    /signals/<name>   1-D float64, ``t`` first (the dimension scale of the others); attrs
                      units, description, origin (measured | sim | engine | controller: the
                      signal contract of hydrocli.model.signals); group attrs sampling_interval [s]
    /metrics/<name>   scalar float64; attr units
    /plant_params/<n> scalar float64; attrs units, source, description

Written while the run runs (``RunWriter``): before the first tick the start sidecar
``run.start.json`` (the start attributes and plant parameters, JSON; removed once the final
file is in place) is written; ``run.h5`` is created (a rig: before the first tick; a
simulation: lazily, at its first hand-over before the run's end, so a short simulation
whose rows come in one hand-over at its end never has one and writes only its final file)
with every dataset empty, chunked (4096 samples) and resizable (plain for a run within the
metrics window, gzip + shuffle beyond), and ``status = running``; then it is switched to
SWMR mode, and each block of rows the engine hands over is appended and flushed (at most
every 50 ms of wall time; a rig's file is fsynced at most once a second), so a reader
(``hydroservo watch``, ``show``, ``plot``) can open it live with ``swmr=True``.  At the end
the file is rebuilt as ``run.h5.partial`` in the default (HDF5 1.8-readable) format: a run
within the metrics window from its rows kept in memory (contiguous datasets), a longer one
with its chunks copied as stored (no recompression); metrics; ``status`` written last;
renamed over ``run.h5`` (fsynced first on a rig): a file that says ``complete`` is whole.
The objects every run of a kind has (signals with units, descriptions, origin and ``t``
as their dimension scale; plant parameters and metrics named) are made once per process
as in-memory file images (skeletons) and copied; each run writes its own values.

Running or crashed: while it writes, the writer holds an exclusive ``flock`` on
``run.lock`` beside the file (the kernel drops it when the process dies, however it
dies; a power loss takes it too).  A file whose status says ``running`` is
``crashed`` when nobody holds that lock (``liveness``); so is a folder with no ``run.h5``
but its start sidecar (``start_attrs``: 0 ticks, listed and shown from the sidecar).  A crashed file keeps every
block flushed before the crash (at most about one second of rows is lost).

Statuses: complete | failed | interrupted | running (only while its writer lives) |
crashed (read side only: ``running`` in a file whose writer is gone).  Run ids sort by
creation time and carry the config name: ``20261212T081530123Z_ch2_open_loop_sine``.
"""

from __future__ import annotations

import datetime as _dt
import errno
import hashlib
import itertools
import json
import os
import socket
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from hydrocli import __version__
from hydrocli.model import signals as _signals

# where runs are, liveness, tags and notes, the runs index: hydrocli.storage.runindex (no h5py, so that
# `hydroservo list` starts fast), re-exported here
from hydrocli.storage.runindex import (  # noqa: F401
    CRASHED, FILENAME, INDEX, INDEX_FORMAT, LOCKNAME, MAX_ID, META, NOT_RUNS, RUNNING, START, STATUSES, RunEntry,
    StoreError, _atomic_write, _entry, _flatten, _load_index, _run_dirs, _short, _stamp, find, find_dir, list_runs,
    liveness, read_meta, resolve_root, update_meta, utc_now_iso, writer_alive)

#: chunk length of every signal [samples] (32 KiB of float64, ECOSYSTEM.md: 4096-16384)
CHUNK = 4096
#: gzip level of the signals (1-4 with shuffle, ECOSYSTEM.md; 1 keeps the writer cheap)
GZIP_LEVEL = 1
#: the streamed file is flushed (its rows made visible to readers and kept by a crash) at most
#: this often [s of wall time], and when it is closed; a rig hands its rows over once a second,
#: so each of its hand-overs is flushed; a fast simulation flushes a few times, not per block
FLUSH_EVERY_S = 0.05
#: a durable (rig) run's streamed file is fsynced at most this often [s of wall time]
FSYNC_EVERY_S = 1.0


def new_run_id(name: str, now: _dt.datetime | None = None) -> str:
    now = now or _dt.datetime.now(_dt.timezone.utc)
    return now.strftime("%Y%m%dT%H%M%S") + f"{now.microsecond // 1000:03d}Z_{name}"


class StoreUnwritable(StoreError):
    """The runs folder exists (or could) but cannot take a run: read-only, full, a limit."""


def os_reason(exc: OSError) -> str:
    return exc.strerror or (errno.errorcode.get(exc.errno, "") if exc.errno else "") or str(exc) or type(exc).__name__


def _ensure_root(root: Path) -> None:
    try:
        root.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise StoreError(f"--runs-dir {root}: not a directory") from None
    except OSError as exc:
        raise StoreUnwritable(f"--runs-dir {root}: cannot create it ({os_reason(exc)})") from None
    if not root.is_dir():
        raise StoreError(f"--runs-dir {root}: not a directory")


def _new_folder(root: Path, d: Path) -> bool:
    """mkdir d: True if made, False if it is there already."""
    try:
        d.mkdir()
        return True
    except FileExistsError:
        return False
    except OSError as exc:
        raise StoreUnwritable(f"--runs-dir {root}: cannot make a run folder in it ({os_reason(exc)})") from None


#: a staging folder (``.<run_id>.<pid>.new``) older than this whose writer is gone is removed
STALE_STAGING_S = 60.0


def stage(root: Path, name: str, run_id: str | None = None) -> tuple[str, Path]:
    """A hidden staging folder for a new run, ``root/.<run_id>.<pid>.new``; ``publish`` renames
    it to ``root/<run_id>`` once its file exists, so a run folder never appears empty (a
    process killed in between leaves only the hidden folder, removed by a later ``stage``).
    With ``run_id`` given (a run moved to the fallback folder) that id or nothing."""
    _ensure_root(root)
    _sweep_staging(root)
    while True:
        rid = run_id or new_run_id(name)
        d = root / f".{rid}.{os.getpid()}.new"
        if not (root / rid).exists() and _new_folder(root, d):
            return rid, d
        if run_id:
            raise StoreUnwritable(f"--runs-dir {root}: a run {rid} is there already")


def publish(staging: Path, run_id: str) -> Path:
    """Rename a staging folder to its run id (atomic; never onto a run that is there)."""
    final = staging.parent / run_id
    try:
        os.rename(staging, final)  # onto an existing non-empty folder this fails
    except OSError as exc:
        raise StoreUnwritable(f"{final}: cannot publish the run ({os_reason(exc)})") from None
    return final


#: when this process last looked for stale staging folders, per runs folder (a look lists the
#: whole folder: once per run would make a long sweep's runs cost O(n) each)
_SWEPT: dict[str, float] = {}


def _sweep_staging(root: Path) -> None:
    import shutil

    now = time.monotonic()
    if now - _SWEPT.get(str(root), -1e9) < STALE_STAGING_S / 2:
        return
    _SWEPT[str(root)] = now
    try:
        entries = [d for d in root.iterdir() if d.name.startswith(".") and d.name.endswith(".new")]
    except OSError:
        return
    for d in entries:
        try:
            if time.time() - d.stat().st_mtime > STALE_STAGING_S and not writer_alive(d):
                shutil.rmtree(d, ignore_errors=True)
        except OSError:
            continue


def write_run(run_dir: Path, attrs: dict, signals: list[tuple[str, np.ndarray, str, str]],
              metrics: dict[str, tuple[float, str]], plant_params: dict[str, tuple[float, dict]],
              tables: dict[str, tuple[np.ndarray, dict]] | None = None) -> Path:
    """Write a whole run held in memory (tests, imports) to ``run.h5.partial``, then rename it
    to ``run.h5``; the layout is the streamed one's (``RunWriter``).

    ``tables`` are extra datasets under /tables (the reference table a run read, so
    ``hydroservo rerun`` needs nothing outside the file)."""
    final = run_dir / FILENAME
    part = run_dir / (FILENAME + ".partial")
    data = {name: np.asarray(d, dtype=np.float64) for name, d, _, _ in signals}
    with h5py.File(part, "w") as f:
        _set_attrs(f, {k: v for k, v in attrs.items() if k != "status"})
        g = f.create_group("signals")
        for name, d in data.items():
            _new_dataset(g.id, name, d.size, data=d)
        _describe_signals(g, [(name, units, desc) for name, _, units, desc in signals])
        _write_tail(f, attrs, metrics, plant_params)
        _write_tables_and_checksum(f, tables, data)
        # status is written last: a file that says complete has everything above
        _put_attrs(f.id, {"status": attrs["status"]}, replace=True)
    os.replace(part, final)
    return final


def _write_tables_and_checksum(f, tables: dict | None, data=None, digest=None) -> str:
    """/tables (a run's reference table, for ``rerun``) and ``signals_sha256`` over the signal
    data (checked on every read, so a flipped bit reads as damaged, never as complete);
    ``data`` (name -> array, the signals as written) spares reading them back, and ``digest()``
    (its checksum, computed meanwhile) spares computing it here."""
    for name, (d, meta) in (tables or {}).items():
        gt = f.require_group("tables")
        d = np.asarray(d, dtype=np.float64)
        did = _new_dataset(gt.id, name, d.shape, data=d)
        _put_attrs(did, meta)
    sha = digest() if digest is not None else signals_checksum(f["signals"] if data is None else data)
    _put_attrs(f.id, {"signals_sha256": sha}, replace=True)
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


def fallback_root() -> Path:
    """Where a run goes when its runs folder cannot take it (read-only, full, a file-size limit)."""
    import tempfile

    return Path(tempfile.gettempdir()) / "hydroservo-fallback"


def _take_lock(run_dir: Path) -> int:
    """Create ``run.lock`` and hold an exclusive flock on it for as long as the writer lives."""
    fd = os.open(run_dir / LOCKNAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except ImportError:  # no flock (Windows): the lock file's existence is all a reader has
        pass
    except OSError:
        os.close(fd)
        raise
    os.write(fd, f"{os.getpid()} {socket.gethostname()}\n".encode())
    return fd


def _release_lock(run_dir: Path, fd: int | None, remove: bool) -> None:
    if fd is None:
        return
    if remove:
        try:
            os.unlink(run_dir / LOCKNAME)
        except OSError:
            pass
    try:
        os.close(fd)
    except OSError:
        pass


# ---------------------------------------------------------------- writing HDF5 objects, cheaply
#
# Through h5py's low-level API: the high-level ``attrs[k] = v`` and ``create_dataset`` cost
# 50-90 us each here (type guessing, a temporary name, existence checks), the low-level calls
# 10-15 us, and a run file has ~300 such objects (measured: benchmarks/bench_store.py).  The
# objects are the ones h5py's high-level API makes: a str is a scalar variable-length UTF-8
# string, an int an int64, a float a float64 (anything else goes through h5py's own
# conversion); datasets are float64, without time stamps (h5py's default).

_SCALAR = h5py.h5s.create(h5py.h5s.SCALAR)
_STR = h5py.string_dtype()
_VSTR = h5py.h5t.py_create(_STR, logical=True)


def _put_attrs(oid, attrs: dict, replace: bool = False) -> None:
    """Create each attribute of ``attrs`` on the object ``oid`` (a low-level id); ``replace``:
    one that is there already is replaced."""
    for k, v in attrs.items():
        name = k.encode()
        if replace and h5py.h5a.exists(oid, name):
            h5py.h5a.delete(oid, name)
        if isinstance(v, str):
            a = h5py.h5a.create(oid, name, _VSTR, _SCALAR)
            a.write(np.array(v, dtype=_STR))
        elif isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)):
            a = h5py.h5a.create(oid, name, h5py.h5t.STD_I64LE, _SCALAR)
            a.write(np.array(v, dtype=np.int64))
        elif isinstance(v, (float, np.floating)):
            a = h5py.h5a.create(oid, name, h5py.h5t.IEEE_F64LE, _SCALAR)
            a.write(np.array(v, dtype=np.float64))
        else:  # bools, arrays, bytes: as h5py's high-level API stores them
            h5py.AttributeManager(_object(oid)).create(k, v)


def _object(oid):
    return h5py.Dataset(oid) if isinstance(oid, h5py.h5d.DatasetID) else h5py.Group(oid)


def _new_dataset(gid, name: str, shape, data=None, resizable: bool = False, compress: bool = False,
                 early: bool = False):
    """A float64 dataset in the group ``gid``: contiguous when it is written whole from
    ``data``; chunked (CHUNK samples) and resizable when ``resizable`` (the streamed file),
    gzip + shuffle when ``compress``.  ``early``: its (contiguous) space is allocated at once
    and never filled, so a skeleton knows where its values go (``_splice``).  Returns its
    low-level id."""
    shape = (shape,) if isinstance(shape, (int, np.integer)) else tuple(shape)
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_obj_track_times(False)
    if early:
        dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
        dcpl.set_fill_time(h5py.h5d.FILL_TIME_NEVER)
    if resizable:
        space = h5py.h5s.create_simple(shape, (h5py.h5s.UNLIMITED,) * len(shape))
        dcpl.set_chunk((CHUNK,))
        if compress:
            dcpl.set_shuffle()
            dcpl.set_deflate(GZIP_LEVEL)
    else:
        space = _SCALAR if shape == () else h5py.h5s.create_simple(shape)
    did = h5py.h5d.create(gid, name.encode(), h5py.h5t.IEEE_F64LE, space, dcpl=dcpl)
    if data is not None and np.size(data):
        did.write(h5py.h5s.ALL, h5py.h5s.ALL, np.ascontiguousarray(data, dtype=np.float64))
    return did


def _set_attrs(f, attrs: dict) -> None:
    _put_attrs(f.id, {**{k: v for k, v in attrs.items() if k != "status"}, "hydroservo_version": __version__})


def _describe_signals(g, specs) -> None:
    """units, description, origin of every signal in the group ``g``; ``t`` the dimension scale."""
    gid = g.id
    ids = {}
    for name, units, desc in specs:
        did = h5py.h5d.open(gid, name.encode())
        ids[name] = did
        _put_attrs(did, {"units": units, "description": desc, "origin": _signals.origin(name)})
    # the time base, as NIX and CF readers expect it: t is the dimension scale of
    # every signal (xarray names the axis 't'), and the sampling interval is an attribute
    if "t" in ids:
        h5py.h5ds.set_scale(ids["t"], b"t")
        for name, did in ids.items():
            if name != "t":
                h5py.h5ds.attach_scale(did, ids["t"], 0)


def _write_tail(f, attrs: dict, metrics: dict, plant_params: dict | None, early: bool = False) -> None:
    g = f["signals"]
    if "rate_Hz" in attrs:
        _put_attrs(g.id, {"sampling_interval": 1.0 / float(attrs["rate_Hz"]), "sampling_interval_units": "s"})
    gm = f.require_group("metrics")
    for name, (value, units) in metrics.items():
        _put_attrs(_new_dataset(gm.id, name, (), data=float(value), early=early), {"units": units})
    if plant_params is not None:
        gp = f.create_group("plant_params")
        for name, (value, meta) in plant_params.items():
            _put_attrs(_new_dataset(gp.id, name, (), data=float(value), early=early),
                       {"units": meta["unit"], "source": meta["source"], "description": meta["description"]})


def _sampling_interval(f, attrs: dict) -> None:
    if "rate_Hz" in attrs:
        _put_attrs(f["signals"].id, {"sampling_interval": 1.0 / float(attrs["rate_Hz"]),
                                     "sampling_interval_units": "s"}, replace=True)


def _parameter_values(f, plant_params: dict | None, key: tuple) -> None:
    """The values of /plant_params: those that differ from the ones the skeleton ``key`` was
    made with (the values of the run that made it; a sweep over gains writes none)."""
    gid = f["plant_params"].id
    have = _SKELETON_VALUES.get(key, {})
    for name, (value, _) in (plant_params or {}).items():
        v = float(value)
        if have.get(name) != v or v != v:  # (NaN: written)
            h5py.h5d.open(gid, name.encode()).write(h5py.h5s.ALL, h5py.h5s.ALL, np.array(v))


def _pp_key(plant_params: dict | None) -> tuple:
    return tuple((k, m["unit"], m["source"], m["description"]) for k, (_, m) in (plant_params or {}).items())


#: file images of skeletons (the objects a kind of run always has), made once per process
_SKELETONS: dict[tuple, bytes] = {}
_SKELETON_SEQ = itertools.count()
#: the plant parameter values each skeleton holds (of the run that made it)
_SKELETON_VALUES: dict[tuple, dict] = {}
#: what a skeleton's ``build`` returned (a final skeleton: where its values go, its root attributes)
_SKELETON_EXTRA: dict[tuple, dict] = {}
_SKELETONS_MAX = 16


def _skeleton(key: tuple, build, libver=None, values: dict | None = None) -> bytes:
    """The image of an HDF5 file that ``build(f)`` fills (in memory, core driver), cached by
    ``key``: copying it costs a few microseconds, making its ~250 objects a few milliseconds.
    What ``build`` returns is kept in ``_SKELETON_EXTRA[key]``; when it names ``regions``
    (offset, size) of early-allocated data, those bytes (zeros) are cut out of the cached
    image, and ``_splice`` writes the file with a run's values in their place."""
    image = _SKELETONS.get(key)
    if image is None:
        kw = {"libver": libver} if libver else {}
        # (a name of its own: HDF5 keeps in-memory files by name, process-wide, so two threads
        # building skeletons at once (Dask's threaded workers) must not share one)
        name = f"skeleton-{os.getpid()}-{threading.get_ident()}-{next(_SKELETON_SEQ)}"
        with h5py.File(name, "w", driver="core", backing_store=False, **kw) as f:
            extra = build(f) or {}
            f.flush()
            image = f.id.get_file_image()
        if "regions" in extra:  # (a long run's zeros are not worth keeping in memory)
            gaps, pos = [], 0
            for off, n in extra["regions"]:
                gaps.append(image[pos:off])
                pos = off + n
            gaps.append(image[pos:])
            extra["gaps"] = gaps
            image = b""
        if len(_SKELETONS) >= _SKELETONS_MAX:
            oldest = next(iter(_SKELETONS))
            del _SKELETONS[oldest]
            _SKELETON_VALUES.pop(oldest, None)
            _SKELETON_EXTRA.pop(oldest, None)
        _SKELETONS[key] = image
        _SKELETON_VALUES[key] = {k: float(v) for k, (v, _) in (values or {}).items()}
        _SKELETON_EXTRA[key] = extra
    return image


def _regions(gid, names) -> list[tuple[int, int, str]]:
    """(file offset, size in bytes, name) of the early-allocated datasets ``names`` of ``gid``."""
    out = []
    for name in names:
        did = h5py.h5d.open(gid, name.encode())
        off = did.get_offset()
        if off is not None and did.get_storage_size():
            out.append((int(off), int(did.get_storage_size()), name))
    return out


def _splice(path: Path, extra: dict, values: dict) -> None:
    """Write a final skeleton's image with the run's values in its data regions (``values``:
    region key -> float64 array of exactly the region's size), in one pass: the signals, metric
    and parameter values go to the file as raw little-endian float64, the bytes HDF5 would write."""
    gaps = extra["gaps"]
    for key, (_, n) in zip(extra["keys"], extra["regions"]):
        if values[key].nbytes != n:
            raise ValueError(f"store: {key[1]}: {values[key].nbytes} bytes for a region of {n}")
    with open(path, "wb") as fh:  # (os.writev of the ~200 regions measured 6-9 ms more system time here)
        for i, key in enumerate(extra["keys"]):
            fh.write(gaps[i])
            fh.write(values[key])
        fh.write(gaps[-1])


#: signal data up to this size [bytes] is allocated in the final skeleton and spliced in; past
#: it (a run near the metrics window) the skeleton would hold that much in zeros, twice, so
#: the signals are written through HDF5 into the file made from the image
_SPLICE_MAX = 32 * 1024 * 1024

#: root attribute values that are compared with the skeleton's (others are always written)
_PLAIN = (str, int, bool)


def _put_changed(oid, attrs: dict, have: dict) -> None:
    """Make the root attributes of a file from a skeleton (which holds ``have``, those of the
    run that made it) equal to ``attrs``: an equal str/int/bool is left, any other is written
    again (a float always: -0.0 == 0.0), one the run does not have is removed."""
    todo = {}
    for k, v in attrs.items():
        if k in have:
            old = have[k]
            if type(old) is type(v) and type(v) in _PLAIN and old == v:
                continue
            h5py.h5a.delete(oid, k.encode())
        todo[k] = v
    for k in have:
        if k not in attrs:
            h5py.h5a.delete(oid, k.encode())
    _put_attrs(oid, todo)


#: root attributes a run writes at its very end (not in a skeleton)
_LAST = ("status", "reason", "signals_sha256")


def _write_image(path: Path, image: bytes) -> None:
    """Write a file image so that ``path`` appears whole or not at all (a process killed while
    writing leaves only ``<path>.new``, never a truncated run file)."""
    tmp = path.with_name(path.name + ".new")
    with open(tmp, "wb") as fh:
        fh.write(image)
    os.replace(tmp, path)


def fsync_path(path: Path) -> None:
    """fsync a file or a folder by its path; a path that cannot be opened or flushed is let be
    (its data are written through, which a killed process needs; only a power cut needs more).
    A file through a descriptor open for writing (Windows refuses to flush a read-only one), a
    folder read-only (POSIX cannot open one for writing)."""
    try:
        fd = os.open(path, os.O_RDONLY if os.path.isdir(path) else os.O_WRONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


#: room kept free beyond the data of a write, for HDF5's own metadata [bytes]
_SLACK = 256 * 1024


def check_room(directory: Path, size_now: int, extra: int) -> None:
    """Raise OSError (EFBIG or ENOSPC) *before* HDF5 writes what would not fit: a file-size
    limit or a full disk met inside HDF5 leaves its objects unable to close (h5py then
    crashes the interpreter when it collects them), so the writer refuses the write first
    and the run moves to the fallback folder with a clean file behind it."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
        if soft != resource.RLIM_INFINITY and size_now + extra + _SLACK > soft:
            raise OSError(errno.EFBIG, f"File too large (the process's file-size limit is {soft} bytes)")
    except ImportError:  # Windows: no rlimits
        pass
    try:
        st = os.statvfs(directory)
    except (OSError, AttributeError):
        return
    if st.f_bavail * st.f_frsize < extra + _SLACK:
        raise OSError(errno.ENOSPC, "No space left on device")


def _json_default(v):
    """JSON for what the start attributes may hold besides str/int/float/bool (numpy scalars)."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def _copy_chunks(src, g, name: str, rows: int) -> None:
    """Copy the first ``rows`` of a streamed dataset into a fixed-size one in ``g``, chunk for
    chunk as stored (no recompression).  The copy is in the file's default (earliest) format,
    with a version-1 B-tree chunk index that HDF5 1.8 readers (older MATLAB) open; the SWMR
    dataset's extensible-array index needs HDF5 >= 1.10."""
    if rows == 0:
        _new_dataset(g.id, name, 0)
        return
    # (resizable, so a run shorter than one chunk keeps the chunk shape; in this format that
    # is still a version-1 B-tree)
    did = _new_dataset(g.id, name, rows, resizable=True, compress=src.compression == "gzip")
    for k0 in range(0, rows, CHUNK):
        mask, chunk = src.id.read_direct_chunk((k0,))
        did.write_direct_chunk((k0,), chunk, mask)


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
        self._lock = _take_lock(self.dir)
        try:
            self._write_start()
            if self.lazy:
                check_room(self.dir, 0, 4096 * (len(self.specs) + 8))
            else:
                self._create()
        except BaseException:
            self._drop_file()
            _release_lock(self.dir, self._lock, remove=True)
            self._lock = None
            raise

    def _create(self) -> None:
        check_room(self.dir, 0, 4096 * (len(self.specs) + 8))
        # the objects every run of this kind has (signals described, t their scale, the plant
        # parameters named) come from a skeleton file made once per process; the run adds its
        # own attributes and parameter values
        key = ("stream", self.specs, _pp_key(self.plant_params), self.compress)
        _write_image(self.path, _skeleton(key, lambda f: self._skeleton(f), libver="latest",
                                          values=self.plant_params))
        # a chunk cache of two chunks per dataset: the writer appends whole chunks and never
        # reads back, and HDF5's default (8 MiB per dataset) would hold 8 MiB x n_signals
        f = h5py.File(self.path, "r+", libver="latest", rdcc_nbytes=2 * CHUNK * 8)
        self.f = f
        _set_attrs(f, {**self.attrs, "writer_pid": os.getpid(), "writer_host": socket.gethostname()})
        _put_attrs(f.id, {"status": RUNNING, "reason": ""}, replace=True)
        gid = f["signals"].id
        self._ids = [h5py.h5d.open(gid, name.encode()) for name, _, _ in self.specs]
        _sampling_interval(f, self.attrs)
        _parameter_values(f, self.plant_params, key)
        # SWMR: every dataset and attribute exists before this line; from here on only resize + write
        f.swmr_mode = True
        f.flush()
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

    def _skeleton(self, f) -> None:
        g = f.create_group("signals")
        for name, _, _ in self.specs:
            _new_dataset(g.id, name, 0, resizable=True, compress=self.compress)
        _describe_signals(g, self.specs)
        _write_tail(f, {}, {}, self.plant_params)

    def _drop_file(self) -> None:
        if self.f is not None:
            try:
                self.f.close()
            except Exception:  # noqa: BLE001 - closing a file whose disk failed
                pass
            self.f = None
        for p in (self.path, self.dir / (FILENAME + ".partial"), self.dir / (FILENAME + ".new")):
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
        m = n1 - a
        # (the rows appended since the last flush may still be in HDF5's caches, not in st_size)
        check_room(self.dir, self._size() + self._unflushed, cols.nbytes + 4096 * len(self._ids))
        mspace = h5py.h5s.create_simple((m,))
        for i, did in enumerate(self._ids):
            did.set_extent((n1,))
            fspace = did.get_space()
            fspace.select_hyperslab((a,), (m,))
            did.write(mspace, fspace, cols[i])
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
            gid = f["signals"].id
            mspace = h5py.h5s.create_simple((m,)) if m else None
            for name, _, _ in self.specs:
                did = h5py.h5d.open(gid, name.encode())
                buf = np.empty(m, dtype=np.float64)
                if m:
                    fspace = did.get_space()
                    fspace.select_hyperslab((a,), (m,))
                    did.read(mspace, fspace, buf)
                out[name] = buf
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
        part = out_dir / (FILENAME + ".partial")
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
            _skeleton(key, lambda f: self._final_skeleton(f, root, metrics), values=self.plant_params)
            extra = _SKELETON_EXTRA[key]
            values = {("s", name): whole[name] for name, _, _ in self.specs}
            values.update({("m", k): np.float64(float(v)) for k, (v, _) in metrics.items()})
            values.update({("p", k): np.float64(float(v)) for k, (v, _) in (self.plant_params or {}).items()})
            _splice(part, extra, {k: np.ascontiguousarray(values[k], dtype="<f8") for k in extra["keys"]})
        with h5py.File(part, "r+" if whole is not None else "w") as dst:
            if whole is not None:
                if self.rows and ("s", self.specs[0][0]) not in extra["keys"]:  # (too large to splice)
                    gid = dst["signals"].id
                    for name, _, _ in self.specs:  # contiguous, written whole
                        h5py.h5d.open(gid, name.encode()).write(h5py.h5s.ALL, h5py.h5s.ALL, whole[name])
                _put_changed(dst.id, root, extra["attrs"])
                if extra["rate"] != attrs.get("rate_Hz"):
                    _sampling_interval(dst, attrs)
            else:
                _put_attrs(dst.id, root)
                g = dst.create_group("signals")
                with h5py.File(self.path, "r") as src:
                    for name, _, _ in self.specs:
                        _copy_chunks(src["signals"][name], g, name, self.rows)
                    # the plant parameters as streamed (H5Ocopy: in C, 5x faster than writing them again)
                    h5py.h5o.copy(src.id, b"plant_params", dst.id, b"plant_params")
                _describe_signals(g, self.specs)
                _write_tail(dst, attrs, metrics, None)
            self.signals_sha256 = _write_tables_and_checksum(dst, self.tables, whole, digest)
            status, reason = last_word() if last_word is not None else (attrs["status"], attrs.get("reason", ""))
            _put_attrs(dst.id, {"reason": reason})
            # status is written last: a file that says complete has everything above
            _put_attrs(dst.id, {"status": status})
        if self.durable:
            fsync_path(part)
        final = out_dir / FILENAME
        os.replace(part, final)
        if out_dir == self.dir:
            try:  # the final file is in place: the start sidecar has said its part
                os.unlink(self.dir / START)
            except OSError:
                pass
        if self.durable:
            fsync_path(out_dir)
        self.release()
        return final

    def _final_skeleton(self, f, root: dict, metrics: dict) -> dict:
        """The final file's objects: signals (contiguous, rows long, allocated early, described,
        t their scale), metrics and plant parameters named, with their units, and the root
        attributes of the run that makes it (the next runs of the kind rewrite only those that
        differ: in a process, provenance and most of the config repeat).  Returns where the
        values go (``_splice``) and what it holds."""
        g = f.create_group("signals")
        early = self.rows * len(self.specs) * 8 <= _SPLICE_MAX
        for name, _, _ in self.specs:
            _new_dataset(g.id, name, self.rows, early=early)
        _describe_signals(g, self.specs)
        rate = {"rate_Hz": root["rate_Hz"]} if "rate_Hz" in root else {}
        _write_tail(f, rate, {k: (0.0, u) for k, (_, u) in metrics.items()}, self.plant_params, early=True)
        _put_attrs(f.id, root)
        regions = [(o, n, ("s", k)) for o, n, k in _regions(g.id, [name for name, _, _ in self.specs])]
        regions += [(o, n, ("m", k)) for o, n, k in _regions(f["metrics"].id, list(metrics))]
        if self.plant_params is not None:
            regions += [(o, n, ("p", k)) for o, n, k in _regions(f["plant_params"].id, list(self.plant_params))]
        regions.sort()
        for (o0, n0, _), (o1, _, _) in zip(regions, regions[1:]):
            if o0 + n0 > o1:
                raise RuntimeError("store: overlapping data regions in a final skeleton")
        return {"regions": [(o, n) for o, n, _ in regions], "keys": [k for _, _, k in regions],
                "attrs": dict(root), "rate": root.get("rate_Hz")}

    def release(self) -> None:
        """Let go of the lock (what is left reads as whatever its status says, or crashed)."""
        _release_lock(self.dir, self._lock, remove=True)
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


# ================================================================ checksum


def signals_checksum(signals) -> str:
    """sha256 over every signal: name, dtype, shape and little-endian bytes, in name order.

    ``signals`` is the /signals group of an open file or a mapping name -> array (anything
    whose items give arrays with ``[()]``).  The writer stores it as the root attribute
    ``signals_sha256`` when it closes the file; readers recompute it, so a flipped bit in the
    data reads as a damaged run, not a complete one.
    """
    h = hashlib.sha256()
    for name in sorted(signals.keys()):
        a = np.asarray(signals[name][()])
        a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a)  # (its buffer as it is: the bytes tobytes() would copy)
    return h.hexdigest()


# ================================================================ reading: one run


@dataclass
class RunInfo:
    run_id: str
    path: Path
    attrs: dict
    metrics: dict[str, tuple[float, str]]


def _scalar(v):
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, str):  # h5py hands undecodable bytes back as surrogates: make them printable
        return v.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def open_read(path: Path) -> h5py.File:
    """Open a run file for reading, also while it is written (SWMR) or after its writer
    crashed (a crashed SWMR file opens only with ``swmr=True``).  Readers take no file lock:
    a reader never writes, and a lock inherited by a forked child of another thread (the
    guarded reads of ``_read_entries``) would otherwise refuse the open for a while."""
    last: OSError | None = None
    # (the same process holding the file open with other locking flags refuses a mismatch:
    # then the default flags are the ones that match)
    for kw in ({"locking": False}, {"swmr": True, "locking": False}, {}, {"swmr": True}):
        try:
            return h5py.File(path, "r", **kw)
        except OSError as exc:
            last = exc
    raise last


def read_start(run_dir: Path) -> dict | None:
    """The start sidecar of a run folder ({"attrs": ..., "plant_params": {name: [value, units,
    source, description]}}), or None if it has none (or it cannot be read)."""
    try:
        doc = json.loads((Path(run_dir) / START).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or not isinstance(doc.get("attrs"), dict):
        return None
    if not isinstance(doc.get("plant_params"), dict):
        doc["plant_params"] = {}
    return doc


def start_attrs(path: Path) -> dict | None:
    """Root attributes of a run that has no file at ``path`` but a start sidecar, as a reader
    reports them: ``running`` while its writer holds the lock, else ``crashed``; 0 ticks.
    None if there is a file after all, or no sidecar."""
    path = Path(path)
    if path.exists():
        return None
    return sidecar_attrs(path)


def sidecar_attrs(path: Path) -> dict | None:
    """Root attributes of the run at ``path`` as its start sidecar tells them (``running``
    while its writer holds the lock, else ``crashed``; 0 ticks), file or not; None if it has no
    sidecar (its final file is in place, or it is not a hydroservo run)."""
    early = _from_start(path)
    return None if early is None else early[0]


def _from_start(path: Path) -> tuple[dict, dict, dict, str] | None:
    """(attrs, metrics, plant params, problem) of a run as its start sidecar tells it (running
    or crashed, 0 ticks, no metrics), or None if it has no sidecar: for a run with no file yet,
    and for one whose streamed file cannot be opened because its writer died while making it
    (the file image is in place, but HDF5 still marks it open for writing until SWMR mode)."""
    doc = read_start(Path(path).parent)
    if doc is None:
        return None
    attrs = {k: _scalar(v) for k, v in doc["attrs"].items()}
    attrs["status"] = liveness(path, RUNNING)
    attrs["ticks"] = 0
    params = {}
    for k, v in doc["plant_params"].items():
        try:
            params[k] = float(v[0])
        except (TypeError, ValueError, IndexError):
            pass
    return attrs, {}, params, ""


def _open_or_start(path: Path) -> tuple[h5py.File | None, tuple | None]:
    """(the run file opened for reading, None), or (None, its start sidecar's reading,
    ``_from_start``) for a run that has no file yet or whose writer died while making it;
    StoreError (one line) if it has neither."""
    if not Path(path).exists():
        early = _from_start(path)
        if early is not None:
            return None, early
    try:
        return open_read(path), None
    except Exception as exc:  # noqa: BLE001
        early = _from_start(path)  # (its writer died making it: the sidecar tells the run)
        if early is not None:
            return None, early
        raise StoreError(f"{path}: not a readable hydroservo run ({_reason(exc)})") from None


def _read(path: Path, verify: bool = True) -> tuple[dict, dict, dict, str]:
    """(attrs, metrics, plant params, problem) of a run file; problem '' if it is sound.
    Raises StoreError if it is not a hydroservo run at all.  A run with no file but its
    start sidecar is read from that: running or crashed, no metrics, 0 ticks."""
    f, early = _open_or_start(path)
    if early is not None:
        return early
    try:
        with f:
            attrs = live_attrs(f, path)
            if attrs.get("status") not in STATUSES + (RUNNING, CRASHED) or "signals" not in f or not isinstance(f["signals"], h5py.Group):
                raise StoreError(f"{path}: not a hydroservo run (no status of {', '.join(STATUSES)}, "
                                 "or no /signals)")
            metrics = {}
            if isinstance(f.get("metrics"), h5py.Group):
                for k, ds in f["metrics"].items():
                    if isinstance(ds, h5py.Dataset) and ds.shape == ():
                        metrics[k] = (float(ds[()]), str(_scalar(ds.attrs.get("units", ""))))
            params = {}
            if isinstance(f.get("plant_params"), h5py.Group):
                for k, ds in f["plant_params"].items():
                    if isinstance(ds, h5py.Dataset) and ds.shape == ():
                        params[k] = float(ds[()])
                        dict(ds.attrs)  # touched here, so a read that hangs on them hangs in the guarded child
            if isinstance(f.get("tables"), h5py.Group):  # read here, so rerun's read cannot hang later
                for ds in f["tables"].values():
                    if isinstance(ds, h5py.Dataset):
                        ds[()]
            problem = ""
            if verify:
                problem = _verify(f)
    except StoreError:
        raise
    except Exception as exc:  # noqa: BLE001 (h5py raises OSError, KeyError, TypeError, ValueError ...)
        raise StoreError(f"{path}: not a readable hydroservo run ({_reason(exc)})") from None
    return attrs, metrics, params, problem


def live_attrs(f, path: Path) -> dict:
    """Root attributes as a reader reports them: ``running`` in a file whose writer is gone
    reads ``crashed`` (``liveness``), and a running or crashed run's ``ticks`` is what it holds."""
    attrs = {k: _scalar(v) for k, v in f.attrs.items()}
    if "status" in attrs:
        attrs["status"] = liveness(path, str(attrs["status"]))
        if attrs["status"] in (RUNNING, CRASHED) and isinstance(f.get("signals"), h5py.Group):
            attrs["ticks"] = min((ds.shape[0] for ds in f["signals"].values()), default=0)
    return attrs


def _verify(f) -> str:
    """'' if the signals are whole and match their checksum, else what is wrong (a running or
    crashed file is streamed: its signals may differ by one block, and it has no checksum yet)."""
    g = f["signals"]
    streamed = _scalar(f.attrs.get("status")) == RUNNING
    lengths = set()
    for name, ds in g.items():
        if not isinstance(ds, h5py.Dataset) or ds.ndim != 1 or ds.dtype.kind != "f":
            return f"signal {name!r} is not a 1-D float series"
        lengths.add(ds.shape[0])
        dict(ds.attrs)  # everything load_signals reads is read here (see _read_entries)
    if len(lengths) > 1 and not streamed:
        return "signals have different lengths"
    want = f.attrs.get("signals_sha256")
    if want is None:
        return ""
    if signals_checksum(g) != _scalar(want):
        return "the signal data do not match their checksum (the file is damaged)"
    return ""


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 120 else text[:116] + " ..."


def read_info(path: Path) -> RunInfo:
    """Root attributes and metrics of the run file at ``path`` (not verified against its
    checksum: for readers that already hold the run); StoreError (one line) if unreadable."""
    attrs, metrics, _, _ = _read(Path(path), verify=False)
    return RunInfo(Path(path).parent.name, Path(path), attrs, metrics)


def info(root: Path, run_id: str) -> RunInfo:
    """Root attributes and metrics of a sound run (or of one that has only its start sidecar:
    running or crashed before its first rows were stored); StoreError (one line) otherwise."""
    path = find(root, run_id, started=True)
    vouched = check_readable(path.parent)
    if vouched.status in ("unreadable", "damaged"):
        raise StoreError(f"{path}: {vouched.problem}")
    attrs, metrics, _, problem = _read(path)
    if problem:
        raise StoreError(f"{path}: {problem}")
    return RunInfo(path.parent.name, path, attrs, metrics)


def load_signals(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str], dict]:
    """(signals, units, root attrs) of a stored run; StoreError if it is unreadable or damaged."""
    f, early = _open_or_start(path)
    if early is not None:
        raise StoreError(f"{path}: the run stored no rows ({early[0]['status']} before its first hand-over)")
    try:
        with f:
            problem = _verify(f) if isinstance(f.get("signals"), h5py.Group) else \
                "not a readable hydroservo run (no /signals)"
            if problem:
                raise StoreError(f"{path}: {problem}")
            # a run being written (or crashed) may have one block appended to some signals only
            n = min((ds.shape[0] for ds in f["signals"].values()), default=0)
            sig = {k: ds[:n] for k, ds in f["signals"].items()}
            units = {k: str(_scalar(ds.attrs.get("units", ""))) for k, ds in f["signals"].items()}
            attrs = live_attrs(f, path)
    except StoreError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise StoreError(f"{path}: not a readable hydroservo run ({_reason(exc)})") from None
    return sig, units, attrs


def load_plant_params(path: Path) -> dict[str, tuple[float, str, str]]:
    """{name: (value, units, source)} of the plant parameters a stored run used."""
    if start_attrs(path) is not None:  # no file yet (or crashed before it): the start sidecar's
        doc = read_start(Path(path).parent) or {"plant_params": {}}
        try:
            return {k: (float(v[0]), str(v[1]), str(v[2])) for k, v in doc["plant_params"].items()}
        except (TypeError, ValueError, IndexError) as exc:
            raise StoreError(f"{path}: no readable plant parameters ({_reason(exc)})") from None
    try:
        with open_read(path) as f:
            return {k: (float(ds[()]), str(_scalar(ds.attrs["units"])), str(_scalar(ds.attrs["source"])))
                    for k, ds in f["plant_params"].items()}
    except Exception as exc:  # noqa: BLE001
        raise StoreError(f"{path}: no readable plant parameters ({_reason(exc)})") from None


def load_table(path: Path, name: str = "reference") -> np.ndarray | None:
    """A table stored with the run (/tables/<name>, rows of time, value) or None."""
    try:
        with open_read(path) as f:
            ds = f.get(f"tables/{name}")
            return None if ds is None else np.asarray(ds[()], dtype=np.float64)
    except Exception as exc:  # noqa: BLE001
        raise StoreError(f"{path}: the stored table cannot be read ({_reason(exc)})") from None


# ---------------------------------------------------------------- reading a file that may hang HDF5
#
# Some damage to HDF5 metadata (a zeroed heap, for one) makes the HDF5 library loop forever
# inside an attribute read: no exception, no way to interrupt it from Python.  So a run file
# that the index has not vouched for is first read in a forked child with a deadline; a file
# whose reading does not finish is reported as unreadable instead of hanging `list`/`show`.


def _deadline(path: Path) -> float:
    """Seconds a sound file needs at most: 10 s plus 1 s per 20 MB (the checksum reads it all)."""
    try:
        return 10.0 + os.stat(path).st_size / 20e6
    except OSError:
        return 10.0


def _entries_child(dirs: list[str], conn) -> None:
    try:
        for d in dirs:
            conn.send((Path(d).name, _entry(Path(d)).as_json()))
    finally:
        conn.close()


def _read_entries(dirs: list[Path]) -> dict[str, RunEntry]:
    """``_entry`` of each folder, read in forked children with a deadline per file."""
    import multiprocessing

    try:
        ctx = multiprocessing.get_context("fork")
    except ValueError:  # no fork (not Linux/macOS): read in-process
        return {d.name: _entry(d) for d in dirs}
    if multiprocessing.current_process().daemon:
        # a pool worker (hydroservo sweep) may not have children; it reads the runs it has just
        # written itself, so in-process reading is safe there
        return {d.name: _entry(d) for d in dirs}
    out: dict[str, RunEntry] = {}
    todo = [d for d in dirs]
    while todo:
        recv, send = ctx.Pipe(duplex=False)
        child = ctx.Process(target=_entries_child, args=([str(d) for d in todo], send), daemon=True)
        child.start()
        send.close()
        done = 0
        try:
            for d in todo:
                if not recv.poll(_deadline(d / FILENAME)):
                    break
                name, doc = recv.recv()
                out[name] = RunEntry.from_json(doc)
                done += 1
        except (EOFError, OSError):
            pass
        child.kill()
        child.join()
        recv.close()
        if done < len(todo):  # the next file hung (or killed the reader): report it, go on
            bad = todo[done]
            meta = read_meta(bad)
            out[bad.name] = RunEntry(bad.name, "unreadable", tags=meta["tags"], notes=meta["notes"],
                                     problem="reading the file does not finish (damaged HDF5 metadata)")
            done += 1
        todo = todo[done:]
    return out


def check_readable(run_dir: Path) -> RunEntry:
    """The entry of one run folder, from the index if it is fresh, else read with a deadline."""
    root = run_dir.parent
    stamp = _stamp(run_dir)
    cached = _load_index(root).get(run_dir.name)
    if stamp is not None and isinstance(cached, dict) and cached.get("stamp") == stamp:
        try:
            return RunEntry.from_json(cached["entry"])
        except (KeyError, TypeError, AttributeError):
            pass
    # (no run.h5: nothing that could hang HDF5, read in-process)
    e = _read_entries([run_dir])[run_dir.name] if stamp is not None else _entry(run_dir)
    if e.status == RUNNING:
        e.status = liveness(run_dir / FILENAME, RUNNING)
    return e
