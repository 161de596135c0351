"""Real processes, real signals (issues 6 and 11): SIGKILL at a random moment leaves a file that
reads ``crashed`` with every block flushed before the kill; ten runs at once into one folder,
some killed at random, never leave anything that reads ``complete`` when it is not; Ctrl-C or
SIGTERM at a random moment gives one line, exit 130, and an ``interrupted`` run or nothing."""

from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import OPEN_LOOP_SINE, ROOT, short
from hydrocli import storage
from hydrocli.cli import app

pytestmark = [pytest.mark.slow,  # real processes killed at random moments
              pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")]


def _spawn(runs, *overrides):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "hydrocli", "run", str(OPEN_LOOP_SINE), *overrides,
                             "--runs-dir", str(runs)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, cwd=ROOT)


def _visible_runs(runs):
    return sorted(d for d in runs.iterdir() if not d.name.startswith(".")) if runs.is_dir() else []


def test_sigkill_mid_run_leaves_a_crashed_file_with_the_flushed_blocks(tmp_path):
    runs = tmp_path / "runs"
    p = _spawn(runs, "duration=600")
    seen = 0
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:  # wait until a reader sees rows, then kill at once
            found = _visible_runs(runs)
            if found:
                try:
                    seen = int(storage.info(runs, found[0].name).attrs["ticks"])
                except (storage.StoreError, OSError, KeyError):
                    seen = 0
                if seen >= 2 * 4096:
                    break
            time.sleep(0.02)
        p.send_signal(signal.SIGKILL)
    finally:
        p.wait()
    assert seen >= 2 * 4096, "the run never showed its rows"
    (run,) = _visible_runs(runs)
    info = storage.info(runs, run.name)
    assert info.attrs["status"] == "crashed"
    sig, _, attrs = storage.load_signals(run / "run.h5")
    n = sig["t"].size
    assert n >= seen and n % 4096 == 0 and n < 600_000  # every block flushed before the kill
    assert np.array_equal(sig["t"], np.arange(n) * 1e-3) and np.isfinite(sig["position"]).all()
    listed = CliRunner().invoke(app, ["list", "--runs-dir", str(runs)])
    assert "crashed" in listed.stdout and "complete" not in listed.stdout


