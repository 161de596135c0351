"""Where runs live: ``runs/<run_id>/run.h5`` (one HDF5 file per run), their folders and the
runs index.  This module is the store's one face; the rest of the package uses only it.

In the shape of MLflow's ``AbstractStore``, over a runs folder ``root``:

    create   ``stage(root, name)`` -> (run id, hidden folder); ``RunWriter(folder, ...)``
             (the run file, streamed); ``DeferredWriter`` (held in memory, a file only if
             kept); ``publish(folder, run_id)``; ``fallback_root()``
             where a run goes when its folder cannot take it; ``FileSink`` the hand-over
             between the loop and the writer
    log      ``RunWriter.append`` / ``finish``; ``write_run`` (a whole run held in memory);
             ``record`` (put a just-stored run into the index)
    get      ``find`` / ``find_dir`` (a run by id or prefix); ``info`` (attributes and
             metrics, checksum verified); ``load_signals``, ``load_plant_params``,
             ``load_table``; ``open_read`` (h5py, live files too)
    search   ``list_runs(root, limit)`` -> ``RunEntry`` rows, from the index
    delete   ``delete_run(run_dir)``
    tag/note ``read_meta`` / ``update_meta`` (the run folder's ``meta.json``)

The modules behind it, each with one job (none imports this face; none imports another in
a circle):

    names     run ids, statuses, file names, errors               stdlib
    folders   where runs are, stage/publish, the lock, atomic_write stdlib
    index     the runs index and the tags/notes sidecar           stdlib
    lowlevel  HDF5 objects through h5py's low-level API (fallback: high-level h5py)
    image     a run file from a cached file image, the splice (fallback: plain h5py)
    readers   reading a run, its checksum
    entries   index entries read from run files, with a deadline; vouching for a run
    repair    closing the file a crashed writer left open (``close_crashed``)
    writer    the SWMR writer and the final file
    deferred  a run held in memory, stored as a run file only if asked at its end (sweeps)
    stream    the hand-over between the loop and the writer

Start-up: ``hydroservo list``, ``rm``, ``tag`` and ``note`` must not import numpy, h5py or
yaml, and ``show`` of a run the index vouches for needs h5py but neither yaml nor
multiprocessing (tests/test_fast_list.py, benchmarks/bench_startup.py).  So this face
imports ``names``, ``folders`` and ``index`` (standard library only) at its top, and each
other module only when one of its names is asked for (PEP 562 ``__getattr__`` over
``_DEFERRED``, looked up on every use; the loaders below are the store's only deferred
imports).  A ``list`` whose index is fresh never loads them.  (``--help`` loads not even the
face: hydrocli.cli imports it inside the commands.)
"""

from __future__ import annotations

import os
from pathlib import Path

from hydrocli.storage import index
from hydrocli.storage.folders import (atomic_write, closable, delete, fallback_root, find, find_dir, fsync_path,
                                      left_open, liveness, not_a_folder, publish, resolve_root, run_dirs, stage,
                                      writer_alive)
from hydrocli.storage.index import RunEntry, cached_entry, forget, read_meta, update_meta
from hydrocli.storage.names import (CRASHED, FILENAME, INDEX, INDEX_FORMAT, LOCKNAME, META, RUNNING, START,
                                    STATUSES, StoreError, StoreUnwritable, os_reason, utc_now_iso)

# ================================================================ the deferred modules


def _readers():
    from hydrocli.storage import readers  # numpy, h5py

    return readers


def _entries():
    from hydrocli.storage import entries  # numpy, h5py, yaml, multiprocessing

    return entries


def _writer():
    from hydrocli.storage import writer  # numpy, h5py

    return writer


def _lowlevel():
    from hydrocli.storage import lowlevel  # numpy, h5py

    return lowlevel


def _repair():
    from hydrocli.storage import repair  # numpy, h5py

    return repair


def _deferred():
    from hydrocli.storage import deferred  # numpy, h5py

    return deferred


def _stream():
    from hydrocli.storage import stream  # numpy, h5py

    return stream


#: the face's names that live in a module importing numpy and h5py: name -> its module's loader
_DEFERRED = {
    **dict.fromkeys(("RunWriter", "write_run"), _writer),
    **dict.fromkeys(("CHUNK", "GZIP_LEVEL"), _lowlevel),
    **dict.fromkeys(("FileSink", "StorageError"), _stream),
    **dict.fromkeys(("RunInfo", "read_info", "load_signals", "load_plant_params", "load_table", "open_read",
                     "start_attrs", "sidecar_attrs", "live_attrs", "signals_checksum", "read_metadata",
                     "verify_file", "deadline"), _readers),
    "DeferredWriter": _deferred,
    "check_readable": _entries,
    "close_crashed": _repair,
}


def __getattr__(name: str):
    loader = _DEFERRED.get(name)
    if loader is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(loader(), name)  # (looked up each time: a test's patch of the module holds)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_DEFERRED))


# ================================================================ get, search, log, delete


