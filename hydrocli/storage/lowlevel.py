"""The HDF5 objects of a run file, written cheaply: h5py's low-level API behind plain h5py.

h5py's high-level ``attrs[k] = v`` and ``create_dataset`` cost 50-90 us each here (type
guessing, a temporary name, existence checks), the low-level calls (``h5a``, ``h5d``,
``h5p``, ``h5s``, ``h5ds``, direct chunk I/O) 10-15 us, and a run file has ~300 such objects
(measured: benchmarks/bench_store.py).  Every low-level call of the store is in this
module but the two of the file image (``get_file_image``, ``get_offset``:
hydrocli.storage.image, which has its own fallback).

Each function has two paths that make the same objects: the low-level one (``FAST``, when
this h5py has every call it uses) and one through h5py's public high-level API.  The objects
are the ones the high-level API makes: a str is a scalar variable-length UTF-8 string, an int
an int64, a float a float64 (anything else goes through h5py's own conversion); datasets are
float64 without time stamps, chunked ones shuffle + gzip when compressed.
tests/test_store_paths.py checks that both paths give equal files.

Objects are passed around as low-level ids (``h5py.h5g.GroupID``, ``h5py.h5d.DatasetID``,
``h5py.h5f.FileID``: what ``obj.id`` is), which both paths take.
"""

from __future__ import annotations

import h5py
import numpy as np
from h5py.h5d import DatasetID

#: chunk length of every chunked signal [samples] (32 KiB of float64, ECOSYSTEM.md: 4096-16384)
CHUNK = 4096
#: gzip level of compressed signals (1-4 with shuffle, ECOSYSTEM.md; 1 keeps the writer cheap)
GZIP_LEVEL = 1


def _has_low_level() -> bool:
    """True if this h5py offers every low-level call the fast path makes."""
    need = ((h5py.h5a, ("create", "exists", "delete")), (h5py.h5d, ("create", "open", "ALLOC_TIME_EARLY",
                                                                      "FILL_TIME_NEVER")),
            (h5py.h5p, ("create", "DATASET_CREATE")), (h5py.h5s, ("create", "create_simple", "SCALAR", "UNLIMITED")),
            (h5py.h5ds, ("set_scale", "attach_scale")), (h5py.h5t, ("py_create", "IEEE_F64LE", "STD_I64LE")),
            (h5py.h5o, ("copy",)),
            (h5py.h5d.DatasetID, ("read_direct_chunk", "write_direct_chunk", "set_extent", "get_offset",
                                  "get_storage_size")))
    return all(hasattr(mod, name) for mod, names in need for name in names)


#: the low-level path is taken (tests switch it off to compare both paths)
FAST = _has_low_level()

_STR = h5py.string_dtype()
if FAST:
    _SCALAR = h5py.h5s.create(h5py.h5s.SCALAR)
    _VSTR = h5py.h5t.py_create(_STR, logical=True)


def _object(oid):
    """The high-level object of a low-level id."""
    return h5py.Dataset(oid) if isinstance(oid, DatasetID) else h5py.Group(oid)


def _plain_value(v):
    """What the fast path stores for ``v``, as a value h5py's high-level API stores the same way."""
    if isinstance(v, str):
        return np.array(v, dtype=_STR)
    if isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)):
        return np.array(v, dtype=np.int64)
    if isinstance(v, (float, np.floating)):
        return np.array(v, dtype=np.float64)
    return v


# ================================================================ attributes


def put_attrs(oid, attrs: dict, replace: bool = False) -> None:
    """Create each attribute of ``attrs`` on the object ``oid``; ``replace``: one that is there
    already is replaced."""
    if not FAST:
        am = _object(oid).attrs
        for k, v in attrs.items():
            if replace and k in am:
                del am[k]
            am.create(k, _plain_value(v))
        return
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


def delete_attrs(oid, names) -> None:
    """Remove the attributes ``names`` (each there) from the object ``oid``."""
    if not FAST:
        am = _object(oid).attrs
        for k in names:
            del am[k]
        return
    for k in names:
        h5py.h5a.delete(oid, k.encode())


#: root attribute values that are compared with the ones a file holds (others are always written)
_PLAIN = (str, int, bool)


def put_changed(oid, attrs: dict, have: dict) -> None:
    """Make the attributes of ``oid`` (which holds ``have``) equal to ``attrs``: an equal
    str/int/bool is left, any other is written again (a float always: -0.0 == 0.0), one that
    ``attrs`` does not have is removed."""
    todo, gone = {}, []
    for k, v in attrs.items():
        if k in have:
            old = have[k]
            if type(old) is type(v) and type(v) in _PLAIN and old == v:
                continue
            gone.append(k)
        todo[k] = v
    gone += [k for k in have if k not in attrs]
    delete_attrs(oid, gone)
    put_attrs(oid, todo)


# ================================================================ datasets