def test_a_sigkilled_run_opens_with_plain_h5py_and_xarray_after_list(tmp_path):
    """The file a SIGKILLed writer leaves is marked open for writing (plain h5py refuses it);
    ``hydroservo list`` closes it: then h5py and xarray (h5netcdf) open it as any file, with
    every row stored before the kill, and its status is crashed."""
    runs = tmp_path / "runs"
    p = _spawn(runs, "duration=600")
    seen = 0
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline:
            files = list(runs.glob("*/run.h5")) if runs.is_dir() else []
            if files:
                try:
                    with h5py.File(files[0], "r", swmr=True, locking=False) as f:
                        seen = f["signals/t"].shape[0]
                except (OSError, KeyError):
                    seen = 0
                if seen >= 3 * 4096:
                    break
            time.sleep(0.02)
        p.send_signal(signal.SIGKILL)
    finally:
        p.wait()
    assert seen >= 3 * 4096, "the run never showed its rows"
    (run,) = _visible_runs(runs)
    path = run / "run.h5"
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    with h5py.File(path, "r", swmr=True, locking=False) as f:  # what was stored before the kill
        n = min(ds.shape[0] for ds in f["signals"].values())
        stored = {k: ds[:n] for k, ds in f["signals"].items()}
    assert n >= seen

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    listed = subprocess.run([sys.executable, "-m", "hydrocli", "list", "--runs-dir", str(runs)], env=env, cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert listed.returncode == 0, listed.stderr
    assert run.name in listed.stdout and "crashed" in listed.stdout

    with h5py.File(path) as f:  # plain h5py: no swmr, default locking
        assert f.attrs["status"] == "crashed" and int(f.attrs["ticks"]) == n
        assert sorted(f["signals"]) == sorted(stored)
        for k, v in stored.items():
            assert f["signals"][k][()].tobytes() == v.tobytes(), k
    assert storage.list_runs(runs)[0].status == "crashed"
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    with xr.open_dataset(path, engine="h5netcdf", group="signals") as ds:
        assert ds.sizes["t"] == n
        assert np.array_equal(ds["t"].values, stored["t"]) and np.array_equal(ds["position"].values, stored["position"])
    with xr.open_dataset(path, engine="h5netcdf") as root:
        assert root.attrs["status"] == "crashed"


def test_ten_runs_at_once_some_killed_at_random_never_read_complete_when_they_are_not(tmp_path):
    runs = tmp_path / "runs"
    rng = np.random.default_rng(2026)
    procs = [_spawn(runs, "duration=20", f"seed={i}") for i in range(10)]
    kill_at = {i: float(t) for i, t in zip(rng.choice(10, 6, replace=False), rng.uniform(0.3, 4.0, 6))}
    t0 = time.monotonic()
    killed = set()
    while any(p.poll() is None for p in procs) and time.monotonic() - t0 < 120:
        for i, t in kill_at.items():
            if i not in killed and time.monotonic() - t0 >= t:
                if procs[i].poll() is None:
                    procs[i].send_signal(signal.SIGKILL)
                    killed.add(i)
        time.sleep(0.01)
    for p in procs:
        p.wait()
    finished = [i for i, p in enumerate(procs) if p.returncode == 0]
    assert all(p.returncode in (0, -signal.SIGKILL) for p in procs), [p.returncode for p in procs]
    assert len(finished) >= 4
    infos = storage.list_runs(runs)
    by_seed = {}
    for info in infos:
        # (the entry's status: an unreadable folder has no attributes to say it)
        seed = int(info.attrs["seed"]) if "seed" in info.attrs else None
        assert seed not in by_seed, seed
        by_seed[seed] = info
        if info.status == "complete":  # complete means whole
            sig, _, _ = storage.load_signals(info.path)
            assert sig["t"].size == 20_000 == int(info.attrs["ticks"])
            assert info.metrics and "position_p2p" in info.metrics
            assert not storage.writer_alive(info.path.parent)
            # a writer that ended by itself took its lock file away; one killed after its complete
            # file was committed (the microseconds before the lock file goes) leaves it, unheld
            if procs[seed].returncode == 0:
                assert not (info.path.parent / storage.LOCKNAME).exists(), seed
        else:
            assert info.status == info.attrs["status"] == "crashed", (info.status, info.problem)
            assert seed in killed
    for i in finished:  # every process that ended by itself stored its run, complete
        assert by_seed[i].status == "complete", (i, by_seed[i].status)
    assert len({i.run_id for i in infos}) == len(infos)


def _catches_sigterm(pid: int) -> bool:
    """True once the process has a handler for SIGTERM (Linux /proc; else assume so)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("SigCgt:"):
                    return bool(int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)))
    except OSError:
        return True
    return False


@pytest.mark.parametrize("trial", range(4))
def test_ctrl_c_or_sigterm_at_a_random_moment(tmp_path, trial):
    """From start-up (imports, config, building) through the loop to the final write.  The
    clock starts when hydroservo's handler is in place (before that, the interpreter's own
    start-up, Python exits on the signal's default action)."""
    rng = np.random.default_rng(trial)
    runs = tmp_path / "runs"
    sig = (signal.SIGINT, signal.SIGTERM)[trial % 2]
    p = _spawn(runs, "duration=40")
    t0 = time.monotonic()
    while not _catches_sigterm(p.pid) and p.poll() is None and time.monotonic() - t0 < 30:
        time.sleep(0.002)
    time.sleep(float(rng.uniform(0.0, 3.0)))
    if p.poll() is None:
        p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    assert "Traceback" not in err
    found = _visible_runs(runs)
    if p.returncode == 0:  # it had finished before the signal
        assert len(found) == 1 and storage.info(runs, found[0].name).attrs["status"] == "complete"
        return
    assert p.returncode == 130, (p.returncode, err)
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("note:")]
    assert len(lines) == 1 and "interrupted" in lines[0], err
    if not found:  # before anything ran: nothing left, said so
        assert "nothing stored" in lines[0]
        return
    (run,) = found
    status = storage.info(runs, run.name).attrs["status"]
    assert status == "interrupted" or (status == "complete" and "after the run was stored" in lines[0])


