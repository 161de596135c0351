"""hydroservo: a fixed-rate experiment runner for electro-hydraulic servo control.

The model, parameters and discretisation follow ``shared/spec/MODEL.md`` (after
R. Liu, *Nonlinear Control of Electro-Hydraulic Servosystems*, UIUC 1998).
"""

__version__ = "0.1.0"


def _numba_cache_dir() -> None:
    """Point numba's cache at a folder keyed by the package's own source.

    numba invalidates a cached kernel only when the kernel's own file changes, not when a
    kernel it calls (in another file) does; keying the folder by a hash of every source
    file makes a stale kernel impossible.  A user's NUMBA_CACHE_DIR wins.
    """
    import hashlib
    import os
    import sys
    from pathlib import Path

    if "NUMBA_CACHE_DIR" in os.environ:
        return
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(here.rglob("*.py")):
        h.update(f.relative_to(here).as_posix().encode())
        h.update(f.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "hydroservo"
    cache = base / f"numba-{__version__}-{h.hexdigest()[:16]}"
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: cache in the temp folder instead
        import tempfile

        cache = Path(tempfile.gettempdir()) / "hydroservo" / cache.name
    cache = str(cache)
    os.environ["NUMBA_CACHE_DIR"] = cache
    numba = sys.modules.get("numba")
    if numba is not None:  # numba read the environment when it was imported
        numba.config.CACHE_DIR = cache


_numba_cache_dir()
