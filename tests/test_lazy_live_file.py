"""The streamed live file is made lazily (issue 8): a short simulation, whose rows come in one
hand-over at its end, writes only its final file; a run killed before its first hand-over
(so with no file at all) still reads ``crashed`` in ``list``, ``show`` and ``watch``, with
its config and provenance, from the start sidecar (``storage.START``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from typer.testing import CliRunner

from conftest import OPEN_LOOP_SINE, ROOT, short
from hydrocli.backends import registry
from hydrocli.run import judging, runner
from hydrocli import storage
from hydrocli.cli import app
from hydrocli.config import load_config


def _count_creates(monkeypatch) -> list:
    made = []
    create = storage.RunWriter._create

    def counted(self):
        made.append(self.path)
        return create(self)

    monkeypatch.setattr(storage.RunWriter, "_create", counted)
    return made


def test_a_short_sim_run_writes_only_its_final_file(tmp_path, monkeypatch):
    made = _count_creates(monkeypatch)
    cfg = load_config(OPEN_LOOP_SINE)  # the 10-s preset: 10 000 ticks, within one hand-over of the sim traits
    assert cfg.n_ticks <= registry.traits("sim").block
    out = runner.execute(cfg, tmp_path)
    assert made == []  # no streamed (SWMR) file at all
    assert out.status == "complete"
    assert sorted(os.listdir(out.path.parent)) == ["run.h5"]  # the sidecar and the lock are gone
    sig, units, attrs = storage.load_signals(out.path)
    assert sig["t"].size == 10_000 and attrs["status"] == "complete" and attrs["ticks"] == 10_000
    assert units["position"] == "m"
    # the same rows as a run that streams block by block (four hand-overs: the file is made once)
    out2 = runner.execute(cfg, tmp_path, block=4096)
    assert len(made) == 1 and made[0].parent.name == out2.run_id
    assert storage.load_signals(out2.path)[2]["signals_sha256"] == attrs["signals_sha256"]


@pytest.mark.slow
def test_a_run_killed_before_its_first_hand_over_reads_crashed(tmp_path):
    runs = tmp_path / "runs"
    # a real runner process that stops in its first tick's progress call (before any rows are
    # handed over) and says so; then SIGKILL, as tests/test_crash.py does
    script = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from hydrocli.run import runner
        from hydrocli.config import load_config
        def progress(k):
            print("ticking", flush=True)
            time.sleep(600)
        runner.execute(load_config({str(OPEN_LOOP_SINE)!r}), Path({str(runs)!r}), progress=progress)
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, cwd=ROOT)
    try:
        assert p.stdout.readline().strip() == "ticking", p.stderr.read()
        (run,) = [d for d in runs.iterdir() if not d.name.startswith(".")]
        assert sorted(os.listdir(run)) == sorted([storage.START, storage.LOCKNAME])  # no run.h5 yet
        # while it runs: running, 0 ticks, in list, show and watch
        listed = CliRunner().invoke(app, ["list", "--runs-dir", str(runs), "--json"])
        assert listed.exit_code == 0, listed.output
        (row,) = json.loads(listed.stdout) if isinstance(json.loads(listed.stdout), list) \
            else json.loads(listed.stdout)["runs"]
        assert row["status"] == "running"
        w = CliRunner().invoke(app, ["watch", run.name, "--runs-dir", str(runs), "--timeout", "0.2",
                                     "--interval", "0.1"])
        assert w.exit_code == 124 and "running" in w.stdout and "0 ticks" in w.stdout, w.output  # (still running)
        p.send_signal(signal.SIGKILL)
    finally:
        if p.poll() is None:
            p.kill()
        p.wait()
        p.stdout.close()
        p.stderr.close()
    assert p.returncode == -signal.SIGKILL
    info = storage.info(runs, run.name)
    assert info.attrs["status"] == "crashed" and info.attrs["ticks"] == 0 and info.metrics == {}
    assert info.attrs["ticks_planned"] == 10_000 and info.attrs["name"] == "ch2_open_loop_sine"
    listed = CliRunner().invoke(app, ["list", "--runs-dir", str(runs)])
    assert listed.exit_code == 0 and "crashed" in listed.stdout and "complete" not in listed.stdout
    shown = CliRunner().invoke(app, ["show", run.name, "--runs-dir", str(runs), "--params"])
    assert shown.exit_code == 0, shown.output
    assert "crashed" in shown.stdout and "ticks" in shown.stdout and "0 of 10000" in shown.stdout
    assert "config_sha256" in shown.stdout and "hydroservo_version" in shown.stdout
    assert "controller:" in shown.stdout  # the resolved config
    assert "A_p" in shown.stdout or "plant parameters:" in shown.stdout
    doc = json.loads(CliRunner().invoke(app, ["show", run.name, "--runs-dir", str(runs), "--json"]).stdout)
    assert doc["attrs"]["status"] == "crashed" and doc["plant_params"]
    assert doc["attrs"]["config_sha256"] == info.attrs["config_sha256"]
    w = CliRunner().invoke(app, ["watch", run.name, "--runs-dir", str(runs), "--timeout", "5"])
    assert w.exit_code == 1 and "crashed" in w.stdout
    # a reader that wants rows gets one line, not a traceback
    with pytest.raises(storage.StoreError, match="no rows"):
        storage.load_signals(run / storage.FILENAME)


def test_a_short_run_that_fails_is_stored_failed_with_its_rows(tmp_path, monkeypatch):
    """A fault before the end: the rows so far come in the engine's last hand-over; the run is
    stored failed with them (its file made for that hand-over, as any before the end)."""
    from hydrocli.backends import BackendFault
    from hydrocli.backends.sim import SimBackend

    adv = SimBackend.advance
    calls = [0]

    def faulty(self):
        calls[0] += 1
        if calls[0] == 2500:
            raise BackendFault("pump tripped")
        return adv(self)

    monkeypatch.setattr(SimBackend, "advance", faulty)
    out = runner.execute(short(OPEN_LOOP_SINE, 5.0), tmp_path)
    assert out.status == "failed" and "pump tripped" in out.reason
    sig, _, attrs = storage.load_signals(out.path)
    assert sig["t"].size == 2499 and attrs["ticks"] == 2499 and attrs["status"] == "failed"
    assert sorted(os.listdir(out.path.parent)) == ["run.h5"]


@pytest.mark.parametrize("exc", [KeyboardInterrupt, RuntimeError])
def test_a_short_run_whose_metrics_never_read_its_rows_keeps_them(tmp_path, monkeypatch, exc):
    """Ctrl-C (or a bug) before the metrics read the rows: the rows exist only in memory (no
    live file was made), and the final file is still written from them."""
    def broken(*a, **k):
        raise exc("in the metrics")

    monkeypatch.setattr(judging, "judge", broken)
    out = runner.execute(short(OPEN_LOOP_SINE, 0.5), tmp_path)
    assert out.status == ("interrupted" if exc is KeyboardInterrupt else "complete")
    sig, _, attrs = storage.load_signals(out.path)
    assert sig["t"].size == 500 and attrs["ticks"] == 500 and attrs["status"] == out.status
    assert sorted(os.listdir(out.path.parent)) == ["run.h5"]
