"""Closing the file of a crashed run, so any HDF5 reader opens it and it says ``crashed``.

A writer killed in SWMR mode (SIGKILL, a power cut, an out-of-memory kill) leaves its
``run.h5`` marked open for writing (the superblock's file-consistency flags stay set:
``folders.left_open``).  hydroservo reads such a file with ``swmr=True``; plain h5py, xarray
and MATLAB refuse it ("file is already open for write ... h5clear").  A writer killed just
after it renamed its new file into place, or while it wrote its final file, leaves a closed
``run.h5`` that still says ``running``, with the start sidecar beside it (``folders.closable``
tells both kinds).  ``close_crashed`` rewrites either through HDF5's public API only: the file
is opened for reading (SWMR if need be), its contents are copied into a new file in HDF5's
default (1.8-readable) format beside it, and that file is renamed over ``run.h5`` (fsynced
first, the folder after: ``folders.staged``), as the writer's final file is; the start
sidecar, an unfinished final file (``run.h5.partial``) and the writer's temporary files go.
What the new file holds:

- every row stored before the crash, in every signal (a row is in every signal: a block
  flushed to some signals only is left out, as readers leave it out), chunk for chunk as
  stored (no recompression), so the values are bit-identical;
- every root, group and dataset attribute as stored, ``t`` the dimension scale of the other
  signals again, every other object (plant parameters, metrics, tables) copied whole;
- ``status = crashed``, ``reason`` saying that the writer died and when the file was
  closed, ``ticks`` the rows kept, and ``signals_sha256`` over the signals as readers
  recompute it (``readers.signals_checksum``); ``status`` written last.

A writer killed before its ``run.h5`` was in place leaves only the start sidecar (and perhaps
a temporary file), which ``list`` and ``show`` read: there is no run file to open.

It runs only for a run whose writer is dead and never beside a live one: it takes the run's
lock (``folders.take_lock``, non-blocking), which a live writer holds for as long as it
lives, and a second ``list`` that repairs at the same moment holds while it works; it then
reads the file again and does nothing unless it still says ``running``.  So it is
idempotent, and a file it leaves half-written is only its temporary file
(``.run.h5.<pid>.<hex>.tmp``), never ``run.h5``.
"""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

import h5py

from hydrocli.storage.folders import REPAIR, closable, release_lock, staged, take_lock, temporaries
from hydrocli.storage.lowlevel import copy_chunks, copy_object, put_attrs, set_time_scale
from hydrocli.storage.names import CRASHED, FILENAME, PARTIAL, RUNNING, START, utc_now_iso
from hydrocli.storage.readers import open_read, signals_checksum

#: attributes of a dimension scale and of the datasets it is attached to: HDF5's dimension
#: scale API writes them (``set_time_scale``), with references that point into their file
_SCALE_ATTRS = frozenset({"CLASS", "NAME", "REFERENCE_LIST", "DIMENSION_LIST"})


def close_crashed(run_dir: Path) -> bool:
    """Rewrite the crashed run file of ``run_dir`` as a closed file that says ``crashed`` (see
    the module docstring).  True if it did; False if there was nothing to do (no file, not
    ``closable``, no longer ``running``), if its writer (or another repair) holds the lock, or
    if the file cannot be read.  OSError if the new file cannot be written (``run.h5`` is left
    as it was)."""
    run_dir = Path(run_dir)
    path = run_dir / FILENAME
    if not closable(path):
        return False
    try:
        lock = take_lock(run_dir, socket.gethostname(), REPAIR)
    except OSError as exc:
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return False  # a live writer, or another repair at work
        raise
    try:
        if not closable(path):  # (repaired meanwhile by the one that held the lock)
            return False
        try:
            src = open_read(path)
        except OSError:
            return False
        with src:
            if _text(src.attrs.get("status")) != RUNNING:
                return False
            with staged(path, durable=True) as tmp:  # (renamed over the file src still reads: POSIX)
                _copy(src, tmp)
        for left in (run_dir / START, run_dir / PARTIAL, *temporaries(run_dir, FILENAME)):
            _unlink(left)  # (the file says it all now, as a final file does)
        return True
    finally:
        release_lock(run_dir, lock, remove=True)


def _copy(src: h5py.File, tmp: Path) -> None:
    """Write what ``src`` holds into a new file ``tmp``, closed, with status ``crashed``."""
    g_src = src["signals"] if isinstance(src.get("signals"), h5py.Group) else None
    names = list(g_src.keys()) if g_src is not None else []
    rows = min((g_src[n].shape[0] for n in names), default=0)
    with h5py.File(tmp, "w", track_order=False) as dst:
        root = {k: src.attrs[k] for k in src.attrs if k not in ("status", "reason", "signals_sha256")}
        for k, v in root.items():
            _put(dst, src, k, v)
        for name in src:
            if name != "signals":
                copy_object(src.id, name, dst.id)
        if g_src is not None:
            g = dst.create_group("signals")
            for k in g_src.attrs:
                _put(g, g_src, k, g_src.attrs[k])
            for name in names:
                ds = g_src[name]
                try:
                    copy_chunks(ds, g.id, name, rows)
                except (OSError, ValueError, KeyError):  # a chunk HDF5 will not hand out raw: its values
                    if name in g:
                        del g[name]
                    g.create_dataset(name, data=ds[:rows], chunks=ds.chunks if rows else None,
                                     compression=ds.compression, compression_opts=ds.compression_opts,
                                     shuffle=ds.shuffle, track_times=False)
                for k in ds.attrs:
                    if k not in _SCALE_ATTRS:
                        _put(g[name], ds, k, ds.attrs[k])
            if "t" in names and _text(g_src["t"].attrs.get("CLASS")) == "DIMENSION_SCALE":
                set_time_scale(g.id, names, "t")
            checksum = signals_checksum(g)
        else:
            checksum = signals_checksum({})
        writer = f"pid {_text(src.attrs.get('writer_pid', '?'))} on {_text(src.attrs.get('writer_host', '?'))}"
        put_attrs(dst.id, {"ticks": int(rows), "signals_sha256": checksum,
                           "reason": f"the writer ({writer}) died before it closed the file; hydroservo closed "
                                     f"it at {utc_now_iso()}, keeping the {rows} rows stored before"},
                  replace=True)
        put_attrs(dst.id, {"status": CRASHED}, replace=True)  # status last, as the writer writes it


def _put(dst, src, name: str, value) -> None:
    """The attribute ``name`` of ``src`` (its value ``value``) on ``dst``, of the same type."""
    dst.attrs.create(name, value, dtype=src.attrs.get_id(name).dtype)


def _text(v) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    return "" if v is None else str(v)


def _unlink(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass
