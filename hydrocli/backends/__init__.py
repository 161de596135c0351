"""Backends: what the engine's loop talks to (config ``backend.type``).

The protocol is small, and the loop (hydrocli.run.engine) never asks which backend
it has:

    signals: tuple[(name, unit, description), ...]   what the backend logs per tick
    begin(n)   -> log array (n, len(signals))           allocate the log block, once; tick k is
                                                         logged in row k mod n (the engine drains
                                                         a block before it wraps)
    sample(k)  -> y = [x1 m, PL Pa, xv m, v_true m/s]  sensors at t_k (v_true NaN on a rig);
                                                         also fills row k of the log
    apply(u)                                             the command held over [t_k, t_k+1)
    advance()  -> None | str                             reach t_k+1; a string is a fault
    stop()                                               safe stop (always called, first, on
                                                         every way out of the loop)

Any method may raise ``BackendFault`` with a one-line reason.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class BackendFault(RuntimeError):
    """Raised by a backend (any method) when the experiment cannot go on: a safety limit
    crossed, the device gone, an overrun under the ``stop`` policy.  The engine ends the
    run as ``failed`` with this one-line message, keeping every row logged so far."""


class Backend(Protocol):
    signals: tuple[tuple[str, str, str], ...]

    def sample(self, k: int) -> np.ndarray: ...

    def begin(self, n_ticks: int) -> np.ndarray: ...

    def apply(self, u: float) -> None: ...

    def advance(self) -> str | None: ...

    def stop(self) -> None: ...
