"""Run folders on disk: where runs are, staging and publishing, the writer's lock, and the
one way a file is written whole (``staged``, ``atomic_write``).

Standard library only (``hydroservo list``, ``rm``, ``tag``, ``note`` use it without numpy).

A new run is made in a hidden staging folder (``stage``: ``root/.<run_id>.<pid>.new``) and
renamed to ``root/<run_id>`` once its file exists (``publish``), so a run folder never
appears empty.  While it writes, the writer holds an exclusive ``flock`` on ``run.lock``
(``take_lock``); the kernel drops it when the process dies, however it dies, so a reader
tells a live writer from a dead one (``writer_alive``, ``liveness``).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

from hydrocli.core.files import atomic_write, commit, fsync_path, staged  # noqa: F401 (the store's one atomic write)
from hydrocli.storage.names import (CRASHED, FILENAME, LOCKNAME, MAX_ID, NOT_RUNS, PARTIAL, RUNNING, START,
                                    StoreError, StoreUnwritable, new_run_id, os_reason, short)

try:
    import fcntl
except ImportError:  # Windows: no flock; the lock file's existence is all a reader has
    fcntl = None

# ================================================================ one file, written whole


def temporaries(folder: Path, name: str) -> list[Path]:
    """The temporary files ``staged`` (``atomic_write``) may have left for ``folder/name`` (a process killed
    between its write and its rename)."""
    try:
        return [p for p in Path(folder).iterdir() if p.name.startswith("." + name + ".") and p.name.endswith(".tmp")]
    except OSError:
        return []


# ================================================================ where runs are, which run


def resolve_root(given: Path | str | None = None, cwd: Path | None = None) -> Path:
    """The runs folder: ``given`` (--runs-dir), else $HYDROSERVO_RUNS, else the nearest
    ``runs/`` folder in the working directory or above it (as git finds its repository),
    else ``./runs`` (created by the first run)."""
    if given is not None and str(given) != "":
        return Path(given)
    env = os.environ.get("HYDROSERVO_RUNS")
    if env:
        return Path(env)
    here = Path(cwd or Path.cwd()).absolute()
    for d in (here, *here.parents):
        if (d / "runs").is_dir():
            return d / "runs"
    return here / "runs"


def not_a_folder(root: Path, given: Path | str | None = None) -> str:
    """Why ``root`` (``resolve_root(given)``) cannot be a runs folder, or '' if it can: a path
    that exists and is no directory (a file named by --runs-dir or $HYDROSERVO_RUNS)."""
    if root.exists() and not root.is_dir():
        how = "--runs-dir" if given is not None and str(given) != "" else "$HYDROSERVO_RUNS"
        return f"{how} {root}: not a directory"
    return ""


def fallback_root() -> Path:
    """Where a run goes when its runs folder cannot take it (read-only, full, a file-size limit)."""
    return Path(tempfile.gettempdir()) / "hydroservo-fallback"


def run_dirs(root: Path) -> list[Path]:
    """Run folders of root, newest first (ids sort by creation time)."""
    try:
        return sorted((d for d in root.iterdir() if not d.name.startswith(".") and d.name not in NOT_RUNS
                       and d.is_dir()), reverse=True)
    except OSError:
        return []


#: the run id that means the newest run of a runs folder (ids sort by creation time)
LATEST = "latest"


def find_dir(root: Path, run_id: str) -> Path:
    """The folder of a run: its id, a unique prefix of it, ``latest`` (the newest run in
    ``root``), or a path to the folder or its file."""
    if not run_id or len(run_id) > 4 * MAX_ID or "\0" in run_id:
        raise StoreError(f"run id {short(run_id)}: not a run id (see 'hydroservo list')")
    try:
        p = Path(run_id)
        if p.suffix in (".h5", ".partial") and p.is_file():
            return p.parent
        if p.is_dir() and ((p / FILENAME).is_file() or (p / PARTIAL).exists() or (p / START).is_file()):
            return p
    except OSError:
        pass
    if run_id == LATEST and not (root / LATEST).is_dir():
        # (only folders that hold a run: other tools keep their own folders here too)
        dirs = [d for d in run_dirs(root) if any((d / f).exists() for f in (FILENAME, PARTIAL, START))]
        if not dirs:
            raise StoreError(f"run 'latest': no runs in {root}/ yet (make one: hydroservo run ch2_open_loop_sine)")
        return dirs[0]
    if "/" in run_id or "\\" in run_id or run_id in (".", "..") or run_id.startswith("."):
        raise StoreError(f"run id {short(run_id)}: not a run id (see 'hydroservo list')")
    if len(run_id) > MAX_ID:
        raise StoreError(f"run id {short(run_id)}: longer than any run id ({len(run_id)} characters; "
                         f"allowed: <= {MAX_ID})")
    try:
        if (root / run_id).is_dir():
            return root / run_id
    except OSError as exc:
        raise StoreError(f"run id {short(run_id)}: {exc.strerror}") from None
    matches = [d for d in run_dirs(root) if d.name.startswith(run_id)]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        names = ", ".join(m.name for m in sorted(matches)[:3])
        raise StoreError(f"run id {run_id!r} is ambiguous in {root}/ ({names}{', ...' if len(matches) > 3 else ''})")
    raise StoreError(f"run id {run_id!r}: no such run in {root}/ (see 'hydroservo list')")


def find(root: Path, run_id: str, started: bool = False) -> Path:
    """Path of a run's file (see ``find_dir``); StoreError if the run has none.  With
    ``started``, also the path of a run that has only its start sidecar (``START``: running
    before its first hand-over, or crashed then), which ``info``, ``show`` and ``watch`` read."""
    d = find_dir(root, run_id)
    f = d / FILENAME
    if not f.is_file() and not (started and (d / START).is_file()):
        raise StoreError(f"run {d.name}: no {FILENAME} (the run is still going, or stopped before it was stored)")
    return f


# ================================================================ staging and publishing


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


def delete(run_dir: Path) -> None:
    """Remove a run folder and everything in it; OSError if it cannot be removed."""
    shutil.rmtree(run_dir)


# ================================================================ the writer's lock


#: what the lock file says after the pid and host when a repair (not a writer) holds it
REPAIR = "repair"


def take_lock(run_dir: Path, host: str, role: str = "") -> int:
    """Create ``run.lock`` and hold an exclusive flock on it for as long as the writer lives;
    it says who holds it (pid, ``host``, and ``REPAIR`` when a repair of a dead writer's file
    holds it: readers then still see the run as crashed, ``writer_alive``)."""
    fd = os.open(run_dir / LOCKNAME, os.O_RDWR | os.O_CREAT, 0o644)
    if fcntl is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()} {host}{' ' + role if role else ''}\n".encode())
    return fd


def release_lock(run_dir: Path, fd: int | None, remove: bool) -> None:
    """Let go of the lock ``take_lock`` returned (``remove``: its file too)."""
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
    """True while a live process holds the run's ``run.lock``."""
    lock = run_dir / LOCKNAME
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return False
    try:
        if fcntl is None:
            return True
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:  # held: by the writer, unless a repair of its file holds it
            try:
                return os.read(fd, 256).decode(errors="replace").split()[2:3] != [REPAIR]
            except OSError:
                return True
        except OSError:
            return False
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


