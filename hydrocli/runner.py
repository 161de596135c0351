"""From a validated config to a stored run: build the parts, run the loop, write the file.

``build(cfg)`` makes the backend, the controller and the reference table;
``execute(cfg, root)`` runs them through ``engine.run_loop`` and stores the
result with ``store.write_run``.  Nothing touches the disk before the config
is valid and the parts are built.
"""

from __future__ import annotations

import shutil
import signal as _signal
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from hydrocli import metrics as _metrics
from hydrocli import provenance
from hydrocli import store
from hydrocli.backends.factory import DIVERGENCE_FACTOR, make as make_backend  # noqa: F401 (re-export)
from hydrocli.config import ConfigError, ExperimentConfig
from hydrocli.controllers import REGISTRY
from hydrocli.engine import COMPLETE, LoopResult, run_loop
from hydrocli.params import PlantParams
from hydrocli.plants.integrator import N_STATE
from hydrocli.plants.operating_point import operating_point
from hydrocli.references import Reference


def initial_state(cfg: ExperimentConfig, P: PlantParams) -> np.ndarray:
    """Plant state at t = 0.  ``equilibrium``: at rest with PL = 0 and xv = 0, the spring
    balancing the force offset (linear spring), or clear of a contact spring."""
    x0 = np.zeros(N_STATE)
    init = cfg.plant.initial
    if init == "operating_point":
        return operating_point(P, cfg.plant.model, cfg.reference.quantity, cfg.reference.offset)
    if init == "equilibrium":
        if cfg.plant.model == "detailed":
            if cfg.plant.spring == "linear" and P.k > 0:
                x0[0] = P.x_s + P.F_offset / P.k
            else:
                x0[0] = min(0.0, P.x_s)
        return x0
    x0[0], x0[1], x0[2], x0[3] = init.position, init.velocity, init.load_pressure, init.valve_position
    return x0


def reference(cfg: ExperimentConfig) -> Reference:
    rc = cfg.reference
    table = cfg.table if rc.kind == "table" else ()  # read once, at validation
    return Reference(kind=rc.kind, quantity=rc.quantity, offset=rc.offset, amplitude=rc.amplitude,
                     frequency=rc.frequency, frequency_end=rc.frequency_end, phase=rc.phase,
                     duration=cfg.duration, table=table)


@dataclass
class Experiment:
    cfg: ExperimentConfig
    params: PlantParams
    backend: object
    controller: object
    r: np.ndarray
    r_dot: np.ndarray
    ref_unit: str


def build(cfg: ExperimentConfig) -> Experiment:
    P = cfg.plant.parameters()
    n, T = cfg.n_ticks, cfg.T
    backend = make_backend(cfg, P, initial_state(cfg, P))
    ctl_cls = REGISTRY[cfg.controller.type]
    try:
        controller = ctl_cls(cfg.controller, P, T, cfg.reference.quantity)
    except ValueError as exc:
        raise ConfigError(f"controller: {exc}") from None
    ref = reference(cfg)
    r, r_dot = ref.evaluate(np.arange(n) * T)
    loop = controller.closed_loop(ref, n, cfg.substeps, cfg.command_limit)
    if loop is not None:  # controller.timing: continuous
        backend.close_loop(loop)
    return Experiment(cfg, P, backend, controller, r, r_dot, ref.unit)


@dataclass
class Outcome:
    run_id: str
    path: Path
    status: str
    reason: str
    metrics: dict[str, tuple[float, str]]
    result: LoopResult
    stability: str = "stable"
    window_note: str = ""
    verdict: str = "stable"          # hydrocli.verdict.VERDICTS
    verdict_reason: str = ""


def simulate(cfg: ExperimentConfig, progress: Callable[[int], None] | None = None) -> LoopResult:
    """Run the loop in memory (no store): for tests, benchmarks and sweeps."""
    ex = build(cfg)
    return run_loop(ex.backend, ex.controller, ex.r, ex.r_dot, cfg.T, cfg.command_limit, ex.ref_unit,
                    progress=progress)


def execute(cfg: ExperimentConfig, root: Path, progress: Callable[[int], None] | None = None,
            source: provenance.Source | None = None, extra_attrs: dict | None = None) -> Outcome:
    """Build, run and store one experiment.

    The run directory appears only after the parts are built, and the file is written
    whatever the run's status.  ``extra_attrs`` are merged into the root attributes
    (a sweep stores ``sweep``, ``sweep_point`` and ``overrides`` there).  If anything fails before the file is in place (a bug, a
    second Ctrl-C while writing), the directory is removed: no orphan is left behind.
    """
    try:
        ex = build(cfg)
    except MemoryError:
        raise ConfigError(f"duration: {cfg.duration:g} s at {cfg.rate:g} Hz needs more memory than this "
                          "machine has for its logs; shorten the run") from None
    run_id, run_dir = store.allocate(root, cfg.name)
    created = store.utc_now_iso()
    # SIGTERM (e.g. a cluster scheduler) is handled like Ctrl-C until the file is in place
    try:
        prev = _signal.signal(_signal.SIGTERM, _raise_interrupt)
    except ValueError:  # not in the main thread
        prev = None
    try:
        res = run_loop(ex.backend, ex.controller, ex.r, ex.r_dot, cfg.T, cfg.command_limit, ex.ref_unit,
                       progress=progress)
        sig = res.as_dict()
        mets, verdict = _metrics.judge(sig, cfg, res.status, res.reason)
        stability = verdict.summary()
        note = _metrics.window_note(cfg, res.ticks_done * cfg.T)
        attrs = {
            "run_id": run_id, "name": cfg.name, "kind": "sim", "created": created, "config": cfg.resolved_yaml(),
            "config_sha256": cfg.sha256(), "seed": cfg.seed, "backend": cfg.backend.type,
            "status": res.status, "reason": res.reason, "duration_s": cfg.duration, "rate_Hz": cfg.rate,
            "ticks": res.ticks_done, "ticks_planned": cfg.n_ticks, "plant_model": cfg.plant.model,
            "controller": cfg.controller.type, "reference_quantity": cfg.reference.quantity,
            "stability": stability, "verdict": verdict.verdict, "verdict_reason": verdict.reason,
            "metrics_window": note or "t >= metrics.settle_time",
            "numpy_version": np.__version__, "numba_version": _numba_version(),
        }
        # issue 6 (rig): a backend's own root attributes (daq: timing mode, real-time set-up, safe output)
        attrs.update(getattr(ex.backend, "run_attrs", dict)())
        attrs.update(provenance.attrs(cfg, source))  # overrides, source file, argv, git, host, packages
        attrs.update(extra_attrs or {})              # a sweep's: sweep, sweep_point, overrides
        signals = [(name, res.data[:, i], res.units[i], res.descriptions[i]) for i, name in enumerate(res.names)]
        pp = provenance.plant_params(ex.params, cfg)
        path = store.write_run(run_dir, attrs, signals, mets, pp, tables=provenance.tables(cfg))
    except BaseException:
        shutil.rmtree(run_dir, ignore_errors=True)
        raise
    finally:
        if prev is not None:
            _signal.signal(_signal.SIGTERM, prev)
    return Outcome(run_id, path, res.status, res.reason, mets, res, stability, note, verdict.verdict,
                   verdict.reason)


def _numba_version() -> str:
    import numba

    return numba.__version__


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


__all__ = ["build", "execute", "simulate", "Experiment", "Outcome", "COMPLETE"]