def test_a_signal_between_the_run_folder_and_the_loop_leaves_nothing(tmp_path, monkeypatch):
    """The run folder exists before the loop's own ways out take over (the sink is being made):
    a signal there leaves no folder that would read crashed, and says interrupted."""
    from hydrocli.run import runner
    from hydrocli.run.interrupt import Interrupted

    def signalled(*a, **k):
        raise Interrupted("sigterm")

    monkeypatch.setattr(storage, "FileSink", signalled)  # (the open step makes the sink through the face)
    with pytest.raises(Interrupted):
        runner.execute(short(OPEN_LOOP_SINE, 0.2), tmp_path)
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == []


def test_a_real_signal_while_the_metrics_are_computed_is_held_and_the_run_kept(tmp_path, monkeypatch):
    """SIGINT delivered while the metrics run: it is held (never raised half-way), the metrics
    finish, and the run is stored interrupted with every row."""
    from hydrocli.run import judging, runner
    from hydrocli import storage

    metrics = judging.judge

    def with_a_signal(*a, **k):
        os.kill(os.getpid(), signal.SIGINT)
        return metrics(*a, **k)

    monkeypatch.setattr(judging, "judge", with_a_signal)
    out = runner.execute(short(OPEN_LOOP_SINE, 0.3), tmp_path)
    assert out.status == "interrupted" and "while the metrics were computed" in out.reason
    sig, _, attrs = storage.load_signals(out.path)
    assert sig["t"].size == 300 and attrs["status"] == "interrupted"
    assert out.metrics and out.verdict != "unknown"  # the metrics ran to their end


def test_a_writer_killed_between_its_file_image_and_its_attributes_leaves_a_crashed_run(tmp_path):
    """The streamed file is made from a skeleton image, then given the run's attributes, beside
    ``run.h5``; a SIGKILL in between (here: the process ends itself there) must leave a run
    that reads crashed (from its start sidecar), not one with no status (which read as
    unreadable), nor a ``run.h5`` no reader opens."""
    runs = tmp_path / "runs"
    script = f"""
import os
from pathlib import Path
from hydrocli.storage import writer
from hydrocli.config import load_config
from hydrocli.run import runner
writer._set_attrs = lambda *a, **k: os._exit(9)
runner.execute(load_config({str(OPEN_LOOP_SINE)!r}, ["duration=30"]), Path({str(runs)!r}))
"""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", script], env=env, cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 9, p.stderr
    (run,) = _visible_runs(runs)
    assert not (run / "run.h5").exists() and [p for p in os.listdir(run) if p.endswith(".tmp")]
    info = storage.info(runs, run.name)
    assert info.attrs["status"] == "crashed" and int(info.attrs["ticks"]) == 0
    (entry,) = storage.list_runs(runs)
    assert entry.status == "crashed"
    with pytest.raises(storage.StoreError, match="stored no rows .crashed before its first hand-over"):
        storage.load_signals(run / "run.h5")
    # watch says so too, at once (it used to retry, then call it not a readable run)
    watch = importlib.import_module("hydrocli.cli.watch").watch  # (hydrocli.cli.watch the attribute is the command)
    lines = []
    snap = watch(run / "run.h5", lines.append, interval=0.01, timeout=5.0)
    assert snap.status == "crashed" and snap.rows == 0 and lines[-1].startswith("crashed")


def test_a_signal_inside_a_finalizer_is_held_not_raised_where_python_would_drop_it():
    """A Ctrl-C that lands while an object's ``__del__`` runs (llvmlite frees its LLVM objects
    so, numba's event hooks inside) would be printed as "Exception ignored in ..." with a
    traceback and lost: the run's handler holds it for the next safe point instead; outside a
    finalizer it raises."""
    import gc

    from hydrocli.run.interrupt import Guard, Interrupted

    g = Guard()
    got = []

    def deep(n):
        if n:
            return deep(n - 1)
        try:
            g._handler(signal.SIGINT, sys._getframe())
            got.append("held")
        except Interrupted as exc:
            got.append(f"raised {exc}")

    class Freed:
        def __del__(self):
            deep(5)  # (the handler runs a few frames below the finalizer, as in numba's hooks)

    Freed()
    gc.collect()
    assert got == ["held"] and g.pending == "sigint"
    g.pending = None
    deep(5)
    assert got == ["held", "raised sigint"]
