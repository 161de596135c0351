"""The run store: ``runs/<run_id>/run.h5``, one HDF5 file per run (h5py).

Layout (MATLAB's ``h5read`` and h5py read it in three lines):

    /                 attrs: run_id, created (ISO 8601 UTC), hydroservo_version, config (resolved
                      YAML), config_sha256, seed, backend, status, reason, way_out, name,
                      duration_s, rate_Hz, ticks, writer_pid, writer_host
    /signals/<name>   1-D float64, ``t`` first (the dimension scale of the others); attrs
                      units, description, origin (measured | sim | engine | controller: the
                      signal contract of hydrocli.signals); group attrs sampling_interval [s]
    /metrics/<name>   scalar float64; attr units
    /plant_params/<n> scalar float64; attrs units, source, description

Written while the run runs (``RunWriter``): ``run.h5`` is created before the first tick
with every dataset empty, chunked (4096 samples), gzip + shuffle and resizable, and
``status = running``; then it is switched to SWMR mode, and each block of rows the
engine hands over is appended and flushed (fsynced at most once a second), so a reader
(``hydroservo watch``, ``show``, ``plot``) can open it live with ``swmr=True``.  At the end
the file is rebuilt as ``run.h5.partial`` in the default (HDF5 1.8-readable) format: the
datasets copied compressed chunk for chunk, no recompression; metrics; ``status`` written
last; fsynced, then renamed over ``run.h5``: a file that says ``complete`` is whole.

Running or crashed: while it writes, the writer holds an exclusive ``flock`` on
``run.lock`` beside the file (the kernel drops it when the process dies, however it
dies; a power loss takes it too).  A file whose status says ``running`` is
``crashed`` when nobody holds that lock (``liveness``).  A crashed file keeps every
block flushed before the crash (at most about one second of rows is lost).

Statuses: complete | failed | interrupted | running (only while its writer lives) |
crashed (read side only: ``running`` in a file whose writer is gone).  Run ids sort by
creation time and carry the config name: ``20261212T081530123Z_ch2_open_loop_sine``.
"""

from __future__ import annotations

import datetime as _dt
import errno
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from hydrocli import __version__
from hydrocli import signals as _signals

FILENAME = "run.h5"
LOCKNAME = "run.lock"
RUNNING, CRASHED = "running", "crashed"
#: chunk length of every signal [samples] (32 KiB of float64, ECOSYSTEM.md: 4096-16384)
CHUNK = 4096
#: gzip level of the signals (1-4 with shuffle, ECOSYSTEM.md; 1 keeps the writer cheap)
GZIP_LEVEL = 1
#: the streamed file is fsynced at most this often [s of wall time] (flushed after every block)
FSYNC_EVERY_S = 1.0


class StoreError(LookupError):
    """Unknown run id or unreadable run: one line for the user (exit code 2)."""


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


def allocate(root: Path, name: str) -> tuple[str, Path]:
    """Create a fresh, empty run directory (never reuses one)."""
    _ensure_root(root)
    while True:
        run_id = new_run_id(name)
        if _new_folder(root, root / run_id):
            return run_id, root / run_id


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


def _sweep_staging(root: Path) -> None:
    import shutil
    import time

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
              metrics: dict[str, tuple[float, str]], plant_params: dict[str, tuple[float, dict]]) -> Path:
    """Write a whole run held in memory (tests, imports) to ``run.h5.partial``, then rename it
    to ``run.h5``; the layout is the streamed one's (``RunWriter``)."""
    final = run_dir / FILENAME
    part = run_dir / (FILENAME + ".partial")
    with h5py.File(part, "w") as f:
        _set_attrs(f, attrs)
        g = f.create_group("signals")
        n = len(signals[0][1]) if signals else 0
        # an empty signal (run stopped before its first tick) is stored contiguous
        packing = dict(chunks=(min(n, CHUNK),), compression="gzip", compression_opts=GZIP_LEVEL, shuffle=True) \
            if n else {}
        for name, data, _, _ in signals:
            g.create_dataset(name, data=np.asarray(data, dtype=np.float64), **packing)
        _describe_signals(g, [(name, units, desc) for name, _, units, desc in signals])
        _write_tail(f, attrs, metrics, plant_params)
        # status is written last: a file that says complete has everything above
        f.attrs["status"] = attrs["status"]
    os.replace(part, final)
    return final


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


