"""Names, not positions: a vector layout declared once.

``L = layout("SimRow", ("position", "load_pressure", ...))`` is a NamedTuple whose
field ``L.position`` is that name's index (0, 1, ...).  Compiled kernels index
``row[L.position]``: numba folds a module-level NamedTuple of ints into constants,
so this costs nothing per call and the on-disk cache still hits.  ``pack`` builds
a vector by name and refuses a missing or unknown name, so the packing order can
never drift from the kernel's indices.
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


def pack(lay, values: Mapping[str, float]) -> np.ndarray:
    """A float64 vector laid out by ``lay`` from {name: value}; every name exactly once."""
    fields = lay._fields
    missing = [n for n in fields if n not in values]
    unknown = [n for n in values if n not in fields]
    if missing or unknown:
        raise ValueError(f"{type(lay).__name__}: missing {missing}, unknown {unknown}")
    out = np.empty(len(fields))
    for n in fields:
        out[getattr(lay, n)] = float(values[n])
    return out
