"""The one-line notice of a first run: the numba kernels compile once into their cache.

hydrocli/__init__.py points NUMBA_CACHE_DIR at a folder keyed by the package's source, so
a fresh install (or an edited source) starts with an empty folder: ``cold()`` is true
exactly then, and the first run spends about 10 s compiling before the loop starts.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: what the notice says the compilation takes (measured: 6-12 s on a 2-core VM)
COMPILE_TIME = "about 10-20 s"


def cold(cache_dir: str | None = None) -> bool:
    """True if the kernels' cache folder holds no compiled kernel yet."""
    d = Path(cache_dir or os.environ.get("NUMBA_CACHE_DIR", ""))
    if not str(d) or not d.is_dir():
        return True
    try:
        return not any(d.rglob("*.nbi"))
    except OSError:
        return False


def notice(stream=None) -> bool:
    """Print the notice on stderr if it is a terminal and the cache is cold; True if printed."""
    stream = stream or sys.stderr
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):
        tty = False
    if not tty or not cold():
        return False
    stream.write(f"note: first run: compiling the simulation kernels once ({COMPILE_TIME}); "
                 "later runs start in about a second\n")
    stream.flush()
    return True


__all__ = ["cold", "notice", "COMPILE_TIME"]