def writer_alive(run_dir: Path) -> bool:
    """True while a live process holds the run's ``run.lock`` (see the module docstring)."""
    lock = run_dir / LOCKNAME
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return False
    try:
        import fcntl

        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        except OSError:
            return False
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except ImportError:
        return True
    finally:
        os.close(fd)


def liveness(path: Path, stored_status: str) -> str:
    """The status a reader reports: ``running`` in a file whose writer is gone reads ``crashed``."""
    if stored_status == RUNNING and not writer_alive(Path(path).parent):
        return CRASHED
    return stored_status


def _set_attrs(f, attrs: dict) -> None:
    for k, v in attrs.items():
        if k != "status":
            f.attrs[k] = v
    f.attrs["hydroservo_version"] = __version__


def _describe_signals(g, specs) -> None:
    for name, units, desc in specs:
        ds = g[name]
        ds.attrs["units"] = units
        ds.attrs["description"] = desc
        ds.attrs["origin"] = _signals.origin(name)
    # the time base, as NIX and CF readers expect it: t is the dimension scale of
    # every signal (xarray names the axis 't'), and the sampling interval is an attribute
    if "t" in g:
        g["t"].make_scale("t")
        for name, _, _ in specs:
            if name != "t":
                g[name].dims[0].attach_scale(g["t"])


def _write_tail(f, attrs: dict, metrics: dict, plant_params: dict | None) -> None:
    g = f["signals"]
    if "rate_Hz" in attrs:
        g.attrs["sampling_interval"] = 1.0 / float(attrs["rate_Hz"])
        g.attrs["sampling_interval_units"] = "s"
    gm = f.require_group("metrics")
    for name, (value, units) in metrics.items():
        ds = gm.create_dataset(name, data=float(value))
        ds.attrs["units"] = units
    if plant_params is not None:
        gp = f.create_group("plant_params")
        for name, (value, meta) in plant_params.items():
            ds = gp.create_dataset(name, data=float(value))
            ds.attrs["units"] = meta["unit"]
            ds.attrs["source"] = meta["source"]
            ds.attrs["description"] = meta["description"]


