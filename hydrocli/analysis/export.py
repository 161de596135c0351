"""Export a stored run: ``csv`` (one column per signal, SI units in the header, every value
at full float64 precision: ``%.17g``, which reads back to the same double), ``mat``
(scipy.io.savemat: one variable per signal, plus ``units``, ``attrs`` and ``metrics``
structs, as the thesis's ``data.m`` had one vector per signal) or ``netcdf``
(scipy.io.netcdf_file, NetCDF-3 classic: dimension ``t``, one variable per signal with
``units``, global attributes from the run file).  Only the signals asked for, over the
window asked for, are read.
"""

from __future__ import annotations

import difflib
import re
from pathlib import Path

import numpy as np

from hydrocli.analysis.runs import Run, RunError
from hydrocli import storage

FORMATS = ("csv", "mat", "netcdf")
SUFFIX = {"csv": ".csv", "mat": ".mat", "netcdf": ".nc"}


def _names(run: Run, signals: list[str] | None) -> list[str]:
    if not signals:  # (t first, as the run file's table has it; the others by name)
        return ["t"] + [n for n in run.names if n != "t"] if "t" in run.names else list(run.names)
    unknown = [s for s in signals if s not in run]
    if unknown:
        close = difflib.get_close_matches(unknown[0], list(run.names), n=1)
        hint = f"; did you mean {close[0]}?" if close else ""
        raise RunError(f"--signal: {unknown[0]!r} is not in run {run.run_id}{hint} (allowed: {', '.join(run.names)})")
    return ["t"] + [s for s in signals if s != "t"]


def _matlab_name(name: str) -> str:
    n = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return n if n[:1].isalpha() else "s_" + n


def export(run: Run, fmt: str, target: Path, signals: list[str] | None = None) -> Path:
    """Write ``run`` (its window) as ``fmt`` to ``target``; returns the path written."""
    if fmt not in FORMATS:
        raise RunError(f"--format {fmt!r}: unsupported (allowed: {', '.join(FORMATS)})")
    names = _names(run, signals)
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"{target.parent}: cannot create the folder ({exc.strerror})") from None
    tmp = target.with_name(target.name + ".partial")
    try:
        if fmt == "csv":
            _csv(run, names, tmp)
        elif fmt == "mat":
            _mat(run, names, tmp)
        else:
            _netcdf(run, names, tmp)
        tmp.replace(target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise RunError(f"{target}: cannot write ({exc.strerror or exc})") from None
    return target


#: the CSV's number format: 17 significant digits, so every float64 reads back exactly
CSV_FORMAT = "%.17g"


def _csv(run: Run, names: list[str], path: Path) -> None:
    header = ",".join(f"{n} [{run.units.get(n) or '-'}]" for n in names)
    data = np.column_stack([run.read(n) for n in names])
    with open(path, "w") as fh:
        fh.write(f"# hydroservo run {run.run_id} ({run.kind}, status {run.status}); SI units, full float64 "
                 f"precision ({CSV_FORMAT})\n")
        np.savetxt(fh, data, delimiter=",", header=header, comments="", fmt=CSV_FORMAT)


def _scalar_attrs(run: Run) -> dict:
    out = {}
    for k, v in run.attrs.items():
        if isinstance(v, (str, int, float, np.integer, np.floating)):
            out[k] = v.item() if hasattr(v, "item") else v
    return out


def _mat(run: Run, names: list[str], path: Path) -> None:
    from scipy.io import savemat

    d = {_matlab_name(n): run.read(n) for n in names}
    d["units"] = {_matlab_name(n): run.units.get(n, "") for n in names}
    d["attrs"] = {_matlab_name(k): v for k, v in _scalar_attrs(run).items()}
    try:
        info = storage.read_info(run.path)
        d["metrics"] = {_matlab_name(k): v for k, (v, _u) in info.metrics.items()}
    except storage.StoreError:
        pass
    with open(path, "wb") as fh:
        savemat(fh, d, long_field_names=True, do_compression=True)


def _netcdf(run: Run, names: list[str], path: Path) -> None:
    from scipy.io import netcdf_file

    t = run.read("t")
    with netcdf_file(str(path), "w", version=2) as nc:
        for k, v in _scalar_attrs(run).items():
            if k == "config":
                continue
            setattr(nc, _matlab_name(k), v)
        nc.createDimension("t", t.size)
        for n in names:
            var = nc.createVariable(_matlab_name(n), "d", ("t",))
            var[:] = run.read(n)
            var.units = run.units.get(n, "")
            var.long_name = n


__all__ = ["export", "FORMATS", "SUFFIX"]
