"""The backends a config can name (``backend.type``): each one's factory and its traits.

A backend module registers itself, at import, with ``register(name, factory, traits)``;
the run pipeline (hydrocli.run) asks ``make`` for the backend of a config and ``traits``
for how to run and store it, and never which backend it has.  The built-in backends'
modules are listed in ``BUILTIN`` and imported on the first question about their name
(so importing this module imports no backend, no numpy, no numba).  A backend from
elsewhere (a plug-in, a test) registers itself the same way before the run is built.

``factory(cfg, P)`` builds the backend of an experiment config ``cfg`` (hydrocli.config)
on the plant parameters ``P`` (hydrocli.model.params.PlantParams), opening nothing: a
device opens in the backend's ``begin``, so ``hydroservo validate`` never touches a rig.
It may raise ``ValueError`` for a setting only building can check.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

#: Traits.kind: the plant integrated in model time, or a real (or virtual) rig in wall-clock time
SIMULATED, HARDWARE = "simulated", "hardware"
#: Traits.sink: the loop thread appends each hand-over itself, or a writer thread does
#: (hydrocli.storage.stream.FileSink: keeps h5py off a real-time loop thread)
SINK_INLINE, SINK_THREAD = "inline", "writer thread"

#: backend.type -> the module that registers it (imported on the first question about it)
BUILTIN = {"sim": "hydrocli.backends.sim", "daq": "hydrocli.backends.daq"}


@dataclass(frozen=True)
class Traits:
    """How a backend's runs are run and stored.

    ``kind``: SIMULATED (model time, the plant's true states logged; the run file's root
    attribute ``kind`` is ``sim``) or HARDWARE (wall-clock time, measurements only; ``rig``).
    ``durable``: the streamed run file is fsynced at every hand-over (a rig's rows cannot be
    made again).  ``lazy``: the streamed file is made at the first hand-over before the run's
    end, so a run that fits one hand-over writes only its final file (otherwise it exists,
    status ``running``, from the start).  ``block``: the log block, the ticks per hand-over
    to the sink (the engine also hands over once a second of wall time).  ``sink``:
    SINK_INLINE or SINK_THREAD.
    """

    kind: str
    durable: bool
    lazy: bool
    block: int
    sink: str

    def __post_init__(self):
        if self.kind not in (SIMULATED, HARDWARE):
            raise ValueError(f"Traits.kind: {self.kind!r} (allowed: {SIMULATED}, {HARDWARE})")
        if self.sink not in (SINK_INLINE, SINK_THREAD):
            raise ValueError(f"Traits.sink: {self.sink!r} (allowed: {SINK_INLINE}, {SINK_THREAD})")
        if int(self.block) < 1:
            raise ValueError(f"Traits.block: {self.block!r} (a number of ticks >= 1)")

    @property
    def run_kind(self) -> str:
        """The run file's root attribute ``kind``: ``sim`` or ``rig``."""
        return "sim" if self.kind == SIMULATED else "rig"


@dataclass(frozen=True)
class Entry:
    name: str
    factory: Callable
    traits: Traits


_ENTRIES: dict[str, Entry] = {}


def register(name: str, factory: Callable, traits: Traits) -> Entry:
    """Make ``backend.type: name`` build with ``factory(cfg, P)`` and run with ``traits``.
    A name registered already by another factory is refused (``unregister`` it first)."""
    old = _ENTRIES.get(name)
    if old is not None and old.factory is not factory:
        raise ValueError(f"backend {name!r} is registered already (by {old.factory.__module__})")
    entry = Entry(name, factory, traits)
    _ENTRIES[name] = entry
    return entry


def unregister(name: str) -> None:
    """Forget the backend ``name`` (not a built-in one: its module registers it only once)."""
    if name in BUILTIN:
        raise ValueError(f"backend {name!r} is built in (hydrocli.backends.registry.BUILTIN)")
    _ENTRIES.pop(name, None)


def get(name: str) -> Entry:
    """The entry of ``backend.type: name``; KeyError (naming the registered ones) if none."""
    entry = _ENTRIES.get(name)
    if entry is None and name in BUILTIN:
        importlib.import_module(BUILTIN[name])  # the module registers itself
        entry = _ENTRIES.get(name)
    if entry is None:
        raise KeyError(f"backend {name!r} is not registered (registered: {', '.join(names())})")
    return entry


def traits(name: str) -> Traits:
    """The traits of ``backend.type: name``."""
    return get(name).traits


def names() -> list[str]:
    """The backend types known: the built-in ones and every one registered since."""
    return list(dict.fromkeys([*BUILTIN, *_ENTRIES]))


def make(cfg, P):
    """The backend of an experiment config (``cfg.backend.type``), built on the plant parameters P."""
    return get(cfg.backend.type).factory(cfg, P)


__all__ = ["SIMULATED", "HARDWARE", "SINK_INLINE", "SINK_THREAD", "BUILTIN", "Traits", "Entry", "register",
           "unregister", "get", "traits", "names", "make"]
