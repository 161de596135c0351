"""Reading a run: its attributes, metrics, signals, plant parameters and tables, with its
checksum verified (the index entries of run folders, read with a deadline: entries.py).

Readers take no file lock and open a file also while it is written (SWMR) or after its
writer crashed.  A file whose status says ``running`` is ``crashed`` when nobody holds its
lock (``folders.liveness``); so is a folder with no ``run.h5`` but its start sidecar
(``start_attrs``: 0 ticks, listed and shown from the sidecar).  A crashed file keeps every
block flushed before the crash.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from hydrocli.storage.folders import liveness
from hydrocli.storage.names import CRASHED, RUNNING, START, STATUSES, StoreError

# ================================================================ the checksum


def signals_checksum(signals) -> str:
    """sha256 over every signal: name, dtype, shape and little-endian bytes, in name order.

    ``signals`` is the /signals group of an open file or a mapping name -> array (anything
    whose items give arrays with ``[()]``).  The writer stores it as the root attribute
    ``signals_sha256`` when it closes the file; readers recompute it, so a flipped bit in the
    data reads as a damaged run, not a complete one.
    """
    h = hashlib.sha256()
    for name in sorted(signals.keys()):
        a = np.asarray(signals[name][()])
        a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a)  # (its buffer as it is: the bytes tobytes() would copy)
    return h.hexdigest()


# ================================================================ reading: one run


@dataclass
class RunInfo:
    run_id: str
    path: Path
    attrs: dict
    metrics: dict[str, tuple[float, str]]


def _scalar(v):
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, str):  # h5py hands undecodable bytes back as surrogates: make them printable
        return v.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def open_read(path: Path) -> h5py.File:
    """Open a run file for reading, also while it is written (SWMR) or after its writer
    crashed (a crashed SWMR file opens only with ``swmr=True``).  Readers take no file lock:
    a reader never writes, and a lock inherited by a forked child of another thread (the
    guarded reads of ``_read_entries``) would otherwise refuse the open for a while."""
    last: OSError | None = None
    # (the same process holding the file open with other locking flags refuses a mismatch:
    # then the default flags are the ones that match)
    for kw in ({"locking": False}, {"swmr": True, "locking": False}, {}, {"swmr": True}):
        try:
            return h5py.File(path, "r", **kw)
        except OSError as exc:
            last = exc
    raise last


def read_start(run_dir: Path) -> dict | None:
    """The start sidecar of a run folder ({"attrs": ..., "plant_params": {name: [value, units,
    source, description]}}), or None if it has none (or it cannot be read)."""
    try:
        doc = json.loads((Path(run_dir) / START).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or not isinstance(doc.get("attrs"), dict):
        return None
    if not isinstance(doc.get("plant_params"), dict):
        doc["plant_params"] = {}
    return doc


def start_attrs(path: Path) -> dict | None:
    """Root attributes of a run that has no file at ``path`` but a start sidecar, as a reader
    reports them: ``running`` while its writer holds the lock, else ``crashed``; 0 ticks.
    None if there is a file after all, or no sidecar."""
    path = Path(path)
    if path.exists():
        return None
    return sidecar_attrs(path)


def sidecar_attrs(path: Path) -> dict | None:
    """Root attributes of the run at ``path`` as its start sidecar tells them (``running``
    while its writer holds the lock, else ``crashed``; 0 ticks), file or not; None if it has no
    sidecar (its final file is in place, or it is not a hydroservo run)."""
    early = _from_start(path)
    return None if early is None else early[0]


def _from_start(path: Path) -> tuple[dict, dict, dict, str] | None:
    """(attrs, metrics, plant params, problem) of a run as its start sidecar tells it (running
    or crashed, 0 ticks, no metrics), or None if it has no sidecar: for a run with no file yet,
    and for one whose streamed file cannot be opened because its writer died while making it
    (the file image is in place, but HDF5 still marks it open for writing until SWMR mode)."""
    doc = read_start(Path(path).parent)
    if doc is None:
        return None
    attrs = {k: _scalar(v) for k, v in doc["attrs"].items()}
    attrs["status"] = liveness(path, RUNNING)
    attrs["ticks"] = 0
    params = {}
    for k, v in doc["plant_params"].items():
        try:
            params[k] = float(v[0])
        except (TypeError, ValueError, IndexError):
            pass
    return attrs, {}, params, ""


def _open_or_start(path: Path) -> tuple[h5py.File | None, tuple | None]:
    """(the run file opened for reading, None), or (None, its start sidecar's reading,
    ``_from_start``) for a run that has no file yet or whose writer died while making it;
    StoreError (one line) if it has neither."""
    if not Path(path).exists():
        early = _from_start(path)
        if early is not None:
            return None, early
    try:
        return open_read(path), None
    except Exception as exc:  # noqa: BLE001
        early = _from_start(path)  # (its writer died making it: the sidecar tells the run)
        if early is not None:
            return None, early
        raise StoreError(f"{path}: not a readable hydroservo run ({reason(exc)})") from None


def read_file(path: Path, verify: bool = True) -> tuple[dict, dict, dict, str]:
    """(attrs, metrics, plant params, problem) of a run file; problem '' if it is sound.
    Raises StoreError if it is not a hydroservo run at all.  A run with no file but its
    start sidecar is read from that: running or crashed, no metrics, 0 ticks."""
    f, early = _open_or_start(path)
    if early is not None:
        return early
    try:
        with f:
            attrs = live_attrs(f, path)
            if attrs.get("status") not in STATUSES + (RUNNING, CRASHED) or "signals" not in f or not isinstance(f["signals"], h5py.Group):
                raise StoreError(f"{path}: not a hydroservo run (no status of {', '.join(STATUSES)}, "
                                 "or no /signals)")
            metrics = {}
            if isinstance(f.get("metrics"), h5py.Group):
                for k, ds in f["metrics"].items():
                    if isinstance(ds, h5py.Dataset) and ds.shape == ():
                        metrics[k] = (float(ds[()]), str(_scalar(ds.attrs.get("units", ""))))
            params = {}
            if isinstance(f.get("plant_params"), h5py.Group):
                for k, ds in f["plant_params"].items():
                    if isinstance(ds, h5py.Dataset) and ds.shape == ():
                        params[k] = float(ds[()])
                        dict(ds.attrs)  # touched here, so a read that hangs on them hangs in the guarded child
            if isinstance(f.get("tables"), h5py.Group):  # read here, so rerun's read cannot hang later
                for ds in f["tables"].values():
                    if isinstance(ds, h5py.Dataset):
                        ds[()]
            problem = ""
            if verify:
                problem = check_signals(f)
    except StoreError:
        raise
    except Exception as exc:  # noqa: BLE001 (h5py raises OSError, KeyError, TypeError, ValueError ...)
        raise StoreError(f"{path}: not a readable hydroservo run ({reason(exc)})") from None
    return attrs, metrics, params, problem


def live_attrs(f, path: Path) -> dict:
    """Root attributes as a reader reports them: ``running`` in a file whose writer is gone
    reads ``crashed`` (``liveness``), and a running or crashed run's ``ticks`` is what it holds."""
    attrs = {k: _scalar(v) for k, v in f.attrs.items()}
    if "status" in attrs:
        attrs["status"] = liveness(path, str(attrs["status"]))
        if attrs["status"] in (RUNNING, CRASHED) and isinstance(f.get("signals"), h5py.Group):
            attrs["ticks"] = min((ds.shape[0] for ds in f["signals"].values()), default=0)
    return attrs


