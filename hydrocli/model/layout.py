"""Names, not positions: a vector layout declared once.

``L = layout("SimRow", ("position", "load_pressure", ...))`` is a NamedTuple whose
field ``L.position`` is that name's index (0, 1, ...).  Compiled kernels index
``row[L.position]``: numba folds a module-level NamedTuple of ints into constants,
so this costs nothing per call and the on-disk cache still hits.  ``pack`` builds
a vector by name and refuses a missing or unknown name, so the packing order can
never drift from the kernel's indices.

Option flags are not floats in the parameter vector: ``pack_flags`` makes an int64 vector of
their own layout from bools (or ints), and kernels test ``if f[F.name]:``.

``PartSpec`` is what a part declares once: the layouts of its parameters, flags, state and log
columns and its kernels by role; the contract tests (tests/test_parts.py) check every
registered part against it.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping

import numpy as np


def layout(typename: str, names: Iterable[str]):
    """A NamedTuple instance mapping each name to its index."""
    names = tuple(names)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"{typename}: duplicate names {dup}")
    return namedtuple(typename, names)(*range(len(names)))


def _check(lay, values: Mapping) -> None:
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


def pack_flags(lay, values: Mapping[str, bool | int]) -> np.ndarray:
    """An int64 vector of option flags laid out by ``lay`` from {name: bool or int}; every name
    exactly once, and no float (a flag is not a number to compare with 0.5)."""
    _check(lay, values)
    out = np.zeros(len(lay._fields), dtype=np.int64)
    for n in lay._fields:
        v = values[n]
        if not isinstance(v, (bool, int, np.bool_, np.integer)):
            raise TypeError(f"{type(lay).__name__}.{n}: a flag is a bool or an int, got {type(v).__name__}")
        out[getattr(lay, n)] = int(v)
    return out


def unpack(lay, vec) -> dict:
    """{name: value} of a vector laid out by ``lay`` (the inverse of ``pack``/``pack_flags``)."""
    if len(vec) != len(lay._fields):
        raise ValueError(f"{type(lay).__name__}: {len(lay._fields)} names, a vector of {len(vec)}")
    return {n: vec[getattr(lay, n)].item() for n in lay._fields}


@dataclass(frozen=True)
class PartSpec:
    """What a part declares once.

    ``params``, ``flags``, ``state``: the layouts of its float parameter vector, its int64 option
    flags and its state vector (None where it has none); ``log``: (name, unit, description) of
    the columns it logs; ``kernels``: its compiled functions by role, each with the role's fixed
    signature (``signatures``: role -> parameter names), so a caller passes arguments by role,
    never by a position it must agree on elsewhere.
    """

    name: str
    params: object
    flags: object = None
    state: object = None
    log: tuple = ()
    kernels: Mapping[str, Callable] = field(default_factory=dict)
    signatures: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
