"""From a validated config to a stored run: the pipeline's steps, composed.

``execute(cfg, root)`` runs the steps in turn:

    build   config -> parts: backend (with its traits), controller, reference   hydrocli.run.build
    open    the run file and the sink the loop hands its rows to                 hydrocli.run.runfile
    loop    the fixed-rate loop, streaming block by block                        hydrocli.run.engine
    judge   metrics and verdict from the stored rows                            hydrocli.run.judging
    finish  the final status, the final file published                          hydrocli.run.finish

(and the CLI records the stored run in the runs index, ``finish.index``).  ``simulate(cfg)``
is build and loop alone, in memory.  Nothing touches the disk before the config is valid
and the parts are built; the pipeline never asks which backend it runs, only its traits.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from hydrocli.config import ConfigError, ExperimentConfig
from hydrocli.run import finish, judging, lifecycle, provenance, runfile
from hydrocli.run.build import Experiment, build
from hydrocli.run.engine import BLOCK, FAILED, INTERRUPTED, LoopResult, exc_text, one_line, run_loop, signal_specs
from hydrocli.run.finish import Outcome
from hydrocli.run.interrupt import Guard, Interrupted
from hydrocli import storage


def simulate(cfg: ExperimentConfig, progress: Callable[[int], None] | None = None,
             block: int = BLOCK) -> LoopResult:
    """Run the loop in memory (no store): for tests, benchmarks and sweeps.  ``block`` is the
    log block length; the rows are the same, bit for bit, whatever it is."""
    ex = build(cfg)
    return run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit,
                    ex.ref_unit, block=block, progress=progress)


def execute(cfg: ExperimentConfig, root: Path, progress: Callable[[int], None] | None = None,
            source: provenance.Source | None = None, extra_attrs: dict | None = None,
            block: int | None = None, config_text: str | None = None,
            keep: Callable[[dict], bool] | None = None, on_store: Callable[[str], None] | None = None) -> Outcome:
    """Build, run and store one experiment, streaming its rows to ``root/<run_id>/run.h5``.

    Nothing touches the disk before the config is valid and the parts are built.  The run
    folder appears (renamed from a hidden staging folder) holding its start sidecar and,
    unless the backend's traits say ``lazy``, a file whose status is ``running`` (a lazy
    one, a simulation, makes that file at its first hand-over before its end: a short run
    writes only its final file); the rows follow block by block (``block`` ticks, default
    the traits' own); at the end the metrics are computed from the file and the final file
    replaces it.  Ctrl-C or SIGTERM at any moment stores the run as ``interrupted`` with its
    rows, or, before the first tick, leaves nothing and raises ``Interrupted``.  When the
    runs folder cannot take the run (read-only, full disk, a file-size limit) it goes to
    ``storage.fallback_root()`` and ``Outcome.stored_instead`` says so.  ``extra_attrs`` are
    merged into the root attributes (a sweep stores ``sweep``, ``sweep_point`` and
    ``overrides`` there).  ``config_text``: ``cfg.resolved_yaml()``, when the caller made it
    already (a sweep's parent, with the point's key), else it is made here.

    ``keep(final attrs) -> bool`` (a sweep's keep policy): a simulation whose rows fit in the
    metrics window is held in memory (``runfile.defer_run``) and stored, as the same file it
    would have been, only if ``keep`` says so at its end; otherwise nothing is written and
    ``Outcome.path`` is None.  ``Outcome.signals`` holds the rows of a run held in memory.
    Any other run is stored as usual, whatever ``keep`` says.  ``on_store(run_id)`` is called
    before the run's folder is published (a sweep records its point's run file there first,
    so a kill can never leave a run file it does not know of).
    """
    try:
        ex = build(cfg)
    except MemoryError:
        raise ConfigError("out of memory while building the experiment") from None
    specs = signal_specs(ex.backend, ex.controller, ex.ref_unit)
    pp = provenance.plant_params(ex.params, cfg)  # overridden parameters carry source "override"
    # provenance (overrides, source file, argv, git, host, packages), then a sweep's own attributes
    # (a deferred run makes its provenance only if it is kept)
    deferred = keep is not None and ex.traits.lazy and cfg.n_ticks <= runfile.METRICS_MAX_TICKS
    extra = dict(extra_attrs or {})
    with Guard() as guard:
        with guard.hold():
            if deferred:
                writer, stored_instead = runfile.defer_run(root, cfg, ex.traits, specs, pp, extra, keep,
                                                           config_text, on_store,
                                                           lambda: provenance.attrs(cfg, source)), ""
            else:
                writer, stored_instead = runfile.open_run(root, cfg, ex.traits, specs, pp,
                                                          {**provenance.attrs(cfg, source), **extra}, config_text,
                                                          on_store)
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


def _run_and_store(cfg: ExperimentConfig, ex: Experiment, writer: storage.RunWriter, specs, guard: Guard,
                   progress, block: int | None, stored_instead: str) -> Outcome:
    """The loop, judge and finish steps of an opened run."""
    n, T = cfg.n_ticks, cfg.T
    B = max(1, min(int(block if block is not None else ex.traits.block), n))
    c0 = time.thread_time()
    sink = None
    try:
        sink = runfile.open_sink(writer, ex.traits, len(specs), B)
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
                             exc_text(exc), 0, way)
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
        status, reason, way, stored_instead = finish.settle(res, sink, guard, stored_instead)
        writer.close_stream()
        judgement = judging.judge_run(writer, cfg, status, reason, way, guard)
        attrs = finish.final_attrs(writer, ex.backend, judgement)
        return finish.store_run(writer, attrs, judgement, res, guard, stored_instead, loop_cpu)


def _safe_stop(backend) -> None:
    try:
        backend.stop()
    except BaseException:  # noqa: BLE001 - the run ends anyway
        pass


__all__ = ["execute", "simulate"]