def check_signals(f) -> str:
    """'' if the signals are whole and match their checksum, else what is wrong (a running or
    crashed file is streamed: its signals may differ by one block, and it has no checksum yet)."""
    g = f["signals"]
    streamed = _scalar(f.attrs.get("status")) == RUNNING
    lengths = set()
    for name, ds in g.items():
        if not isinstance(ds, h5py.Dataset) or ds.ndim != 1 or ds.dtype.kind != "f":
            return f"signal {name!r} is not a 1-D float series"
        lengths.add(ds.shape[0])
        dict(ds.attrs)  # everything load_signals reads is read here (see read_entries)
    if len(lengths) > 1 and not streamed:
        return "signals have different lengths"
    want = f.attrs.get("signals_sha256")
    if want is None:
        return ""
    if signals_checksum(g) != _scalar(want):
        return "the signal data do not match their checksum (the file is damaged)"
    return ""


def reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 120 else text[:116] + " ..."


def read_info(path: Path) -> RunInfo:
    """Root attributes and metrics of the run file at ``path`` (not verified against its
    checksum: for readers that already hold the run); StoreError (one line) if unreadable."""
    attrs, metrics, _, _ = read_file(Path(path), verify=False)
    return RunInfo(Path(path).parent.name, Path(path), attrs, metrics)


