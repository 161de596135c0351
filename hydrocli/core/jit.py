"""``njit``: numba's decorator, with numba imported only when a kernel is first needed.

The parts declare their configs, layouts and kernels in one module each, so validating a
config imports every part's kernels.  Importing numba costs about 0.15 s of CPU, which
``hydroservo validate``, ``show``, and above all a sweep's parent (it validates every point
and never runs one: its workers, forked from the fork server, do) would pay for nothing.

``@njit(**options)`` on a module-level function gives ``numba.njit(**options)(fn)`` when numba
is imported already, else a ``Deferred`` that stands for it.  The first use of any deferred
kernel (a call, an attribute such as ``py_func``, or ``ready()``) imports numba and makes every
deferred kernel its dispatcher at once, in the order they were declared, and puts each
dispatcher where its Deferred was: its module's namespace, the namespaces of hydrocli's
modules that imported it by name, and their classes' attributes.  A kernel that calls
another finds a dispatcher among its globals, as numba's typing needs; a kernel is compiled
or loaded from the cache at its first call, as with numba's own decorator.  Code that
composes kernels by name (``hydrocli.core.kernels.variant``, ``tick_runner``) calls ``ready()``
first.  A kernel kept anywhere else before then (in a dict, a closure) stays its Deferred
there: calling it still works, but a kernel that calls it must find it among a module's
globals, as numba requires anyway.

Imports only the standard library.
"""

from __future__ import annotations

import sys
import threading
import types

#: the kernels declared while numba was not imported, in declaration order, until ``ready()``
_PENDING: list[Deferred] = []
_LOCK = threading.RLock()
#: what ``when_imported`` was given while numba was not imported, called by ``ready()``
_THEN: list = []


class Deferred:
    """A kernel declared before numba was imported: ``numba.njit(**options)(fn)`` once ``ready()``
    has run (its ``dispatcher``); calling it, or reading any attribute numba's dispatcher has,
    runs ``ready()`` first."""

    def __init__(self, fn: types.FunctionType, options: dict):
        self.fn, self.options, self.dispatcher = fn, options, None
        self.__name__, self.__qualname__ = fn.__name__, fn.__qualname__
        self.__module__, self.__doc__, self.__wrapped__ = fn.__module__, fn.__doc__, fn

    def __call__(self, *args, **kwargs):
        return (self.dispatcher or _made(self))(*args, **kwargs)

    def __getattr__(self, name: str):  # (only for what this object lacks: py_func, signatures, ...)
        return getattr(self.dispatcher or _made(self), name)

    def __repr__(self) -> str:
        return f"<deferred kernel {self.__module__}.{self.__qualname__}>"


def _numba_ready():
    """numba's module once it is imported (not while it is being imported), else None."""
    numba = sys.modules.get("numba")
    return numba if numba is not None and hasattr(numba, "njit") else None


def njit(*args, **options):
    """``numba.njit``'s decorator form (``@njit``, ``@njit(cache=True, ...)``), deferred while numba
    is not imported (module docstring)."""

    def declare(fn):
        numba = _numba_ready()
        if numba is not None and not _PENDING:
            return numba.njit(**options)(fn)
        with _LOCK:
            d = Deferred(fn, options)
            _PENDING.append(d)
        return d

    if args and callable(args[0]) and len(args) == 1 and not options:
        return declare(args[0])
    if args:
        raise TypeError("njit: only keyword options (an eager signature is not supported)")
    return declare


def _made(d: Deferred):
    ready()
    return d.dispatcher


def ready() -> None:
    """Import numba and make every deferred kernel its dispatcher, in place (module docstring)."""
    if not _PENDING:
        return
    with _LOCK:
        if not _PENDING:
            return
        from numba import njit as numba_njit

        for then in _THEN:  # (before any kernel exists: a listener for numba's compile events)
            then()
        _THEN.clear()
        for d in _PENDING:
            d.dispatcher = numba_njit(**d.options)(d.fn)
        made = list(_PENDING)
        _PENDING.clear()
        for d in made:
            mod = sys.modules.get(d.fn.__module__)
            if mod is not None and getattr(mod, d.fn.__name__, None) is d:
                setattr(mod, d.fn.__name__, d.dispatcher)
        _replace_everywhere()


def _replace_everywhere() -> None:
    """Every Deferred that hydrocli's modules (and their classes) hold by a name of theirs, made
    its dispatcher."""
    for name, mod in list(sys.modules.items()):
        if mod is None or not (name == "hydrocli" or name.startswith("hydrocli.")):
            continue
        space = getattr(mod, "__dict__", None)
        if not isinstance(space, dict):
            continue
        for key, value in list(space.items()):
            if type(value) is Deferred and value.dispatcher is not None:
                space[key] = value.dispatcher
            elif isinstance(value, type) and value.__module__ == name:
                for attr, v in list(vars(value).items()):
                    if type(v) is Deferred and v.dispatcher is not None:
                        setattr(value, attr, v.dispatcher)


def when_imported(then) -> None:
    """Call ``then()`` once numba is imported: now if it is, else when the first kernel is
    needed (``ready()``, before it makes any dispatcher)."""
    with _LOCK:
        if _numba_ready() is not None or not _PENDING:
            then()
        else:
            _THEN.append(then)


def pending() -> int:
    """How many kernels wait for ``ready()`` (0 once numba is set up, or before any is declared)."""
    return len(_PENDING)


__all__ = ["njit", "ready", "when_imported", "pending", "Deferred"]
