"""Import rig data recorded elsewhere (CSV or MATLAB .mat) as a run of kind ``measured``.

    hydroservo import rig.csv --map position=x_mm*1e-3 --map load_pressure=PL_bar*1e5 \\
        --map valve_position=xv_V*1.27e-5 --map command=u_V --time t_s

Each ``--map SIGNAL=COLUMN[*SCALE][+OFFSET]`` names a column (a CSV header, a column number
from 1 for a headerless file, or a .mat variable) and the factor that makes it SI.  The
time base is a column (``--time COLUMN[*SCALE]``) or a sample rate (``--rate HZ``); samples
must be evenly spaced (within 1 %), since every analysis assumes one period.  Signals are
the measured channels and the engine's ``command`` and ``reference`` (hydrocli.model.signals);
sim-only truths cannot be imported.  The run is an ordinary run file
(``runs/<id>/run.h5``, root attr ``kind = "measured"``, plus ``source_file``,
``source_sha256``, ``import_map``) that list, show, plot, compare, identify, bode and
export read like any other.  ``--config`` names a config that describes the rig (its
plant parameters are used by the friction estimate and identification).
"""

from __future__ import annotations

import csv
import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hydrocli.model import signals as _signals
from hydrocli import storage
from hydrocli.analysis.runs import RunError
from hydrocli.model.params import PlantParams
from hydrocli.config import ConfigError, ExperimentConfig, load_config
from hydrocli.config.overrides import value_text

#: what may be imported, with its SI unit
IMPORTABLE = {"position": "m", "load_pressure": "Pa", "valve_position": "m", "command": "V", "reference": "-"}
_MAP = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*(.+?)\s*$")


@dataclass(frozen=True)
class Mapping:
    signal: str
    column: str
    scale: float = 1.0
    offset: float = 0.0


def parse_column(spec: str, where: str) -> tuple[str, float, float]:
    """``COLUMN[*SCALE][+OFFSET]`` -> (column, scale, offset)."""
    m = re.match(r"^(.+?)(?:\*([-+0-9.eE]+))?(?:([+-][0-9.eE]+))?$", spec.strip())
    if not m:
        raise RunError(f"{where}: {spec!r}: expected COLUMN[*SCALE][+OFFSET], e.g. x_mm*1e-3")
    col, sc, off = m.group(1), m.group(2), m.group(3)
    try:
        return col.strip(), float(sc) if sc else 1.0, float(off) if off else 0.0
    except ValueError:
        raise RunError(f"{where}: {spec!r}: SCALE and OFFSET must be numbers") from None


def parse_map(text: str) -> Mapping:
    m = _MAP.match(text)
    if not m:
        raise RunError(f"--map {text!r}: expected SIGNAL=COLUMN[*SCALE][+OFFSET], e.g. position=x_mm*1e-3")
    sig = m.group(1)
    if sig not in IMPORTABLE:
        hint = " (sim-only truths cannot be imported)" if sig in _signals.TRUTH else ""
        raise RunError(f"--map {text!r}: unknown signal {sig!r}{hint} (allowed: {', '.join(IMPORTABLE)})")
    col, sc, off = parse_column(m.group(2), f"--map {sig}")
    return Mapping(sig, col, sc, off)


def read_table(path: Path) -> dict[str, np.ndarray]:
    """Columns of a CSV (header row optional, '#' comments) or the 1-D variables of a .mat file."""
    path = Path(path)
    if not path.is_file():
        raise RunError(f"{path}: no such file")
    if path.suffix.lower() == ".mat":
        from scipy.io import loadmat

        try:
            d = loadmat(path, squeeze_me=True)
        except (ValueError, OSError, NotImplementedError) as exc:
            raise RunError(f"{path}: not a readable MATLAB file ({exc})") from None
        return {k: np.asarray(v, dtype=float).ravel() for k, v in d.items()
                if not k.startswith("__") and isinstance(v, np.ndarray) and v.dtype.kind in "fiu" and v.size > 1}
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(line for line in fh if not line.lstrip().startswith("#")) if r]
    except UnicodeDecodeError:
        raise RunError(f"{path}: not UTF-8 text; expected a CSV file") from None
    if not rows:
        raise RunError(f"{path}: empty")
    try:
        [float(c) for c in rows[0]]
        header = [str(i + 1) for i in range(len(rows[0]))]
        body = rows
    except ValueError:
        header = [re.sub(r"\s*\[.*\]\s*$", "", c.strip()) for c in rows[0]]
        body = rows[1:]
    try:
        data = np.array([[float(c) for c in r] for r in body], dtype=float)
    except ValueError:
        bad = next(i for i, r in enumerate(body) if not all(_isnum(c) for c in r))
        raise RunError(f"{path}:{bad + 2}: expected numbers in every column") from None
    if data.ndim != 2 or data.shape[1] != len(header) or data.shape[0] < 2:
        raise RunError(f"{path}: expected a table of at least two rows of {len(header)} columns")
    return {h: data[:, i] for i, h in enumerate(header)}


def _isnum(c: str) -> bool:
    try:
        float(c)
        return True
    except ValueError:
        return False


#: an imported channel beyond this many times its plant's physical limit is a unit mistake (mm
#: read as m is 1000 times, bar as Pa 1e5): refused, with the scale that would be right
IMPLAUSIBLE = 10.0


