"""The compiled kernels' side of start-up: a one-line notice while numba compiles.

numba compiles a kernel only when its on-disk cache misses (first run after install, or after
an edit that invalidates it); a cache hit loads machine code in milliseconds.  A compile of
every kernel takes 6-13 s on a 2-core machine, so a terminal user is told why the first run
is slow.  numba announces each compile through its event API (``numba:compile``, fired only
on a cache miss), so the notice appears exactly when something compiles, and only once.
"""

from __future__ import annotations

from typing import Callable

NOTICE = ("compiling the numerical kernels (first run after install or after a source edit; "
          "about 10 s, cached afterwards) ...")


def compile_notice(say: Callable[[str], None]) -> Callable[[], None]:
    """Call ``say(NOTICE)`` once, when numba next starts compiling; returns a function that
    removes the listener again."""
    from numba.core import event

    class _Once(event.Listener):
        shown = False

        def on_start(self, ev):
            if not self.shown:
                self.shown = True
                say(NOTICE)

        def on_end(self, ev):
            pass

    listener = _Once()
    event.register("numba:compile", listener)
    return lambda: event.unregister("numba:compile", listener)
