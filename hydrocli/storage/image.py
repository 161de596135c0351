"""Making a run file from a cached file image (a skeleton), with plain h5py as the fallback.

The objects every run of a kind has (signals with units, descriptions, origin and ``t`` as
their dimension scale; plant parameters and metrics named) cost a few milliseconds to make
through HDF5 (~250 objects) and a few microseconds to copy: so they are made once per
process in memory (the core driver, ``get_file_image``) and each run's file starts as a copy
of that image.  For the final file the image goes further: its datasets are allocated early
and never filled, so their offsets in the image are known; the cached image keeps only the
bytes between them (``gaps``), and a run's file is written in one pass as gaps and the run's
values as raw little-endian float64, the bytes HDF5 would write (``final_file``).

Both are HDF5 internals h5py exposes but does not promise to keep; when they are missing
(``FAST`` false), or switched off, each function builds the file through h5py instead: the
same objects, attributes and values (tests/test_store_paths.py compares both).

A skeleton is keyed by what makes a kind of run (its signals, parameters and metrics named,
its length); ``build(f, early)`` makes the objects in ``f``, allocating the datasets whose
values are spliced early when ``early``.
"""

from __future__ import annotations

import itertools
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import h5py
import numpy as np

from hydrocli.storage import lowlevel

#: the file image and the splice are used (needs the low-level path and the core driver's image)
FAST = lowlevel.FAST and hasattr(h5py.h5f.FileID, "get_file_image")

#: signal data up to this size [bytes] is allocated in a final skeleton and spliced in; past it
#: (a run near the metrics window) the skeleton would hold that much in zeros, twice, so the
#: signals are left for the caller to write through HDF5 (``final_file``'s pending values)
SPLICE_MAX = 32 * 1024 * 1024


@dataclass
class _Skeleton:
    image: bytes                 # the whole image (a stream skeleton), or b"" (a final one: see gaps)
    values: dict                 # what the skeleton's build was given to hold (name -> float)
    extra: dict                  # what build returned
    gaps: list = field(default_factory=list)   # a final skeleton's bytes between its data regions
    keys: list = field(default_factory=list)   # the dataset paths of those regions, in file order
    sizes: list = field(default_factory=list)  # their sizes [bytes]


#: skeletons made in this process, oldest first
_SKELETONS: dict[tuple, _Skeleton] = {}
_SKELETONS_MAX = 16
_SEQ = itertools.count()


def _skeleton(key: tuple, build: Callable, libver: str | None, values: dict, spliced) -> _Skeleton:
    """The skeleton ``key``, made by ``build(f, True)`` in memory on first use; ``spliced``:
    the dataset paths whose values a final file splices in (None for a stream skeleton)."""
    sk = _SKELETONS.get(key)
    if sk is not None:
        return sk
    kw = {"libver": libver} if libver else {}
    # (a name of its own: HDF5 keeps in-memory files by name, process-wide, so two threads
    # building skeletons at once (Dask's threaded workers) must not share one)
    name = f"skeleton-{os.getpid()}-{threading.get_ident()}-{next(_SEQ)}"
    with h5py.File(name, "w", driver="core", backing_store=False, **kw) as f:
        extra = build(f, True) or {}
        regions = []
        for path in spliced or ():
            did = f[path].id
            off = did.get_offset()
            if off is not None and did.get_storage_size():
                regions.append((int(off), int(did.get_storage_size()), path))
        f.flush()
        image = f.id.get_file_image()
    sk = _Skeleton(image, dict(values), extra)
    if spliced is not None:  # (a long run's zeros are not worth keeping in memory)
        regions.sort()
        for (o0, n0, _), (o1, _, _) in zip(regions, regions[1:]):
            if o0 + n0 > o1:
                raise RuntimeError("store: overlapping data regions in a final skeleton")
        pos = 0
        for off, n, path in regions:
            sk.gaps.append(image[pos:off])
            sk.keys.append(path)
            sk.sizes.append(n)
            pos = off + n
        sk.gaps.append(image[pos:])
        sk.image = b""
    if len(_SKELETONS) >= _SKELETONS_MAX:
        del _SKELETONS[next(iter(_SKELETONS))]
    _SKELETONS[key] = sk
    return sk


def stream_file(path: Path, key: tuple, build: Callable, values: dict[str, float]) -> dict:
    """Write into the new empty file ``path`` (the caller's ``folders.staged``: it appears whole
    or not at all) what ``build(f, early)`` makes, in HDF5's latest format (for SWMR).
    ``values`` are the (plant parameter) values the caller's build writes; returns the values
    the new file holds, those of the run that made the skeleton (the caller writes those of
    its run that differ)."""
    if FAST:
        sk = _skeleton(key, build, "latest", values, None)
        with open(path, "wb") as fh:
            fh.write(sk.image)
        return sk.values
    with h5py.File(path, "w", libver="latest") as f:
        build(f, False)
    return dict(values)


def final_file(path: Path, key: tuple, build: Callable, values: dict[str, np.ndarray]) -> tuple[dict, dict]:
    """Write the file ``path`` (HDF5's default format) holding what ``build(f, early)`` makes,
    with ``values`` (dataset path -> float64 array of its shape) in their datasets.  Returns
    (what build returned: for the skeleton's first run, not this one; the values still to be
    written through HDF5, path -> array).  The fast path splices every early-allocated
    dataset's values into the skeleton's image in one pass; the fallback builds the file
    through h5py and leaves every value pending."""
    if not FAST:
        with h5py.File(path, "w") as f:
            extra = build(f, False) or {}
        return extra, dict(values)
    sk = _skeleton(key, build, None, {}, list(values))
    raw = {k: np.ascontiguousarray(values[k], dtype="<f8") for k in sk.keys}
    for k, n in zip(sk.keys, sk.sizes):
        if raw[k].nbytes != n:
            raise ValueError(f"store: {k}: {raw[k].nbytes} bytes for a region of {n}")
    with open(path, "wb") as fh:  # (os.writev of the ~200 regions measured 6-9 ms more system time here)
        for i, k in enumerate(sk.keys):
            fh.write(sk.gaps[i])
            fh.write(raw[k])
        fh.write(sk.gaps[-1])
    spliced = set(sk.keys)
    return sk.extra, {k: v for k, v in values.items() if k not in spliced}