def _plausible(data: list, P: PlantParams, maps: list[Mapping], cfg, config: Path | None) -> None:
    """RunError for a channel that reaches ``IMPLAUSIBLE`` times its limit on this plant (the
    stroke x_max, the supply pressure Ps, the spool stroke xv_max, the command limit)."""
    limits = {"position": (P.x_max, "x_max", "m"), "load_pressure": (P.Ps, "Ps", "Pa"),
              "valve_position": (P.xv_max, "xv_max", "m"), "command": (cfg.command_limit, "command_limit", "V")}
    for (signal, y), m in zip(data, maps):
        if signal not in limits or not y.size:
            continue
        limit, name, unit = limits[signal]
        peak = float(np.max(np.abs(y)))
        if peak > IMPLAUSIBLE * limit:
            plant = f"the plant of {Path(config).name}" if config is not None else \
                f"the default plant ({cfg.plant.param_set}; --config names your rig's)"
            raise RunError(f"--map {signal}: reaches {peak:g} {unit}, {peak / limit:.0f} times {name} = {limit:g} "
                           f"{unit} of {plant}: is column {m.column!r} in another unit? the map's SCALE converts "
                           f"it to {unit} (e.g. --map position=x_mm*1e-3, load_pressure=PL_bar*1e5)")


def import_run(path: Path, maps: list[Mapping], root: Path, time: str | None = None, rate: float | None = None,
               name: str | None = None, config: Path | None = None) -> Path:
    """Write the data file as a measured run under ``root``; returns the run file."""

    path = Path(path)
    if not maps:
        raise RunError("--map: give at least one, e.g. --map position=x_mm*1e-3")
    if (time is None) == (rate is None):
        raise RunError("give exactly one of --time COLUMN[*SCALE] and --rate HZ")
    seen = [m.signal for m in maps]
    if len(set(seen)) != len(seen):
        raise RunError(f"--map: signal {next(s for s in seen if seen.count(s) > 1)!r} given twice")
    cols = read_table(path)
    n = len(next(iter(cols.values())))

    def column(col: str, where: str) -> np.ndarray:
        if col not in cols:
            raise RunError(f"{where}: no column {col!r} in {path.name} (allowed: {', '.join(cols)})")
        return cols[col]

    if time is not None:
        col, sc, off = parse_column(time, "--time")
        t = column(col, "--time") * sc + off
        dt = np.diff(t)
        if not np.all(dt > 0):
            raise RunError(f"--time {time}: times must increase strictly")
        T = float(np.median(dt))
        if np.max(np.abs(dt - T)) > 0.01 * T:
            raise RunError(f"--time {time}: samples are not evenly spaced (period {T:g} s, worst "
                           f"{dt[np.argmax(np.abs(dt - T))]:g} s); resample the data first")
        rate = 1.0 / T
    else:
        if not rate > 0:
            raise RunError(f"--rate {rate}: must be > 0 [Hz]")
        T = 1.0 / rate
    t = np.arange(n) * T
    data = []
    for m in maps:
        y = column(m.column, f"--map {m.signal}") * m.scale + m.offset
        if not np.isfinite(y).all():
            raise RunError(f"--map {m.signal}: column {m.column!r} holds non-finite values")
        data.append((m.signal, y))
    name = name or re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem) or "imported"
    if config is not None:
        try:
            cfg = load_config(config, [f"name={value_text(name)}", f"duration={n * T!r}", f"rate={rate!r}"])
        except ConfigError as exc:
            raise RunError(str(exc)) from None
    else:
        cfg = ExperimentConfig(name=name, duration=n * T, rate=rate)
    P = cfg.plant.parameters()
    _plausible(data, P, maps, cfg, config)
    run_id, staging = storage.stage(root, name)  # hidden until whole, as every run (storage.publish)
    desc = {"position": "x1 as measured (imported)", "load_pressure": "PL as measured (imported)",
            "valve_position": "xv as measured (imported)", "command": "u: command sent to the valve (imported)",
            "reference": "r (imported)"}
    rows = [("t", t, "s", "time from the first sample")]
    rows += [(s, y, IMPORTABLE[s], desc[s]) for s, y in data]
    attrs = {"run_id": run_id, "name": name, "created": storage.utc_now_iso(), "kind": "measured",
             "status": "complete", "reason": "", "config": cfg.resolved_yaml(), "backend": "imported",
             "duration_s": n * T, "rate_Hz": rate, "ticks": n, "ticks_planned": n,
             "plant_model": cfg.plant.model, "controller": "", "reference_quantity": "",
             "source_file": str(path.resolve()), "source_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
             "import_map": "; ".join(f"{m.signal}={m.column}*{m.scale:g}+{m.offset:g}" for m in maps)
             + (f"; t={time}" if time else f"; rate={rate:g} Hz")}
    pp = {k: (getattr(P, k), PlantParams.describe(k)) for k in PlantParams.names()}
    try:
        storage.write_run(staging, attrs, rows, {}, pp)
        return storage.publish(staging, run_id) / storage.FILENAME
    except BaseException:
        import shutil

        shutil.rmtree(staging, ignore_errors=True)
        raise


__all__ = ["import_run", "parse_map", "Mapping", "read_table", "IMPORTABLE"]
