"""What a sweep keeps of each point on disk, and the checksum that lets it keep less.

Policies (``hydroservo sweep --keep``, a sweep file's ``keep:``):

    none      the point's row only (its metrics, verdict, checksum), in the journal and each
              table file: about 6 kB a point on disk (a 10-s rig_ch4 point)
    preview   the row and a decimated preview of every signal (``PREVIEW_SAMPLES`` samples
              each, float32, in ``<sweep>/previews/<point>.npz``): enough to draw a point
    all       the row and the whole run file, as ``hydroservo run`` stores it

Whatever the policy, a point whose run did not end complete and ``stable`` (failed,
diverged, a limit cycle, saturated, a hit limit) keeps its whole run file; an interrupted
run is kept only under ``all`` (the point runs again on resume anyway).

Every point records ``signals_hash``, a checksum of its signals computed in memory as the
run ends (``signals_hash``: xxHash's XXH3-128 when the ``xxhash`` package is there, else
CRC-32 over the same bytes; the name of the algorithm leads the value), and the model
version it ran with.  A point is deterministic in its config and the model version (its
key), so its signals can be made again (``hydroservo sweep regenerate``) and checked
against this checksum.
"""

from __future__ import annotations

import io
import zlib

import numpy as np

from hydrocli.sweep.manifest import verdict_class

try:
    import xxhash
except ImportError:  # optional: CRC-32 (zlib) instead
    xxhash = None

KEEP = ("all", "preview", "none")
DEFAULT = "none"
#: samples per signal of a preview (t included), evenly spaced, first and last included
PREVIEW_SAMPLES = 200


def check(keep: str) -> str:
    if keep not in KEEP:
        raise ValueError(f"--keep: got {keep!r} (allowed: {', '.join(KEEP)})")
    return keep


def keeps_whole(keep: str):
    """The ``runner.execute(keep=...)`` decision of a policy: final attrs -> store the run file."""
    if keep == "all":
        return _always

    return _not_stable


def _always(attrs: dict) -> bool:
    return True


def _not_stable(attrs: dict) -> bool:
    status = str(attrs.get("status", ""))
    if status == "interrupted":
        return False
    return status != "complete" or verdict_class(attrs) != "stable"


def signals_hash(signals, algorithm: str | None = None) -> str:
    """``<algorithm>:<hex>`` over every signal: name, dtype, shape and little-endian bytes, in
    name order (the order and framing of ``storage.signals_checksum``).  ``algorithm``
    (``xxh3_128`` or ``crc32``): the default is xxh3_128 when xxhash is installed."""
    algorithm = algorithm or ("xxh3_128" if xxhash is not None else "crc32")
    if algorithm == "xxh3_128":
        if xxhash is None:
            raise ValueError("the checksum was made with xxh3_128; install xxhash to verify it")
        h = xxhash.xxh3_128()
        for name in sorted(signals.keys()):
            a = _le(signals[name])
            h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
            h.update(a)
        return f"xxh3_128:{h.hexdigest()}"
    if algorithm == "crc32":
        c = 0
        for name in sorted(signals.keys()):
            a = _le(signals[name])
            c = zlib.crc32(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode(), c)
            c = zlib.crc32(a, c)
        return f"crc32:{c:08x}"
    raise ValueError(f"unknown checksum algorithm {algorithm!r}")


def _le(x) -> np.ndarray:
    a = np.asarray(x[()] if hasattr(x, "shape") and not isinstance(x, np.ndarray) else x)
    return np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))


def algorithm_of(value: str) -> str:
    return value.partition(":")[0]


def preview(signals: dict, n: int = PREVIEW_SAMPLES) -> bytes:
    """A decimated copy of every signal (``n`` evenly spaced samples, float32) as .npz bytes."""
    m = min(len(a) for a in signals.values()) if signals else 0
    idx = np.unique(np.linspace(0, max(m - 1, 0), min(n, m)).round().astype(np.int64)) if m else np.zeros(0, int)
    buf = io.BytesIO()
    np.savez_compressed(buf, **{name: np.asarray(a)[idx].astype(np.float32) for name, a in signals.items()})
    return buf.getvalue()


def load_preview(path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}
