"""The run store: ``runs/<run_id>/run.h5``, one HDF5 file per run (h5py).

Layout (MATLAB's ``h5read`` and h5py read it in three lines):

    /                 attrs: run_id, created (ISO 8601 UTC), hydroservo_version, config (resolved
                      YAML), config_sha256, seed, backend, status (complete|failed|interrupted),
                      reason, name, duration_s, rate_Hz, ticks
    /signals/<name>   1-D float64, ``t`` first (the dimension scale of the others); attrs
                      units, description, origin (measured | sim | engine | controller: the
                      signal contract of hydrocli.signals); group attrs sampling_interval [s]
    /metrics/<name>   scalar float64; attr units
    /plant_params/<n> scalar float64; attrs units, source, description

A file is written as ``run.h5.partial`` and renamed into place only when it is
whole, so ``run.h5`` never appears half-written; ``status`` tells whether the
run it holds completed.  Run ids sort by creation time and carry the config
name: ``20261212T081530123Z_ch2_open_loop_sine``.
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from hydrocli import __version__
from hydrocli import signals as _signals

FILENAME = "run.h5"


class StoreError(LookupError):
    """Unknown run id or unreadable run: one line for the user (exit code 2)."""


def new_run_id(name: str, now: _dt.datetime | None = None) -> str:
    now = now or _dt.datetime.now(_dt.timezone.utc)
    return now.strftime("%Y%m%dT%H%M%S") + f"{now.microsecond // 1000:03d}Z_{name}"


def allocate(root: Path, name: str) -> tuple[str, Path]:
    """Create a fresh run directory (never reuses one)."""
    try:
        root.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise StoreError(f"--runs-dir {root}: not a directory") from None
    except OSError as exc:
        raise StoreError(f"--runs-dir {root}: cannot create it ({exc.strerror})") from None
    if not root.is_dir():
        raise StoreError(f"--runs-dir {root}: not a directory")
    while True:
        run_id = new_run_id(name)
        d = root / run_id
        try:
            d.mkdir()
            return run_id, d
        except FileExistsError:
            continue


def write_run(run_dir: Path, attrs: dict, signals: list[tuple[str, np.ndarray, str, str]],
              metrics: dict[str, tuple[float, str]], plant_params: dict[str, tuple[float, dict]]) -> Path:
    """Write the whole run to ``run.h5.partial``, then rename it to ``run.h5``."""
    final = run_dir / FILENAME
    part = run_dir / (FILENAME + ".partial")
    with h5py.File(part, "w") as f:
        for k, v in attrs.items():
            if k != "status":
                f.attrs[k] = v
        f.attrs["hydroservo_version"] = __version__
        g = f.create_group("signals")
        n = len(signals[0][1]) if signals else 0
        # chunks of up to 16384 samples, gzip 4 + shuffle (MATLAB reads it); an empty
        # signal (run stopped before its first tick) is stored contiguous
        packing = dict(chunks=(min(n, 16384),), compression="gzip", compression_opts=4, shuffle=True) if n else {}
        for name, data, units, desc in signals:
            ds = g.create_dataset(name, data=np.asarray(data, dtype=np.float64), **packing)
            ds.attrs["units"] = units
            ds.attrs["description"] = desc
            ds.attrs["origin"] = _signals.origin(name)
        # the time base, as NIX and CF readers expect it: t is the dimension scale of
        # every signal (xarray names the axis 't'), and the sampling interval is an attribute
        if "t" in g:
            g["t"].make_scale("t")
            for name in g:
                if name != "t":
                    g[name].dims[0].attach_scale(g["t"])
        if "rate_Hz" in attrs:
            g.attrs["sampling_interval"] = 1.0 / float(attrs["rate_Hz"])
            g.attrs["sampling_interval_units"] = "s"
        gm = f.create_group("metrics")
        for name, (value, units) in metrics.items():
            ds = gm.create_dataset(name, data=float(value))
            ds.attrs["units"] = units
        gp = f.create_group("plant_params")
        for name, (value, meta) in plant_params.items():
            ds = gp.create_dataset(name, data=float(value))
            ds.attrs["units"] = meta["unit"]
            ds.attrs["source"] = meta["source"]
            ds.attrs["description"] = meta["description"]
        # status is written last: a file that says complete has everything above
        f.attrs["status"] = attrs["status"]
    os.replace(part, final)
    return final


@dataclass
class RunInfo:
    run_id: str
    path: Path
    attrs: dict
    metrics: dict[str, tuple[float, str]]


def _read_info(path: Path) -> RunInfo:
    with h5py.File(path, "r") as f:
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        metrics = {k: (float(ds[()]), str(ds.attrs.get("units", ""))) for k, ds in f["metrics"].items()}
    return RunInfo(attrs.get("run_id", path.parent.name), path, attrs, metrics)


def find(root: Path, run_id: str) -> Path:
    """Path of a run's file; accepts a unique prefix of the id, or a path to the run or its file."""
    p = Path(run_id)
    if p.suffix == ".h5" and p.is_file():
        return p
    if p.is_dir() and (p / FILENAME).is_file():
        return p / FILENAME
    if not run_id or "/" in run_id or "\\" in run_id or run_id in (".", ".."):
        raise StoreError(f"run id {run_id!r}: not a run id (see 'hydroservo list')")
    exact = root / run_id / FILENAME
    if exact.is_file():
        return exact
    matches = sorted(d for d in root.iterdir() if d.name.startswith(run_id) and (d / FILENAME).is_file()) \
        if root.is_dir() else []
    if len(matches) == 1:
        return matches[0] / FILENAME
    if len(matches) > 1:
        names = ", ".join(m.name for m in matches[:3])
        raise StoreError(f"run id {run_id!r} is ambiguous in {root}/ ({names}{', ...' if len(matches) > 3 else ''})")
    raise StoreError(f"run id {run_id!r}: no such run in {root}/ (see 'hydroservo list')")


def info(root: Path, run_id: str) -> RunInfo:
    path = find(root, run_id)
    try:
        return _read_info(path)
    except (OSError, KeyError) as exc:
        raise StoreError(f"{path}: not a readable hydroservo run ({exc})") from None


def list_runs(root: Path) -> list[RunInfo]:
    """Every readable run under root, newest first."""
    if not root.is_dir():
        return []
    out = []
    for d in sorted(root.iterdir(), reverse=True):
        f = d / FILENAME
        if f.is_file():
            try:
                out.append(_read_info(f))
            except (OSError, KeyError):
                continue
    return out


def load_signals(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str], dict]:
    """(signals, units, root attrs) of a stored run."""
    with h5py.File(path, "r") as f:
        sig = {k: ds[()] for k, ds in f["signals"].items()}
        units = {k: str(ds.attrs.get("units", "")) for k, ds in f["signals"].items()}
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    return sig, units, attrs


def load_plant_params(path: Path) -> dict[str, tuple[float, str, str]]:
    """{name: (value, units, source)} of the plant parameters a stored run used."""
    with h5py.File(path, "r") as f:
        return {k: (float(ds[()]), str(ds.attrs["units"]), str(ds.attrs["source"]))
                for k, ds in f["plant_params"].items()}


def utc_now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")
