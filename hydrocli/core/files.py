"""One way a file is written whole: ``staged`` and ``atomic_write`` (a temporary file beside it,
then a rename).

Standard library only; the store (hydrocli.storage.folders) and the kernel cache's generated
modules (hydrocli.core.kernels) both write through it.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections.abc import Iterator
from pathlib import Path


def fsync_path(path: Path) -> None:
    """fsync a file or a folder by its path; a path that cannot be opened or flushed is let be
    (its data are written through, which a killed process needs; only a power cut needs more).
    A file through a descriptor open for writing (Windows refuses to flush a read-only one), a
    folder read-only (POSIX cannot open one for writing)."""
    try:
        fd = os.open(path, os.O_RDONLY if os.path.isdir(path) else os.O_WRONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def commit(tmp: Path, path: Path, durable: bool) -> None:
    """Rename the whole file ``tmp`` over ``path`` (same folder: atomic); ``durable``: ``tmp``
    fsynced before and the folder after, so a power cut leaves the old file or the new one
    (a killed process leaves one of the two either way: the page cache outlives it)."""
    if durable:
        fsync_path(tmp)
    os.replace(tmp, path)
    if durable:
        fsync_path(Path(path).parent)


@contextlib.contextmanager
def staged(path: Path, durable: bool = True) -> Iterator[Path]:
    """A new empty temporary file beside ``path`` for the block to fill
    (``.<name>.<pid>.<random>.tmp``, so concurrent writers never share one; its mode, like any
    new file's, is 0o666 less the umask), renamed over ``path`` when the block ends
    (``commit``; ``durable``: fsynced) and removed if the block raises, so ``path`` holds the
    whole new file or what it held before."""
    path = Path(path)
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(errno.EEXIST, f"{path}: no free temporary name beside it")
    try:
        yield tmp
        commit(tmp, path, durable)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write(path: Path, data: str | bytes, durable: bool = True) -> None:
    """Write ``data`` (text as UTF-8) to ``path`` so that it appears whole or not at all
    (``staged``).  Raises OSError (the temporary file removed)."""
    with staged(path, durable) as tmp, open(tmp, "wb") as fh:
        fh.write(data.encode("utf-8") if isinstance(data, str) else data)