def _fsync(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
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


def _copy_chunks(src, g, name: str, rows: int) -> None:
    """Copy the first ``rows`` of a streamed dataset into a fixed-size one in ``g``, compressed
    chunk for chunk (no recompression).  The copy is in the file's default (earliest) format,
    with a version-1 B-tree chunk index that HDF5 1.8 readers (older MATLAB) open; the SWMR
    dataset's extensible-array index needs HDF5 >= 1.10."""
    if rows == 0:
        g.create_dataset(name, shape=(0,), dtype=np.float64)
        return
    # (resizable, so a run shorter than one chunk keeps the chunk shape; in this format that
    # is still a version-1 B-tree)
    d = g.create_dataset(name, shape=(rows,), maxshape=(None,), dtype=np.float64, chunks=(CHUNK,),
                         compression="gzip", compression_opts=GZIP_LEVEL, shuffle=True)
    for k0 in range(0, rows, CHUNK):
        mask, chunk = src.id.read_direct_chunk((k0,))
        d.id.write_direct_chunk((k0,), chunk, mask)


class RunWriter:
    """``run.h5`` of a run in progress: created whole but empty, appended block by block in
    SWMR mode, rebuilt and renamed at ``finish`` (see the module docstring).  Not thread-safe:
    one thread (hydrocli.stream's writer) calls ``append``."""

    def __init__(self, run_dir: Path, attrs: dict, specs, plant_params: dict):
        self.dir = Path(run_dir)
        self.path = self.dir / FILENAME
        self.specs = tuple(specs)
        self.attrs = dict(attrs)
        self.plant_params = plant_params
        self.rows = 0
        self.f = None
        self._lock = _take_lock(self.dir)
        try:
            self._create()
        except BaseException:
            self._drop_file()
            _release_lock(self.dir, self._lock, remove=True)
            self._lock = None
            raise

    def _create(self) -> None:
        check_room(self.dir, 0, 4096 * (len(self.specs) + 8))
        # a chunk cache of two chunks per dataset: the writer appends whole chunks and never
        # reads back, and HDF5's default (8 MiB per dataset) would hold 8 MiB x n_signals
        f = h5py.File(self.path, "w", libver="latest", rdcc_nbytes=2 * CHUNK * 8)
        self.f = f
        _set_attrs(f, {**self.attrs, "writer_pid": os.getpid(), "writer_host": socket.gethostname()})
        f.attrs["status"] = RUNNING
        f.attrs["reason"] = ""
        g = f.create_group("signals")
        for name, _, _ in self.specs:
            g.create_dataset(name, shape=(0,), dtype=np.float64, maxshape=(None,), chunks=(CHUNK,),
                             compression="gzip", compression_opts=GZIP_LEVEL, shuffle=True)
        _describe_signals(g, self.specs)
        _write_tail(f, self.attrs, {}, self.plant_params)
        # SWMR: every dataset and attribute exists before this line; from here on only resize + write
        f.swmr_mode = True
        f.flush()
        self.ds = [g[name] for name, _, _ in self.specs]
        self._synced = 0.0

    def _drop_file(self) -> None:
        if self.f is not None:
            try:
                self.f.close()
            except Exception:  # noqa: BLE001 - closing a file whose disk failed
                pass
            self.f = None
        for p in (self.path, self.dir / (FILENAME + ".partial")):
            try:
                p.unlink()
            except OSError:
                pass

    def append(self, rows: np.ndarray) -> None:
        """Append rows (m, n_signals) and flush: a reader sees them from now on."""
        m = rows.shape[0]
        n1 = self.rows + m
        check_room(self.dir, self._size(), rows.nbytes + 4096 * len(self.ds))
        for i, ds in enumerate(self.ds):
            ds.resize((n1,))
            ds[self.rows:n1] = rows[:, i]
        self.f.flush()
        self.rows = n1
        now = time.monotonic()
        if now - self._synced >= FSYNC_EVERY_S:  # to the disk, not only to the OS: a power cut
            _fsync(self.path)
            self._synced = now

    def _size(self) -> int:
        try:
            return os.stat(self.path).st_size
        except OSError:
            return 0

    def read_rows(self, a: int, b: int) -> np.ndarray:
        """Rows a .. b-1 as stored (to move the run elsewhere)."""
        return np.column_stack([ds[a:b] for ds in self.ds])

    def close_stream(self) -> None:
        """End the SWMR phase (the rows stay; ``finish`` builds the final file)."""
        if self.f is not None:
            f, self.f = self.f, None
            f.close()

    def moved(self, new_dir: Path) -> None:
        """The run folder was renamed (``publish``); the open file and lock go with it."""
        self.dir = Path(new_dir)
        self.path = self.dir / FILENAME
        _fsync(self.dir.parent)  # the new name, durably

    def finish(self, attrs: dict, metrics: dict[str, tuple[float, str]], last_word=None,
               dest_dir: Path | None = None) -> Path:
        """Write the final file: rows, attrs, metrics, status last; rename it into place (into
        ``dest_dir`` instead, a fresh run folder elsewhere, when this one cannot take it).
        ``last_word()`` -> (status, reason), asked just before the status is written."""
        self.close_stream()
        out_dir = Path(dest_dir) if dest_dir is not None else self.dir
        part = out_dir / (FILENAME + ".partial")
        size = self._size()
        check_room(out_dir, 0, size + 4096 * (len(self.specs) + len(metrics) + 8))
        with h5py.File(self.path, "r") as src, h5py.File(part, "w") as dst:
            _set_attrs(dst, {**attrs, "ticks": attrs.get("ticks", self.rows)})
            g = dst.create_group("signals")
            for name, _, _ in self.specs:
                _copy_chunks(src["signals"][name], g, name, self.rows)
            _describe_signals(g, self.specs)
            _write_tail(dst, attrs, metrics, None)
            src.copy(src["plant_params"], dst, "plant_params")
            status, reason = last_word() if last_word is not None else (attrs["status"], attrs.get("reason", ""))
            dst.attrs["reason"] = reason
            # status is written last: a file that says complete has everything above
            dst.attrs["status"] = status
        _fsync(part)
        final = out_dir / FILENAME
        os.replace(part, final)
        _fsync(out_dir)
        self.release()
        return final

    def release(self) -> None:
        """Let go of the lock (what is left reads as whatever its status says, or crashed)."""
        _release_lock(self.dir, self._lock, remove=True)
        self._lock = None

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


@dataclass
class RunInfo:
    run_id: str
    path: Path
    attrs: dict
    metrics: dict[str, tuple[float, str]]


def open_read(path: Path) -> h5py.File:
    """Open a run file for reading, also while it is written (SWMR) or after its writer
    crashed (a crashed SWMR file opens only with ``swmr=True``)."""
    try:
        return h5py.File(path, "r")
    except OSError:
        return h5py.File(path, "r", swmr=True)


def _attrs(f, path: Path) -> dict:
    attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    if "status" in attrs:
        attrs["status"] = liveness(path, str(attrs["status"]))
        if attrs["status"] in (RUNNING, CRASHED):
            attrs["ticks"] = min((ds.shape[0] for ds in f["signals"].values()), default=0)
    return attrs


def _read_info(path: Path) -> RunInfo:
    with open_read(path) as f:
        attrs = _attrs(f, path)
        metrics = {k: (float(ds[()]), str(ds.attrs.get("units", ""))) for k, ds in f["metrics"].items()}
    return RunInfo(attrs.get("run_id", path.parent.name), path, attrs, metrics)


def find(root: Path, run_id: str) -> Path:
    """Path of a run's file; accepts a unique prefix of the id, or a path to the run or its file."""
    p = Path(run_id)
    if p.suffix == ".h5" and p.is_file():
        return p
    if p.is_dir() and (p / FILENAME).is_file():
        return p / FILENAME
    if not run_id or "/" in run_id or "\\" in run_id or run_id in (".", ".."):
        raise StoreError(f"run id {run_id!r}: not a run id (see 'hydroservo list')")
    exact = root / run_id / FILENAME
    if exact.is_file():
        return exact
    matches = sorted(d for d in root.iterdir() if d.name.startswith(run_id) and (d / FILENAME).is_file()) \
        if root.is_dir() else []
    if len(matches) == 1:
        return matches[0] / FILENAME
    if len(matches) > 1:
        names = ", ".join(m.name for m in matches[:3])
        raise StoreError(f"run id {run_id!r} is ambiguous in {root}/ ({names}{', ...' if len(matches) > 3 else ''})")
    raise StoreError(f"run id {run_id!r}: no such run in {root}/ (see 'hydroservo list')")


def info(root: Path, run_id: str) -> RunInfo:
    path = find(root, run_id)
    try:
        return _read_info(path)
    except (OSError, KeyError) as exc:
        raise StoreError(f"{path}: not a readable hydroservo run ({exc})") from None


def list_runs(root: Path) -> list[RunInfo]:
    """Every readable run under root, newest first."""
    if not root.is_dir():
        return []
    out = []
    for d in sorted(root.iterdir(), reverse=True):
        if d.name.startswith("."):  # a run being set up (``stage``) is not a run yet
            continue
        f = d / FILENAME
        if f.is_file():
            try:
                out.append(_read_info(f))
            except (OSError, KeyError):
                continue
    return out


def load_signals(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str], dict]:
    """(signals, units, root attrs) of a stored run."""
    with open_read(path) as f:
        # a run being written (or crashed) may have one block appended to some signals only
        n = min((ds.shape[0] for ds in f["signals"].values()), default=0)
        sig = {k: ds[:n] for k, ds in f["signals"].items()}
        units = {k: str(ds.attrs.get("units", "")) for k, ds in f["signals"].items()}
        attrs = _attrs(f, path)
    return sig, units, attrs


def load_plant_params(path: Path) -> dict[str, tuple[float, str, str]]:
    """{name: (value, units, source)} of the plant parameters a stored run used."""
    with open_read(path) as f:
        return {k: (float(ds[()]), str(ds.attrs["units"]), str(ds.attrs["source"]))
                for k, ds in f["plant_params"].items()}


def utc_now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")