def new_dataset(gid, name: str, shape, data=None, resizable: bool = False, compress: bool = False,
                early: bool = False):
    """A float64 dataset in the group ``gid``: contiguous when it is written whole from
    ``data``; chunked (CHUNK samples) and resizable when ``resizable`` (the streamed file),
    shuffle + gzip when ``compress``.  ``early``: its (contiguous) space is allocated at once
    and never filled, so a file image knows where its values go (hydrocli.storage.image; the
    plain path, which the image never takes, ignores it).  Returns its low-level id."""
    shape = (shape,) if isinstance(shape, (int, np.integer)) else tuple(shape)
    if not FAST:
        kw = {"maxshape": (None,) * len(shape), "chunks": (CHUNK,)} if resizable else {}
        if resizable and compress:
            kw.update(compression="gzip", compression_opts=GZIP_LEVEL, shuffle=True)
        ds = _object(gid).create_dataset(name, shape=shape, dtype="<f8", track_times=False, **kw)
        if data is not None and np.size(data):
            ds[()] = np.asarray(data, dtype=np.float64).reshape(shape)
        return ds.id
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


def open_dataset(gid, name: str):
    """The low-level id of the dataset ``name`` of the group ``gid``."""
    if not FAST:
        return _object(gid)[name].id
    return h5py.h5d.open(gid, name.encode())


def write_whole(did, data) -> None:
    """Write a dataset's every value from ``data`` (float64, its shape)."""
    data = np.ascontiguousarray(data, dtype=np.float64)
    if not FAST:
        h5py.Dataset(did)[()] = data
        return
    did.write(h5py.h5s.ALL, h5py.h5s.ALL, data)


def append_columns(ids: list, cols: np.ndarray, a: int, n1: int) -> None:
    """Grow each 1-D dataset of ``ids`` to ``n1`` values and write ``cols[i]`` at ``a:n1``."""
    m = n1 - a
    if not FAST:
        for i, did in enumerate(ids):
            ds = h5py.Dataset(did)
            ds.resize((n1,))
            ds[a:n1] = cols[i]
        return
    mspace = h5py.h5s.create_simple((m,))
    for i, did in enumerate(ids):
        did.set_extent((n1,))
        fspace = did.get_space()
        fspace.select_hyperslab((a,), (m,))
        did.write(mspace, fspace, cols[i])


def read_span(gid, names, a: int, m: int) -> dict[str, np.ndarray]:
    """Values a .. a+m-1 of each 1-D dataset ``names`` of the group ``gid`` (float64)."""
    out: dict[str, np.ndarray] = {}
    if not FAST:
        g = _object(gid)
        return {name: np.asarray(g[name][a:a + m], dtype=np.float64) for name in names}
    mspace = h5py.h5s.create_simple((m,)) if m else None
    for name in names:
        did = h5py.h5d.open(gid, name.encode())
        buf = np.empty(m, dtype=np.float64)
        if m:
            fspace = did.get_space()
            fspace.select_hyperslab((a,), (m,))
            did.read(mspace, fspace, buf)
        out[name] = buf
    return out


def copy_chunks(src, gid, name: str, rows: int) -> None:
    """Copy the first ``rows`` of the streamed dataset ``src`` (an h5py Dataset) into a
    fixed-size one in ``gid``, chunk for chunk as stored (no recompression; the plain path
    writes the values, compressed alike).  The copy is in the file's default (earliest)
    format, with a version-1 B-tree chunk index that HDF5 1.8 readers (older MATLAB) open;
    the SWMR dataset's extensible-array index needs HDF5 >= 1.10."""
    if rows == 0:
        new_dataset(gid, name, 0)
        return
    # (resizable, so a run shorter than one chunk keeps the chunk shape; in this format that
    # is still a version-1 B-tree)
    did = new_dataset(gid, name, rows, resizable=True, compress=src.compression == "gzip")
    if not FAST:
        h5py.Dataset(did)[()] = src[:rows]
        return
    for k0 in range(0, rows, CHUNK):
        mask, chunk = src.id.read_direct_chunk((k0,))
        did.write_direct_chunk((k0,), chunk, mask)


def copy_object(src_fid, name: str, dst_fid) -> None:
    """Copy the object ``name`` of one file into another (H5Ocopy: in C, 5x faster than
    writing its objects again)."""
    if not FAST:
        _object(src_fid).copy(name, _object(dst_fid))
        return
    h5py.h5o.copy(src_fid, name.encode(), dst_fid, name.encode())


def set_time_scale(gid, names, scale: str = "t") -> None:
    """Make ``scale`` the dimension scale (named so) of every other dataset ``names`` of ``gid``."""
    if not FAST:
        g = _object(gid)
        t = g[scale]
        t.make_scale(scale)
        for name in names:
            if name != scale:
                g[name].dims[0].attach_scale(t)
        return
    tid = h5py.h5d.open(gid, scale.encode())
    h5py.h5ds.set_scale(tid, scale.encode())
    for name in names:
        if name != scale:
            h5py.h5ds.attach_scale(h5py.h5d.open(gid, name.encode()), tid, 0)
