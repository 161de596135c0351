"""Names, not positions: a vector layout declared once.

``L = layout("SimRow", ("position", "load_pressure", ...))`` is a NamedTuple whose
field ``L.position`` is that name's index (0, 1, ...).  Compiled kernels index
``row[L.position]``: numba folds a module-level NamedTuple of ints into constants,
so this costs nothing per call and the on-disk cache still hits.  ``pack`` builds
a float vector by name and ``pack_flags`` an int64 vector of option flags (read in a
kernel as ``if f[F.adapt]:``); both refuse a missing or unknown name, so the packing
order can never drift from the kernel's indices.  ``unpack`` is the inverse, by name.

A state vector whose parts are blocks of several slots (a filter's history) is laid out
by ``segments``: ``S = segments("ObserverState", (("lpd", 2), ("median", 10)))`` has
``S.lpd = 0, S.lpd_end = 2, S.median = 2, S.median_end = 12``, and a kernel slices
``st[S.lpd:S.lpd_end]``; ``S.size`` is the vector's length.
"""

from __future__ import annotations

from collections import namedtuple
from typing import Iterable, Mapping

import numpy as np


def layout(typename: str, names: Iterable[str]):
    """A NamedTuple instance mapping each name to its index."""
    names = tuple(names)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"{typename}: duplicate names {dup}")
    return namedtuple(typename, names)(*range(len(names)))


def segments(typename: str, blocks: Iterable[tuple[str, int]]):
    """A NamedTuple instance with ``name`` (first slot) and ``name_end`` (one past the last) per
    block of ``blocks`` ((name, slots) in order), and ``size``, the vector's length."""
    fields, values, at = [], [], 0
    for name, n in blocks:
        if int(n) < 1:
            raise ValueError(f"{typename}: block {name!r} needs at least one slot, got {n!r}")
        fields += [name, f"{name}_end"]
        values += [at, at + int(n)]
        at += int(n)
    fields.append("size")
    values.append(at)
    if len(set(fields)) != len(fields):
        dup = sorted({n for n in fields if fields.count(n) > 1})
        raise ValueError(f"{typename}: duplicate names {dup}")
    return namedtuple(typename, fields)(*values)


def _check(lay, values: Mapping[str, object]) -> None:
    fields = lay._fields
    missing = [n for n in fields if n not in values]
    unknown = [n for n in values if n not in fields]
    if missing or unknown:
        raise ValueError(f"{type(lay).__name__}: missing {missing}, unknown {unknown}")


def pack(lay, values: Mapping[str, float]) -> np.ndarray:
    """A float64 vector laid out by ``lay`` from {name: value}; every name exactly once."""
    _check(lay, values)
    out = np.empty(len(lay._fields))
    for n in lay._fields:
        out[getattr(lay, n)] = float(values[n])
    return out


def pack_flags(lay, values: Mapping[str, object]) -> np.ndarray:
    """An int64 vector of option flags laid out by ``lay`` from {name: bool or int}; every name
    exactly once, and only booleans or integers (a float here is a slip, refused)."""
    _check(lay, values)
    out = np.zeros(len(lay._fields), dtype=np.int64)
    for n in lay._fields:
        v = values[n]
        if not isinstance(v, (bool, int, np.bool_, np.integer)):
            raise TypeError(f"{type(lay).__name__}.{n}: a flag is a bool or an int, got {v!r}")
        out[getattr(lay, n)] = int(v)
    return out


def unpack(lay, vec: np.ndarray) -> dict[str, object]:
    """{name: value} of a vector laid out by ``lay`` (the inverse of ``pack``/``pack_flags``)."""
    vec = np.asarray(vec)
    if vec.shape != (len(lay._fields),):
        raise ValueError(f"{type(lay).__name__}: expected a vector of {len(lay._fields)} values, "
                         f"got shape {vec.shape}")
    return {n: vec[getattr(lay, n)].item() for n in lay._fields}