#: the signature that opens an HDF5 superblock (HDF5 file format specification, "Superblock")
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def open_flags(path: Path) -> int:
    """The file-consistency flags of the superblock of the HDF5 file at ``path`` (version 2 or
    3: the byte after the signature, version and the sizes of offsets and lengths): 0 for a
    closed file; ``WRITE_ACCESS`` while a writer has it open (and after it died), with
    ``SWMR_WRITE_ACCESS`` in SWMR mode.  Reads 12 bytes at each place a superblock may start
    (0, 512, 1024, ...: after a user block); 0 for anything else (no file, not HDF5, a
    version 0/1 superblock, which keeps no such flags)."""
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            at = 0
            while at + 12 <= size and at <= 1 << 20:
                fh.seek(at)
                head = fh.read(12)
                if head[:8] == _HDF5_SIGNATURE:
                    return head[11] if head[8] in (2, 3) else 0
                at = 512 if at == 0 else 2 * at
    except OSError:
        return 0
    return 0


#: ``open_flags``: the file is open for writing; in SWMR mode (HDF5's H5F_SUPER_* status flags)
WRITE_ACCESS, SWMR_WRITE_ACCESS = 0x01, 0x04


def left_open(path: Path) -> bool:
    """True if the HDF5 file at ``path`` is still marked open for writing (``open_flags``), as
    a writer that died in SWMR mode leaves it: h5py, xarray and MATLAB refuse such a file
    ("file is already open for write")."""
    return open_flags(path) != 0


def closable(path: Path) -> bool:
    """Is the run file at ``path``, whose writer is gone, one ``repair.close_crashed`` closes
    and marks crashed?  One its writer left in SWMR mode, or a closed one (made, or streamed
    and closed for the final file) with the start sidecar still beside it, which the writer
    removes only once its final file is in place.  (Not a file marked open without SWMR: an
    older writer killed while it switched to SWMR left those, which HDF5 opens no way at all.)"""
    flags = open_flags(path)
    if flags:
        return bool(flags & SWMR_WRITE_ACCESS)
    return Path(path).is_file() and (Path(path).parent / START).is_file()


def liveness(path: Path, stored_status: str) -> str:
    """The status a reader reports: ``running`` in a file whose writer is gone reads ``crashed``."""
    if stored_status == RUNNING and not writer_alive(Path(path).parent):
        return CRASHED
    return stored_status