def info(root: Path, run_id: str):
    """Root attributes and metrics of a sound run (``RunInfo``; or of one that has only its
    start sidecar: running or crashed before its first rows were stored), its checksum
    verified; StoreError (one line) otherwise.  A run the index has not vouched for is first
    read with a deadline (``check_readable``); a crashed run whose file its dead writer left
    open or saying ``running`` is closed first (``close_crashed``), as ``list_runs`` does."""
    path = find(root, run_id, started=True)
    vouched = cached_entry(path.parent) or _entries().check_readable(path.parent)
    if liveness(path, vouched.status) == CRASHED and closable(path) and _close(path.parent):
        vouched = _entries().check_readable(path.parent)
    if vouched.status in ("unreadable", "damaged"):
        raise StoreError(f"{path}: {vouched.problem}")
    return _readers().read_sound(path)


def _read_entries(dirs: list[Path]) -> dict[str, RunEntry]:
    return _entries().read_entries(dirs)


def list_runs(root: Path, limit: int | None = None) -> list[RunEntry]:
    """Every run folder under root, newest first, unreadable ones included (as such): from the
    runs index, reading only the run files whose entry is missing or stale (h5py, in forked
    children with a deadline; loaded only then).  With ``limit`` only the newest ``limit``.

    A crashed run whose file its dead writer left open (in SWMR mode) or still saying
    ``running`` (``closable``: 12 bytes read, no h5py) is closed and marked crashed first
    (``close_crashed``: h5py loaded only then), so any HDF5 reader opens it; its entry is then
    read again."""
    out = index.list_runs(root, limit, read=_read_entries)
    dead = [e for e in out if e.status == CRASHED and e.path is not None and closable(e.path)
            and os.access(e.path.parent, os.W_OK)]  # (a folder it cannot write: read with SWMR, as it is)
    if dead and any([_close(e.path.parent) for e in dead]):
        out = index.list_runs(root, limit, read=_read_entries)
    return out


def _close(run_dir: Path) -> bool:
    """``close_crashed`` of one run folder; False (the file left as it is, still read with
    SWMR) if it cannot be done now (a folder that cannot be written, a full disk)."""
    try:
        return _repair().close_crashed(run_dir)
    except OSError:
        return False


def record(run_dir: Path, attrs: dict | None = None, metrics: dict | None = None,
           params: dict | None = None) -> None:
    """Put the entry of a run this process has just stored into its runs folder's index
    (``hydroservo run``, ``rerun``), so the next ``list`` answers from the index without
    opening the file (and without importing h5py).  ``attrs``, ``metrics`` (name -> (value,
    units)) and ``params`` (name -> value) are what the writer has just stored (the root
    attributes with ``signals_sha256``; ``runner.Outcome``): the entry is made from them as
    ``list`` makes it from the file, without reading it back (that costs 20-40 ms); without
    them the file is read.  Never raises: the index is a cache, and ``list`` mends a missing
    entry."""
    try:
        if index.stamp(run_dir) is None:
            return
        entries = _entries()
        if attrs is None or attrs.get("status") not in STATUSES or not attrs.get("signals_sha256"):
            entry = entries.entry(run_dir)
        else:
            entry = entries.entry_of(run_dir.name, attrs, metrics or {}, params or {}, read_meta(run_dir))
        index.put(run_dir, entry)
    except Exception:  # noqa: BLE001 - a cache that could not be updated
        pass


def entry_json(run_id: str, attrs: dict, metrics: dict, params: dict | None = None) -> dict:
    """The runs-index entry (JSON) of a run just stored, from what its writer stored (as
    ``record`` makes it), for a process that records it later (``record_many``)."""
    return _entries().entry_of(run_id, attrs, metrics, params or {}, {"tags": {}, "notes": []}).as_json()


def record_many(root: Path, entries: list[dict]) -> None:
    """Put several runs just stored (``entry_json`` each) into the runs index of ``root`` at
    once (one read and one write of it).  Never raises: the index is a cache."""
    try:
        index.put_many(root, [RunEntry.from_json(e) for e in entries])
    except Exception:  # noqa: BLE001 - a cache that could not be updated
        pass


def delete_run(run_dir: Path) -> None:
    """Remove a run folder and drop its index entry; OSError if the folder cannot be removed
    (what was removed of it stays removed)."""
    try:
        delete(run_dir)
    finally:
        forget(run_dir.parent, [run_dir.name])


__all__ = ["CRASHED", "FILENAME", "INDEX", "INDEX_FORMAT", "LOCKNAME", "META", "RUNNING", "START", "STATUSES",
           "RunEntry", "StoreError", "StoreUnwritable", "atomic_write", "cached_entry", "delete_run",
           "fallback_root", "find", "find_dir", "forget", "fsync_path", "info", "left_open", "list_runs", "liveness",
           "not_a_folder", "os_reason",
           "publish", "read_meta", "record", "resolve_root", "run_dirs", "stage", "update_meta", "utc_now_iso",
           "writer_alive", *_DEFERRED]
