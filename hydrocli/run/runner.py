"""From a validated config to a stored run: build the parts, run the loop, write the file.

``build(cfg)`` makes the backend, the controller and the reference;
``execute(cfg, root)`` runs them through ``engine.run_loop``, streaming the rows to
the run file (``store.RunWriter`` fed by the writer thread of ``hydrocli.storage.stream``),
and finishes the file with the metrics; ``simulate(cfg)`` runs them in memory.
Nothing touches the disk before the config is valid and the parts are built.
"""

from __future__ import annotations

import hashlib
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from hydrocli.run import lifecycle
from hydrocli.judge import metrics as _metrics
from hydrocli.run import provenance
from hydrocli.storage import store
from hydrocli.backends.factory import DIVERGENCE_FACTOR, make as make_backend  # noqa: F401 (re-export)
from hydrocli.config import ConfigError, ExperimentConfig
from hydrocli.model.controllers import REGISTRY
from hydrocli.run.engine import BLOCK, COMPLETE, FAILED, INTERRUPTED, LoopResult, interrupt_text, one_line, run_loop, \
    signal_specs
from hydrocli.run.interrupt import Guard, Interrupted
from hydrocli.model.params import PlantParams
from hydrocli.model.plants.state import N_STATE, X
from hydrocli.model.plants.operating_point import operating_point
from hydrocli.model.references import Reference
from hydrocli.storage.stream import FileSink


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
                x0[X.x1] = P.x_s + P.F_offset / P.k
            else:
                x0[X.x1] = min(0.0, P.x_s)
        return x0
    x0[X.x1], x0[X.x2], x0[X.PL], x0[X.xv] = init.position, init.velocity, init.load_pressure, init.valve_position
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
    ref: Reference
    ref_unit: str

    def reference_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(r, r') at the times t [s] (the engine asks one block at a time)."""
        return self.ref.evaluate(t)


def build(cfg: ExperimentConfig) -> Experiment:
    lifecycle.resume_when_numba_compiles()  # (a CLI process, collector paused: hydrocli.run.lifecycle)
    P = cfg.plant.parameters()
    T = cfg.T
    backend = make_backend(cfg, P, initial_state(cfg, P))
    ctl_cls = REGISTRY[cfg.controller.type]
    try:
        controller = ctl_cls(cfg.controller, P, T, cfg.reference.quantity)
    except ValueError as exc:
        raise ConfigError(f"controller: {exc}") from None
    ref = reference(cfg)
    loop = controller.closed_loop(ref, cfg.n_ticks, cfg.substeps, cfg.command_limit)
    if loop is not None:  # controller.timing: continuous
        backend.close_loop(loop)
    return Experiment(cfg, P, backend, controller, ref, ref.unit)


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
    verdict: str = "stable"          # hydrocli.judge.verdict.VERDICTS
    verdict_reason: str = ""
    #: '' or one line: the runs folder could not take the run, and ``path`` is where it went
    stored_instead: str = ""
    #: '' or one line: storing failed everywhere; ``path`` holds what was stored (reads crashed)
    storage_failed: str = ""
    #: a signal that arrived after the run was stored complete ('' if none): exit 130 anyway
    late_signal: str = ""
    #: the root attributes written into the final file (status and reason as stored)
    attrs: dict | None = None
    #: CPU time of the loop's thread while the loop ran [s] (the writer thread's appends apart)
    loop_cpu_s: float = 0.0
    #: the plant parameters stored (name -> value, SI), as /plant_params holds them
    params: dict | None = None


#: metrics read back at most this many of the last ticks of a run (bounded memory for any
#: duration: 2^18 ticks = 262 s at 1 kHz); a longer run's metrics window is its tail
METRICS_MAX_TICKS = 2 ** 18


def simulate(cfg: ExperimentConfig, progress: Callable[[int], None] | None = None,
             block: int = BLOCK) -> LoopResult:
    """Run the loop in memory (no store): for tests, benchmarks and sweeps.  ``block`` is the
    log block length; the rows are the same, bit for bit, whatever it is."""
    ex = build(cfg)
    return run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit,
                    ex.ref_unit, block=block, progress=progress)


#: the log block of a simulated run streamed to its file [ticks]: four chunks, so a 10-s run is
#: one append (a rig keeps engine.BLOCK: it hands its rows over once a second anyway); a crash
#: keeps every whole block handed over (the engine also hands over once a second of wall time)
SIM_BLOCK = 4 * BLOCK


