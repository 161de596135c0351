"""The open step of a run: its run file (``storage.RunWriter``) and the sink the loop hands rows to.

``open_run`` stages a fresh run id in the runs folder (or, when that cannot take the run,
in ``storage.fallback_root()``), writes the start attributes and publishes the folder; the
backend's traits (hydrocli.backends.registry.Traits) say whether the streamed file is
fsynced at every hand-over (``durable``) and made only at the first hand-over before the
end (``lazy``).  ``open_sink`` is the hand-over itself (hydrocli.storage.stream.FileSink),
on the loop thread or a writer thread as the traits' ``sink`` says.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np

from hydrocli.backends import registry
from hydrocli.config import ExperimentConfig
from hydrocli.run import provenance
from hydrocli import storage

#: metrics read back at most this many of the last ticks of a run (bounded memory for any
#: duration: 2^18 ticks = 262 s at 1 kHz); a longer run's metrics window is its tail, and its
#: file is compressed
METRICS_MAX_TICKS = 2 ** 18


def start_attrs(cfg: ExperimentConfig, traits: registry.Traits, run_id: str, text: str | None = None) -> dict:
    """The run file's root attributes at the start.  ``text``: ``cfg.resolved_yaml()``, when the
    caller made it already."""
    import numba  # (here, not at the top: a sweep's parent imports this module and never runs a kernel)

    if text is None:
        text = cfg.resolved_yaml()  # (once: cfg.sha256() is the hash of this text)
    return {
        "run_id": run_id, "name": cfg.name, "kind": traits.run_kind,
        "created": storage.utc_now_iso(), "config": text,
        "config_sha256": hashlib.sha256(text.encode()).hexdigest(), "seed": cfg.seed, "backend": cfg.backend.type,
        "duration_s": cfg.duration, "rate_Hz": cfg.rate, "ticks_planned": cfg.n_ticks,
        "plant_model": cfg.plant.model, "controller": cfg.controller.type,
        "reference_quantity": cfg.reference.quantity,
        "numpy_version": np.__version__, "numba_version": numba.__version__,
    }


def open_run(root: Path, cfg: ExperimentConfig, traits: registry.Traits, specs, pp, extra: dict,
             text: str | None = None, on_store=None) -> tuple[storage.RunWriter, str]:
    """(the run's writer, '') in ``root`` or, if root cannot take it, (the writer in the fallback
    folder, why root could not); ``on_store(run_id)`` is called before the folder is published."""
    try:
        return _new_writer(root, cfg, traits, specs, pp, extra, text, on_store), ""
    except storage.StoreUnwritable as exc:
        why = str(exc)
    except OSError as exc:
        why = f"--runs-dir {root}: cannot write a run file in it ({storage.os_reason(exc)})"
    try:
        return _new_writer(storage.fallback_root(), cfg, traits, specs, pp, extra, text, on_store), why
    except (OSError, storage.StoreError) as exc:
        raise storage.StoreUnwritable(f"{why}; the fallback folder {storage.fallback_root()} failed too ({exc})") from None


def _new_writer(root: Path, cfg: ExperimentConfig, traits: registry.Traits, specs, pp, extra: dict,
                text: str | None = None, on_store=None) -> storage.RunWriter:
    for _ in range(100):
        run_id, staging = storage.stage(root, cfg.name)
        try:
            writer = storage.RunWriter(staging, {**start_attrs(cfg, traits, run_id, text), **extra}, specs, pp,
                                     tables=provenance.tables(cfg), compress=cfg.n_ticks > METRICS_MAX_TICKS,
                                     durable=traits.durable, keep=METRICS_MAX_TICKS, lazy=traits.lazy)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        if (root / run_id).exists():  # another process took this id in the same millisecond
            writer.discard()
            continue
        try:
            if on_store is not None:
                on_store(run_id)
            writer.moved(storage.publish(staging, run_id))
        except storage.StoreUnwritable:
            writer.discard()
            if (root / run_id).exists():  # lost the race for the id between the check and the rename
                continue
            raise
        except BaseException:
            writer.discard()
            raise
        return writer
    raise storage.StoreUnwritable(f"--runs-dir {root}: no free run id for {cfg.name!r} after 100 tries")


def defer_run(root: Path, cfg: ExperimentConfig, traits: registry.Traits, specs, pp, extra: dict,
              decide, text: str | None = None, on_store=None, provenance_attrs=None) -> storage.DeferredWriter:
    """A writer that holds the run in memory and stores it at its end only if ``decide(final
    attrs)`` says so (hydrocli.storage.deferred); the start attributes that only a stored run
    needs (the config text, and ``provenance_attrs()``: overrides, argv, git, host, packages,
    under ``extra``) are made only for a run that is kept; ``on_store(run_id)`` is called
    before a kept run's folder is published."""
    base = {k: v for k, v in start_attrs(cfg, traits, "", "").items() if k not in ("run_id", "config", "config_sha256")}

    def start(run_id: str) -> dict:
        doc = start_attrs(cfg, traits, run_id, text)
        prov = provenance_attrs() if provenance_attrs is not None else {}
        return {**prov, **extra, "run_id": run_id, "config": doc["config"], "config_sha256": doc["config_sha256"]}

    return storage.DeferredWriter(root, cfg.name, {**base, **extra}, specs, pp, start, decide,
                                  tables=provenance.tables(cfg), keep=METRICS_MAX_TICKS, on_store=on_store)


def open_sink(writer: storage.RunWriter, traits: registry.Traits, n_cols: int, block: int) -> storage.FileSink:
    """The loop's hand-over to ``writer`` in blocks of ``block`` rows of ``n_cols`` signals."""
    return storage.FileSink(writer, n_cols, block, threaded=traits.sink == registry.SINK_THREAD)


__all__ = ["METRICS_MAX_TICKS", "start_attrs", "open_run", "defer_run", "open_sink"]
