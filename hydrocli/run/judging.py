"""The judge step of a run: its metrics and verdict (hydrocli.judge) from the rows stored.

``judge`` reads back the last ``runfile.METRICS_MAX_TICKS`` rows at most (once; when that is
every row, the final file is written from them) and computes the metrics and the verdict
over the metrics window.  ``judge_run`` is the step as the pipeline runs it: a metric that
fails costs the metrics, never the run, and a signal while they are computed makes a
complete run interrupted.
"""

from __future__ import annotations

from dataclasses import dataclass

from hydrocli.config import ExperimentConfig
from hydrocli.judge import metrics as _metrics
from hydrocli.judge.verdict import Verdict
from hydrocli.run import runfile
from hydrocli.run.engine import COMPLETE, INTERRUPTED, interrupt_text, one_line
from hydrocli.run.interrupt import Guard
from hydrocli import storage


def judge(writer: storage.RunWriter, cfg: ExperimentConfig, status: str, reason: str):
    """(metrics, verdict, window note) from the stored rows: the last METRICS_MAX_TICKS at most."""
    rows = writer.rows
    a, sig = writer.tail(runfile.METRICS_MAX_TICKS)
    mets, verdict = _metrics.judge(sig, cfg, status, reason)
    note = _metrics.window_note(cfg, rows * cfg.T)
    if a:
        tail = f"the last {rows - a} ticks (t >= {a * cfg.T:g} s; metrics read a bounded tail of a long run)"
        note = f"{note}; {tail}" if note else f"t >= metrics.settle_time within {tail}"
    return mets, verdict, note


@dataclass
class Judgement:
    metrics: dict
    verdict: Verdict | None
    #: the verdict's summary, or 'unknown: ...' when the metrics were not computed
    stability: str
    window_note: str
    #: the run's status, reason and way out after the step (a signal may have made it interrupted)
    status: str
    reason: str
    way_out: str


def judge_run(writer: storage.RunWriter, cfg: ExperimentConfig, status: str, reason: str, way: str,
              guard: Guard) -> Judgement:
    """The judge step, with signals held by ``guard`` (read here, not raised)."""
    mets, stability, note, verdict = {}, "unknown: metrics not computed", "", None
    try:
        mets, verdict, note = judge(writer, cfg, status, reason)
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
    return Judgement(mets, verdict, stability, note, status, reason, way)


__all__ = ["judge", "judge_run", "Judgement"]