def execute(cfg: ExperimentConfig, root: Path, progress: Callable[[int], None] | None = None,
            source: provenance.Source | None = None, extra_attrs: dict | None = None,
            block: int | None = None, config_text: str | None = None) -> Outcome:
    """Build, run and store one experiment, streaming its rows to ``root/<run_id>/run.h5``.

    Nothing touches the disk before the config is valid and the parts are built.  The run
    folder appears (renamed from a hidden staging folder) holding its start sidecar and, on
    a rig, a file whose status is ``running`` (a simulation makes that file lazily, at its
    first hand-over before its end: a short one writes only its final file); the rows
    follow block by block; at the end the metrics are computed from
    the file and the final file replaces it.  Ctrl-C or SIGTERM at any moment stores the run
    as ``interrupted`` with its rows, or, before the first tick, leaves nothing and raises
    ``Interrupted``.  When the runs folder cannot take the run (read-only, full disk, a
    file-size limit) it goes to ``store.fallback_root()`` and ``Outcome.stored_instead``
    says so.  ``extra_attrs`` are merged into the root attributes (a sweep stores ``sweep``,
    ``sweep_point`` and ``overrides`` there).  ``config_text``: ``cfg.resolved_yaml()``, when the
    caller made it already (a sweep's parent, with the point's key), else it is made here.
    """
    try:
        ex = build(cfg)
    except MemoryError:
        raise ConfigError("out of memory while building the experiment") from None
    specs = signal_specs(ex.backend, ex.controller, ex.ref_unit)
    pp = provenance.plant_params(ex.params, cfg)  # overridden parameters carry source "override"
    # provenance (overrides, source file, argv, git, host, packages), then a sweep's own attributes
    extra_attrs = {**provenance.attrs(cfg, source), **(extra_attrs or {})}
    with Guard() as guard:
        with guard.hold():
            writer, stored_instead = _open_run(root, cfg, specs, pp, extra_attrs, config_text)
            interrupted_early = guard.take()
            if interrupted_early:  # nothing ran: leave nothing
                writer.discard()
                raise Interrupted(interrupted_early)
        try:
            return _run_and_store(cfg, ex, writer, specs, guard, progress, block, stored_instead)
        except KeyboardInterrupt:  # a signal before the loop's own ways out took over: nothing ran
            with guard.hold():
                if writer.owned and writer.rows == 0:
                    writer.discard()
            raise


def _start_attrs(cfg: ExperimentConfig, run_id: str, text: str | None = None) -> dict:
    if text is None:
        text = cfg.resolved_yaml()  # (once: cfg.sha256() is the hash of this text)
    attrs = {
        "run_id": run_id, "name": cfg.name, "kind": "sim" if cfg.backend.type == "sim" else "rig",
        "created": store.utc_now_iso(), "config": text,
        "config_sha256": hashlib.sha256(text.encode()).hexdigest(), "seed": cfg.seed, "backend": cfg.backend.type,
        "duration_s": cfg.duration, "rate_Hz": cfg.rate, "ticks_planned": cfg.n_ticks,
        "plant_model": cfg.plant.model, "controller": cfg.controller.type,
        "reference_quantity": cfg.reference.quantity,
        "numpy_version": np.__version__, "numba_version": _numba_version(),
    }
    return attrs


def _open_run(root: Path, cfg: ExperimentConfig, specs, pp, extra: dict,
              text: str | None = None) -> tuple[store.RunWriter, str]:
    """The run's writer, in ``root`` or, if root cannot take it, in the fallback folder."""
    try:
        return _new_writer(root, cfg, specs, pp, extra, text), ""
    except store.StoreUnwritable as exc:
        why = str(exc)
    except OSError as exc:
        why = f"--runs-dir {root}: cannot write a run file in it ({store.os_reason(exc)})"
    try:
        return _new_writer(store.fallback_root(), cfg, specs, pp, extra, text), why
    except (OSError, store.StoreError) as exc:
        raise store.StoreUnwritable(f"{why}; the fallback folder {store.fallback_root()} failed too ({exc})") from None