def read_sound(path: Path) -> RunInfo:
    """Root attributes and metrics of the run file at ``path`` (or its start sidecar), its
    checksum verified; StoreError (one line) if it is unreadable or damaged.  (Reading a file
    the index has not vouched for goes through ``entries.check_readable`` first.)"""
    attrs, metrics, _, problem = read_file(path)
    if problem:
        raise StoreError(f"{path}: {problem}")
    return RunInfo(path.parent.name, path, attrs, metrics)


def load_signals(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str], dict]:
    """(signals, units, root attrs) of a stored run; StoreError if it is unreadable or damaged."""
    f, early = _open_or_start(path)
    if early is not None:
        raise StoreError(f"{path}: the run stored no rows ({early[0]['status']} before its first hand-over)")
    try:
        with f:
            problem = check_signals(f) if isinstance(f.get("signals"), h5py.Group) else \
                "not a readable hydroservo run (no /signals)"
            if problem:
                raise StoreError(f"{path}: {problem}")
            # a run being written (or crashed) may have one block appended to some signals only
            n = min((ds.shape[0] for ds in f["signals"].values()), default=0)
            sig = {k: ds[:n] for k, ds in f["signals"].items()}
            units = {k: str(_scalar(ds.attrs.get("units", ""))) for k, ds in f["signals"].items()}
            attrs = live_attrs(f, path)
    except StoreError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise StoreError(f"{path}: not a readable hydroservo run ({reason(exc)})") from None
    return sig, units, attrs


def load_plant_params(path: Path) -> dict[str, tuple[float, str, str]]:
    """{name: (value, units, source)} of the plant parameters a stored run used."""
    if start_attrs(path) is not None:  # no file yet (or crashed before it): the start sidecar's
        doc = read_start(Path(path).parent) or {"plant_params": {}}
        try:
            return {k: (float(v[0]), str(v[1]), str(v[2])) for k, v in doc["plant_params"].items()}
        except (TypeError, ValueError, IndexError) as exc:
            raise StoreError(f"{path}: no readable plant parameters ({reason(exc)})") from None
    try:
        with open_read(path) as f:
            return {k: (float(ds[()]), str(_scalar(ds.attrs["units"])), str(_scalar(ds.attrs["source"])))
                    for k, ds in f["plant_params"].items()}
    except Exception as exc:  # noqa: BLE001
        raise StoreError(f"{path}: no readable plant parameters ({reason(exc)})") from None


def load_table(path: Path, name: str = "reference") -> np.ndarray | None:
    """A table stored with the run (/tables/<name>, rows of time, value) or None."""
    try:
        with open_read(path) as f:
            ds = f.get(f"tables/{name}")
            return None if ds is None else np.asarray(ds[()], dtype=np.float64)
    except Exception as exc:  # noqa: BLE001
        raise StoreError(f"{path}: the stored table cannot be read ({reason(exc)})") from None


def deadline(path: Path) -> float:
    """Seconds a sound file needs at most: 10 s plus 1 s per 20 MB (the checksum reads it all)."""
    try:
        return 10.0 + os.stat(path).st_size / 20e6
    except OSError:
        return 10.0


def read_metadata(path: Path) -> None:
    """Read every attribute and scalar of a run file but its signals (where damaged metadata
    makes HDF5 hang); StoreError (one line) if it is not a sound hydroservo run."""
    read_file(Path(path), verify=False)


def verify_file(path: Path) -> str:
    """'' if the signals of a run file are whole and match their checksum, else what is wrong."""
    try:
        with open_read(Path(path)) as f:
            return check_signals(f)
    except Exception as exc:  # noqa: BLE001 - h5py raises OSError, KeyError, ...
        return f"not a readable hydroservo run ({reason(exc)})"
