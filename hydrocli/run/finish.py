"""The finish step of a run: its final status, the final file published, the runs index.

After the loop, ``settle`` decides the status from the loop's result, the sink (a storage
error after the last hand-over fails the run, keeping its rows) and a signal held since
the last tick; ``final_attrs`` are the root attributes of the final file (with the
verdict and the backend's own, e.g. a rig's timing mode); ``store`` writes the final file
in place of the streamed one (or, when the run's folder fails now, in a fresh folder under
``storage.fallback_root()``) and gives the ``Outcome``; ``index`` records it in the runs
index that ``hydroservo list`` reads.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from hydrocli.run.engine import COMPLETE, FAILED, INTERRUPTED, LoopResult, interrupt_text, one_line
from hydrocli.run.interrupt import Guard
from hydrocli.run.judging import Judgement
from hydrocli import storage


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
    #: the rows by signal of a run held in memory (``runner.execute(keep=...)``), else None
    signals: dict | None = None

    @property
    def stored(self) -> bool:
        """False for a run held in memory that its keep policy did not store (``path`` is None)."""
        return self.path is not None


def settle(res: LoopResult, sink: storage.FileSink, guard: Guard, stored_instead: str) -> tuple[str, str, str, str]:
    """(status, reason, way out, stored_instead) of a run whose loop ended with ``res`` and whose
    sink is closed (``sink.writer`` the run's writer, the fallback's if the run moved)."""
    writer = sink.writer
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
    return status, reason, way, stored_instead


def final_attrs(writer: storage.RunWriter, backend, j: Judgement) -> dict:
    """The final file's root attributes: the start ones, the end (status, reason, ticks), the
    judgement and the backend's own ``run_attrs()`` if it has them."""
    attrs = {**writer.attrs, "reason": j.reason, "way_out": j.way_out, "ticks": writer.rows,
             "stability": j.stability, "metrics_window": j.window_note or "t >= metrics.settle_time",
             "status": j.status}
    if j.verdict is not None:
        attrs.update(verdict=j.verdict.verdict, verdict_reason=j.verdict.reason)
    try:  # a backend's own root attributes (daq: timing mode, real-time set-up, safe output)
        attrs.update(getattr(backend, "run_attrs", dict)())
    except Exception as exc:  # noqa: BLE001 - an attribute must not cost the run
        attrs["backend_attrs_error"] = f"{type(exc).__name__}: {one_line(exc)}"
    return attrs


def store_run(writer: storage.RunWriter, attrs: dict, j: Judgement, res: LoopResult, guard: Guard,
              stored_instead: str, loop_cpu: float) -> Outcome:
    """Write the final file (a signal up to its last word makes a complete run interrupted) and
    give the run's Outcome."""
    mets = j.metrics
    final = {"status": j.status, "reason": j.reason}

    def last_word():
        late = guard.take()
        if late and final["status"] == COMPLETE:
            final["status"] = INTERRUPTED
            final["reason"] = f"{interrupt_text(late)} while the run was stored (all {writer.rows} ticks ran)"
        return final["status"], final["reason"]

    storage_failed = ""
    try:
        path = writer.finish(attrs, mets, last_word)  # (a deferred run: None when not kept)
        stored_instead = stored_instead or getattr(writer, "stored_instead", "")
    except OSError as exc:
        first = f"{writer.dir}: {storage.os_reason(exc)}"
        path, why = _finish_elsewhere(writer, attrs, mets, last_word)
        if why is None:
            stored_instead = stored_instead or f"storing in {writer.dir} failed ({first})"
            shutil.rmtree(writer.dir, ignore_errors=True)
        else:
            kept = f"the rows stored so far are in {path}" if path.is_file() else \
                f"no rows were stored (they came in one hand-over at the end; {writer.dir} reads crashed)"
            storage_failed = f"storing the run failed ({first}; in {storage.fallback_root()}: {why}); {kept}"
            writer.release()
    late_signal = guard.take() or ""
    status, reason = final["status"], final["reason"]
    verdict = j.verdict
    return Outcome(path.parent.name if path is not None else "", path, status, reason, mets, res, j.stability, j.window_note,
                   verdict.verdict if verdict is not None else "unknown",
                   verdict.reason if verdict is not None else j.stability,
                   stored_instead=stored_instead, storage_failed=storage_failed, late_signal=late_signal,
                   attrs={**attrs, "status": status, "reason": reason, "signals_sha256": writer.signals_sha256},
                   loop_cpu_s=loop_cpu, params={k: float(v) for k, (v, _) in writer.plant_params.items()},
                   signals=getattr(writer, "signals", None))


def _finish_elsewhere(writer: storage.RunWriter, attrs, mets, last_word) -> tuple[Path, str | None]:
    """The final file in a fresh folder under the fallback root: (its path, None), or (the
    run's own streamed file, why the fallback failed too)."""
    try:
        rid, staging = storage.stage(storage.fallback_root(), "", run_id=writer.dir.name)
    except (OSError, storage.StoreError) as exc:
        return writer.path, str(exc)
    try:
        writer.finish(attrs, mets, last_word, dest_dir=staging)
        return storage.publish(staging, rid) / storage.FILENAME, None
    except (OSError, storage.StoreError) as exc:
        shutil.rmtree(staging, ignore_errors=True)
        return writer.path, storage.os_reason(exc) if isinstance(exc, OSError) else str(exc)


def index(out: Outcome) -> None:
    """Record a stored run in its folder's runs index (the next ``hydroservo list`` reads it)."""
    if out.path is None:  # a run its keep policy did not store
        return
    storage.record(out.path.parent, out.attrs, out.metrics, out.params)


__all__ = ["Outcome", "settle", "final_attrs", "store_run", "index"]
