"""The Python API: the machinery of the CLI for scripts and notebooks.

    from hydrocli import api

    run = api.run("rig_ch4_pressure_tracking", ["controller.gains.k4=1500"])   # a preset, or a file
    run.status, run.metrics["rms_error_pct"], run.signal("load_pressure")

    table = api.sweep("sweeps/ch4_k3_k4_map.yaml")            # runs or resumes it
    table = api.sweep("configs/rig_ch4_pressure_tracking.yaml", ["k3=250,500", "k4=1000,2000"])
    table.rows[0], table.column("rms_error_pct"), table.to_pandas()   # (to_pandas: if pandas is installed)

    api.load_run("latest"), api.load_runs(sweep="ch4_k3_k4_map"), api.load_table("ch4_k3_k4_map")

Errors are the CLI's: ``ConfigError`` (a bad config or override), ``SweepError``,
``StoreError``.  A script that starts a sweep on the local pool needs the usual
``if __name__ == "__main__":`` guard (its workers are spawned processes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hydrocli.config import ConfigError
from hydrocli.storage import StoreError
from hydrocli.sweep.manifest import SweepError
from hydrocli.sweep.table import Table
from hydrocli import storage
from hydrocli.config import load_config
from hydrocli.run import runner
from hydrocli.sweep import policy
from hydrocli.sweep import spec as _spec
from hydrocli.sweep import table as _table
from hydrocli.sweep.executors import DaskExecutor, LocalPool
from hydrocli.sweep.run import find
from hydrocli.sweep.run import run_sweep


def _root(runs_dir) -> Path:
    """The runs folder, by the CLI's rule (hydrocli.storage.resolve_root): ``runs_dir``,
    else $HYDROSERVO_RUNS, else the nearest runs/ folder here or above, else ./runs."""
    return storage.resolve_root(runs_dir)


@dataclass
class Run:
    """A stored run: id, file, root attributes, metrics {name: (value, unit)}; signals on demand."""

    run_id: str
    path: Path
    attrs: dict
    metrics: dict[str, tuple[float, str]]
    _signals: dict | None = field(default=None, repr=False)
    _units: dict | None = field(default=None, repr=False)

    @property
    def status(self) -> str:
        return str(self.attrs.get("status", ""))

    @property
    def overrides(self) -> list[str]:
        import json

        return json.loads(self.attrs.get("overrides", "[]"))

    def _load(self) -> None:
        if self._signals is None:
            self._signals, self._units, _ = storage.load_signals(self.path)

    @property
    def signals(self) -> dict[str, np.ndarray]:
        self._load()
        return self._signals

    def signal(self, name: str) -> np.ndarray:
        self._load()
        if name not in self._signals:
            raise KeyError(f"{name!r}: no such signal in run {self.run_id} (have: {', '.join(self._signals)})")
        return self._signals[name]

    def unit(self, name: str) -> str:
        self._load()
        return self._units[name]


def _from_info(info) -> Run:
    return Run(info.run_id, info.path, info.attrs, info.metrics)


def _from_outcome(out: runner.Outcome) -> Run:
    """The Run of an experiment this process has just stored, from what its writer stored:
    the root attributes (``signals_sha256`` the writer's checksum of the rows it wrote) and
    the metrics, as a reader of the file reports them (scalars as Python values, metrics by
    name).  The signals are read on demand, verified against that checksum then."""
    attrs = {k: _plain(v) for k, v in out.attrs.items()}
    metrics = {k: (float(v), str(u)) for k, (v, u) in sorted(out.metrics.items())}
    return Run(out.run_id, out.path, attrs, metrics)


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def _override_list(overrides) -> list[str]:
    """The overrides as a list; a lone string is refused (``list("duration=1")`` would be its
    characters: "override 'd': not Hydra's override grammar")."""
    if isinstance(overrides, (str, bytes)):
        raise TypeError(f"overrides: a list of KEY=VALUE strings, e.g. [{overrides!r}], not a string")
    return list(overrides)


def run(config, overrides: list[str] | tuple = (), runs_dir=None) -> Run:
    """Validate, run and store one experiment (as ``hydroservo run``); the stored run.

    The run is the one its writer has just stored: its attributes and metrics as written, its
    status the final one (complete, failed or interrupted), its signals read from the file
    when first asked for and checked against the writer's checksum then.  Nothing is read
    back from the file here; a run that could not be stored in the runs folder (stored
    elsewhere, or storing failed) is read back from where it went, as ``load_run`` reads it
    (a StoreError when the runs folder does not hold it).
    """

    root = _root(runs_dir)
    cfg = load_config(Path(config), _override_list(overrides))
    out = runner.execute(cfg, root)
    if out.stored_instead or out.storage_failed or out.path.parent.parent != root:
        return _from_info(storage.info(root, out.run_id))
    return _from_outcome(out)


def sweep(target, overrides: list[str] | tuple = (), runs_dir=None, *, name: str | None = None,
          executor: str = "local", workers: int | None = None, scheduler: str | None = None,
          timeout: float | None = None, extend: bool = False, retry_failed: bool = False,
          initializer=None, keep: str | None = None) -> Table:
    """Run or resume a sweep (as ``hydroservo sweep``) and return its table.

    ``target`` is a sweep file or an experiment config with axes in ``overrides``.  ``keep``
    is ``--keep``: what each point keeps on disk (``all``, ``preview``, ``none``; default the
    sweep file's, else ``none``: rows only, a failed or not-stable point keeps its run file).
    The table's ``exit_code`` attribute is the CLI's (0, 3 some failed, 130 interrupted).
    """
    if keep is not None and keep not in policy.KEEP:
        raise SweepError(f"keep: got {keep!r} (allowed: {', '.join(policy.KEEP)})")

    if executor == "local":
        ex = LocalPool(workers, timeout, initializer=initializer)
    elif executor == "dask":
        if timeout is not None:
            raise SweepError("timeout: the Dask executor cannot stop a running point")
        ex = DaskExecutor(scheduler, workers)
    else:
        raise SweepError(f"executor: got {executor!r} (allowed: local, dask)")
    spec = _spec.load(Path(target), _override_list(overrides), name, name_option="name")
    res = run_sweep(spec, _root(runs_dir), ex, extend=extend, retry_failed=retry_failed, keep=keep)
    res.table.exit_code = res.exit_code
    res.table.result = res
    return res.table


def load_run(run_id: str, runs_dir=None) -> Run:
    """A stored run by id (or unique prefix, or path)."""
    return _from_info(storage.info(_root(runs_dir), run_id))


def load_runs(runs_dir=None, sweep: str | None = None) -> list[Run]:
    """Every stored run, newest first; only those of one sweep when ``sweep`` is given
    (SweepError, naming the sweeps there are, when the runs folder has no such sweep)."""
    root = _root(runs_dir)
    runs = storage.list_runs(root)
    if sweep is not None:
        runs = [r for r in runs if r.attrs.get("sweep") == sweep]
        if not runs:

            find(root, sweep)  # an unknown name is an error, not an empty list
    return [_from_info(r) for r in runs]


def load_table(sweep: str, runs_dir=None) -> Table:
    """A sweep's table as it stands (built from its journal)."""

    sd = find(_root(runs_dir), sweep)
    return _table.build(sd, sd.read_spec(), sd.rows())


__all__ = ["run", "sweep", "load_run", "load_runs", "load_table", "Run", "Table", "ConfigError", "SweepError",
           "StoreError"]