def _new_writer(root: Path, cfg: ExperimentConfig, specs, pp, extra: dict, text: str | None = None
                ) -> store.RunWriter:
    for _ in range(100):
        run_id, staging = store.stage(root, cfg.name)
        try:
            writer = store.RunWriter(staging, {**_start_attrs(cfg, run_id, text), **extra}, specs, pp,
                                     tables=provenance.tables(cfg), compress=cfg.n_ticks > METRICS_MAX_TICKS,
                                     durable=cfg.backend.type != "sim", keep=METRICS_MAX_TICKS,
                                     lazy=cfg.backend.type == "sim")  # a rig's file from its first second
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        if (root / run_id).exists():  # another process took this id in the same millisecond
            writer.discard()
            continue
        try:
            writer.moved(store.publish(staging, run_id))
        except store.StoreUnwritable:
            writer.discard()
            if (root / run_id).exists():  # lost the race for the id between the check and the rename
                continue
            raise
        except BaseException:
            writer.discard()
            raise
        return writer
    raise store.StoreUnwritable(f"--runs-dir {root}: no free run id for {cfg.name!r} after 100 tries")


def _run_and_store(cfg, ex: Experiment, writer: store.RunWriter, specs, guard: Guard, progress, block: int,
                   stored_instead: str) -> Outcome:
    n, T = cfg.n_ticks, cfg.T
    if block is None:
        block = SIM_BLOCK if cfg.backend.type == "sim" else BLOCK
    B = max(1, min(int(block), n))
    c0 = time.thread_time()
    sink = None
    try:
        sink = FileSink(writer, len(specs), B, threaded=cfg.backend.type != "sim")  # a rig: h5py off the loop thread
        res = run_loop(ex.backend, ex.controller, ex.reference_at, n, T, cfg.command_limit, ex.ref_unit,
                       sink=sink, block=B, progress=progress, guard=guard)
    except BaseException as exc:  # run_loop ends every way itself; this is the last line of defence
        with guard.hold():
            _safe_stop(ex.backend)
            if sink is None:  # before the loop: nothing ran, leave nothing
                writer.discard()
                raise
            way = getattr(exc, "way_out", "sigint") if isinstance(exc, KeyboardInterrupt) else "exception"
            res = LoopResult([s[0] for s in specs], [s[1] for s in specs], [s[2] for s in specs], None,
                             INTERRUPTED if isinstance(exc, KeyboardInterrupt) else FAILED,
                             f"{type(exc).__name__}: {one_line(exc)}", 0, way)
    # from the end of the loop on, a signal never escapes half-way: it is held, and read where it
    # decides the run's status (after the loop, after the metrics, before status is written)
    with guard.hold():
        loop_cpu = time.thread_time() - c0
        lifecycle.resume()  # (the CLI paused the collector through start-up and the loop: hydrocli.run.lifecycle)
        sink.close()
        writer = sink.writer  # the fallback's, if the runs folder failed during the run
        if res.status == INTERRUPTED and writer.rows == 0:  # interrupted before the first tick: leave nothing
            writer.discard()
            raise Interrupted(res.way_out)
        if sink.moved_from is not None and not stored_instead:
            stored_instead = f"storing in {sink.moved_from} failed ({sink.storage_error})"
        status, reason, way = res.status, res.reason, res.way_out
        if sink.error is not None and "StorageError" not in reason:  # the writer failed after the last hand-over
            lost = f"StorageError: storing the run failed ({one_line(sink.error)}); {writer.rows} of " \
                   f"{res.ticks_done} ticks stored"
            status, way, reason = FAILED, "exception", (f"{reason}; {lost}" if reason else lost)
        late = guard.take()
        if late and status == COMPLETE:  # a signal between the last tick and here
            status, way = INTERRUPTED, late
            reason = f"{interrupt_text(late)} after the last tick (all {writer.rows} ticks ran)"
        writer.close_stream()
        mets, stability, note, verdict = {}, "unknown: metrics not computed", "", None
        try:
            mets, verdict, note = _metrics_from_file(writer, cfg, status, reason)
            stability = verdict.summary()
        except KeyboardInterrupt as exc:
            if status == COMPLETE:
                status, way = INTERRUPTED, getattr(exc, "way_out", "sigint")
                reason = f"{interrupt_text(way)} while the metrics were computed (all {writer.rows} ticks ran)"
        except Exception as exc:  # noqa: BLE001 - a metric bug must not cost the run
            stability = f"unknown: metrics failed ({type(exc).__name__}: {one_line(exc)})"
        late = guard.take()
        if late and status == COMPLETE:  # a signal while the metrics were computed (held, not raised)
            status, way = INTERRUPTED, late
            reason = f"{interrupt_text(way)} while the metrics were computed (all {writer.rows} ticks ran)"
        attrs = {**writer.attrs, "reason": reason, "way_out": way, "ticks": writer.rows, "stability": stability,
                 "metrics_window": note or "t >= metrics.settle_time", "status": status}
        if verdict is not None:
            attrs.update(verdict=verdict.verdict, verdict_reason=verdict.reason)
        try:  # issue 6 (rig): a backend's own root attributes (daq: timing mode, real-time set-up, safe output)
            attrs.update(getattr(ex.backend, "run_attrs", dict)())
        except Exception as exc:  # noqa: BLE001 - an attribute must not cost the run
            attrs["backend_attrs_error"] = f"{type(exc).__name__}: {one_line(exc)}"
        final = {"status": status, "reason": reason}

        def last_word():
            late = guard.take()
            if late and final["status"] == COMPLETE:
                final["status"] = INTERRUPTED
                final["reason"] = f"{interrupt_text(late)} while the run was stored (all {writer.rows} ticks ran)"
            return final["status"], final["reason"]

        storage_failed, late_signal = "", ""
        try:
            path = writer.finish(attrs, mets, last_word)
        except OSError as exc:
            first = f"{writer.dir}: {store.os_reason(exc)}"
            path, why = _finish_elsewhere(writer, attrs, mets, last_word)
            if why is None:
                stored_instead = stored_instead or f"storing in {writer.dir} failed ({first})"
                shutil.rmtree(writer.dir, ignore_errors=True)
            else:
                kept = f"the rows stored so far are in {path}" if path.is_file() else \
                    f"no rows were stored (they came in one hand-over at the end; {writer.dir} reads crashed)"
                storage_failed = f"storing the run failed ({first}; in {store.fallback_root()}: {why}); {kept}"
                writer.release()
        late_signal = guard.take() or ""
        status, reason = final["status"], final["reason"]
        return Outcome(path.parent.name, path, status, reason, mets, res, stability, note,
                       verdict.verdict if verdict is not None else "unknown",
                       verdict.reason if verdict is not None else stability,
                       stored_instead=stored_instead, storage_failed=storage_failed, late_signal=late_signal,
                       attrs={**attrs, "status": status, "reason": reason,
                              "signals_sha256": writer.signals_sha256},
                       loop_cpu_s=loop_cpu, params={k: float(v) for k, (v, _) in writer.plant_params.items()})


def _finish_elsewhere(writer: store.RunWriter, attrs, mets, last_word) -> tuple[Path, str | None]:
    """The final file in a fresh folder under the fallback root: (its path, None), or (the
    run's own streamed file, why the fallback failed too)."""
    try:
        rid, staging = store.stage(store.fallback_root(), "", run_id=writer.dir.name)
    except (OSError, store.StoreError) as exc:
        return writer.path, str(exc)
    try:
        writer.finish(attrs, mets, last_word, dest_dir=staging)
        return store.publish(staging, rid) / store.FILENAME, None
    except (OSError, store.StoreError) as exc:
        shutil.rmtree(staging, ignore_errors=True)
        return writer.path, store.os_reason(exc) if isinstance(exc, OSError) else str(exc)


def _metrics_from_file(writer: store.RunWriter, cfg: ExperimentConfig, status: str, reason: str):
    """(metrics, verdict, window note) from the stored rows: the last METRICS_MAX_TICKS at most
    (read back once; when that is every row, the final file is written from them)."""
    rows = writer.rows
    a, sig = writer.tail(METRICS_MAX_TICKS)
    mets, verdict = _metrics.judge(sig, cfg, status, reason)
    note = _metrics.window_note(cfg, rows * cfg.T)
    if a:
        tail = f"the last {rows - a} ticks (t >= {a * cfg.T:g} s; metrics read a bounded tail of a long run)"
        note = f"{note}; {tail}" if note else f"t >= metrics.settle_time within {tail}"
    return mets, verdict, note


def _safe_stop(backend) -> None:
    try:
        backend.stop()
    except BaseException:  # noqa: BLE001 - the run ends anyway
        pass


def _numba_version() -> str:
    import numba

    return numba.__version__


__all__ = ["build", "execute", "simulate", "Experiment", "Outcome", "COMPLETE"]
