"""Sweeps under stress: faults are isolated, SIGKILL/Ctrl-C resume is exact, Dask == local pool."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import sweep_faults
from conftest import CONFIGS, REDUCED_OPEN_LOOP, ROOT

from hydrocli import api
from hydrocli import storage

pytestmark = pytest.mark.slow  # sweeps in worker processes, killed and resumed


def _faulty_sweep(tmp_path: Path) -> Path:
    p = tmp_path / "faults.yaml"
    p.write_text(f"""name: faults
config: {REDUCED_OPEN_LOOP}
set: [duration=0.3, metrics.settle_time=0]
points:
  - {{seed: 0}}
  - {{seed: {sweep_faults.RAISE}}}
  - {{seed: {sweep_faults.EXIT}}}
  - {{seed: {sweep_faults.KILL}}}
  - {{seed: {sweep_faults.HANG}}}
  - {{seed: {sweep_faults.WARMUP}, sensors.enabled: true}}
  - {{plant.params.m: 1.0e-6}}
  - {{seed: 1}}
  - {{seed: 2}}
""")
    return p


@pytest.fixture(params=["fork", "fork server"])
def start_method(request):
    """The local pool's workers forked from this process, or from the fork server that
    ``hydroservo sweep`` starts (hydrocli.sweep.server: exit codes come through it)."""
    if request.param == "fork server":
        from hydrocli.sweep import server

        if not server.start():
            pytest.skip("no fork server on this system")
        yield request.param
        server.stop()
    else:
        yield request.param


def test_failures_are_isolated_and_retried(tmp_path, runs_dir, start_method):
    sweep = _faulty_sweep(tmp_path)
    t = api.sweep(sweep, runs_dir=runs_dir, workers=2, timeout=3.0, initializer=sweep_faults.install)
    # (each point shows the value it ran with of the setting it does not set: the base's seed, the base's m)
    diverged = next(r for r in t.rows if r["plant.params.m"] == 1e-6)
    base_m = {r["plant.params.m"] for r in t.rows} - {1e-6}
    assert len(base_m) == 1 and diverged["seed"] == 0
    by = {(r["seed"], None): r for r in t.rows if r is not diverged}
    assert t.exit_code == 3
    raised = by[(sweep_faults.RAISE, None)]
    assert raised["verdict"] == "error" and "RuntimeError: injected fault" in raised["reason"]
    exited = by[(sweep_faults.EXIT, None)]
    assert exited["verdict"] == "worker_died" and "exited with code 7 while running this point" in exited["reason"]
    killed = by[(sweep_faults.KILL, None)]
    assert killed["verdict"] == "worker_died" and "killed by signal SIGKILL" in killed["reason"]
    warm = by[(sweep_faults.WARMUP, None)]  # its own kind of experiment: a warm-up of its own
    assert warm["verdict"] == "worker_died" and "code 9 while preparing its next point" in warm["reason"]
    hung = by[(sweep_faults.HANG, None)]
    assert hung["verdict"] == "timeout" and "--timeout 3 s" in hung["reason"]
    assert diverged["verdict"] == "diverged" and diverged["run_status"] == "failed" and "diverged" in diverged["reason"]
    for seed in (0, 1, 2):  # the rest finish
        assert by[(seed, None)]["verdict"] == "stable" and by[(seed, None)]["run_status"] == "complete"
    # the default keep policy: the diverged run keeps its run file, the stable points only their rows
    assert len(list(runs_dir.glob("*/run.h5"))) == 1 and diverged["kept"] == "run"
    assert {by[(s, None)]["kept"] for s in (0, 1, 2)} == {"none"} and by[(0, None)]["signals_hash"]
    # again: nothing to run (failures are recorded results); --retry-failed reruns the five
    # without a result (here without the injected faults, so they now complete)
    assert api.sweep(sweep, runs_dir=runs_dir, workers=2).result.ran == 0
    t = api.sweep(sweep, runs_dir=runs_dir, workers=2, retry_failed=True)
    assert t.result.ran == 5 and t.counts() == {"stable": 8, "diverged": 1} and t.exit_code == 3


@pytest.mark.parametrize("fault", [sweep_faults.LATE_TERM, sweep_faults.EARLY_TERM])
def test_a_worker_told_to_stop_reports_its_point_and_runs_no_other(tmp_path, runs_dir, start_method, fault):
    """A SIGTERM to a worker outside its run (just after the run was stored, or just before it
    starts) does not kill it on the spot: the row of its stored run still comes back (or, before
    its first tick, nothing ran), it starts none of its other points, and the pool gives them to
    a new worker; no point is reported failed."""
    p = tmp_path / "term.yaml"
    p.write_text(f"""name: term
config: {REDUCED_OPEN_LOOP}
set: [duration=0.3, metrics.settle_time=0]
points:
  - {{seed: {fault}}}
""" + "".join(f"  - {{seed: {s}}}\n" for s in range(6)))
    t = api.sweep(p, runs_dir=runs_dir, workers=2, initializer=sweep_faults.install)
    assert t.exit_code == 0 and t.counts() == {"stable": 7}, t.rows
    assert all(r["run_status"] == "complete" for r in t.rows), t.rows
    if fault == sweep_faults.EARLY_TERM:
        assert (runs_dir / ".early_term").exists()  # (the signal was sent: the point ran on another worker)
    journal = [json.loads(x) for x in (runs_dir / "sweeps" / "term" / "journal.jsonl").read_text().splitlines()]
    assert len(journal) == 7 and {r["state"] for r in journal} == {"done"}, journal


def _start(sweep: Path, runs: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "hydrocli", "sweep", str(sweep), "--runs-dir", str(runs),
                             "-j", "2", "--json"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=ROOT)


def _rows(journal: Path) -> int:
    try:
        return sum(1 for line in journal.read_text().splitlines() if line.endswith("}"))
    except FileNotFoundError:
        return 0


def _done(journal: Path) -> int:
    """The points whose last journal row says done (a Ctrl-C adds an interrupted row for each
    point a worker was running: the rows can outnumber the points that are done)."""
    last = {}
    for line in journal.read_text().splitlines():
        if line.endswith("}"):
            row = json.loads(line)
            last[row["key"]] = row["state"]
    return sum(1 for state in last.values() if state == "done")


def _stable_table(runs: Path, name: str) -> list[dict]:
    rows = [json.loads(line) for line in (runs / "sweeps" / name / "table.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in ("run_id", "path")} for r in rows]


def _signals(path: str) -> dict[str, bytes]:
    with h5py.File(path) as f:
        return {k: ds[()].tobytes() for k, ds in f["signals"].items()}


N = 24  # the points of the resume test's sweep


@pytest.mark.parametrize("keep", ["all", "preview", "none"])
def test_resume_after_sigkill_and_ctrl_c_is_exact(tmp_path, keep):
    sweep = tmp_path / "resume.yaml"
    sweep.write_text(f"""name: resume
config: {REDUCED_OPEN_LOOP}
keep: {keep}
set: [duration=2, metrics.settle_time=0, sensors.enabled=true, sensors.position.noise=0.01]
grid:
  reference.amplitude: [0.5, 1.0, 1.5]
  seed: [1, 2, 3, 4, 5, 6, 7, 8]
""")
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    assert api.sweep(sweep, runs_dir=ref, workers=2).exit_code == 0  # uninterrupted
    journal = cut / "sweeps" / "resume" / "journal.jsonl"
    rng = np.random.default_rng(7)
    kills = 0
    for left, sig in enumerate((signal.SIGKILL, signal.SIGKILL, signal.SIGINT)):  # kills at random points, a Ctrl-C
        # (a point takes milliseconds: rows land between the look and the kill; room is left for them)
        target = min(_rows(journal) + int(rng.integers(1, 4)), N - 4 * (3 - left))
        p = _start(sweep, cut)
        while p.poll() is None and _rows(journal) < target:
            time.sleep(0.01)
        if p.poll() is None:
            p.send_signal(sig)
            kills += 1
            code = p.wait(60)
            assert code == (-9 if sig == signal.SIGKILL else 130), p.stderr.read()
    assert kills == 3 and _done(journal) < N  # the sweep really was cut short
    p = _start(sweep, cut)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, (out + err).decode() + "".join(  # (the rows that say why)
        ln + "\n" for ln in journal.read_text().splitlines() if '"state": "done"' not in ln or '"failed"' in ln)
    summary = json.loads(out)
    assert summary["points"] == N and summary["failed"] == 0
    a, b = _stable_table(ref, "resume"), _stable_table(cut, "resume")
    assert a == b and len({r["point"] for r in b}) == N and all(r["signals_hash"] for r in b)
    if keep != "all":  # the rows are the record of a stable point (no run file), and the previews match
        assert all(r["kept"] == (keep if r["verdict"] == "stable" else "run") for r in b)
        assert len(list(cut.glob("*/run.h5"))) == sum(r["verdict"] != "stable" for r in b)
        if keep == "preview":
            from hydrocli.sweep.policy import load_preview

            for r in b:
                name = f"sweeps/resume/previews/{r['point']}"
                (pa,), (pb,) = list(ref.glob(name + "*.npz")), list(cut.glob(name + "*.npz"))
                x, y = load_preview(pa), load_preview(pb)
                assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
        return
    # every point exactly once among the run files, bit for bit the uninterrupted sweep's signals
    files = {}
    for f in cut.glob("*/run.h5"):
        if f.parent.name.startswith("."):  # a point killed while its run folder was staged
            continue
        with storage.open_read(f) as h:  # a point killed mid-run left a crashed (SWMR) file
            if h.attrs["status"] == "complete":
                files.setdefault(h.attrs["sweep_point"], []).append(str(f))
    assert len(files) == N and all(len(v) == 1 for v in files.values())
    ref_rows = {json.loads(line)["point"]: json.loads(line)["path"]
                for line in (ref / "sweeps" / "resume" / "table.jsonl").read_text().splitlines()}
    for key, (path,) in files.items():
        assert _signals(path) == _signals(ref_rows[key[:12]])


def test_a_ctrl_c_while_a_result_is_half_read_keeps_the_pipes_in_step(tmp_path, monkeypatch):
    """A Ctrl-C that lands after the parent read a message's length but before its body is
    raised once the message is read and handled: the interrupt's own reads of the workers'
    last messages stay in step (they failed with an UnpicklingError, exit 1), the sweep says
    it was interrupted, and a rerun finishes it with the uninterrupted sweep's table."""
    from multiprocessing import connection

    sweep = tmp_path / "half.yaml"
    sweep.write_text(f"""name: half
config: {REDUCED_OPEN_LOOP}
keep: all
set: [duration=0.5, metrics.settle_time=0]
grid:
  seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
""")
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    assert api.sweep(sweep, runs_dir=ref, workers=2).exit_code == 0
    headers, whole = [0], []
    recv = connection.Connection._recv

    def recv_then_ctrl_c(self, size, *a, **k):
        if size == 4:  # (a message's length: its body is read next)
            headers[0] += 1
            return recv(self, size, *a, **k)
        if headers[0] != 12 or whole:
            return recv(self, size, *a, **k)
        part = recv(self, size // 2).getvalue()
        os.kill(os.getpid(), signal.SIGINT)  # (the handler runs here: half the body is still in the pipe)
        rest = recv(self, size - size // 2).getvalue()
        whole.append(len(part) + len(rest))
        return io.BytesIO(part + rest)

    monkeypatch.setattr(connection.Connection, "_recv", recv_then_ctrl_c)
    res = api.sweep(sweep, runs_dir=cut, workers=2)
    assert whole and res.result.interrupted and res.exit_code == 130  # (the message was read whole)
    monkeypatch.setattr(connection.Connection, "_recv", recv)
    again = api.sweep(sweep, runs_dir=cut, workers=2)
    assert again.exit_code == 0 and again.result.ran + again.result.skipped == 12 and again.result.ran < 12
    assert _stable_table(ref, "half") == _stable_table(cut, "half")


def test_ctrl_c_of_the_command_keeps_the_interrupted_points_and_reports_them(tmp_path):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) of ``hydroservo sweep``
    while points run: the busy workers' runs are recorded as interrupted, the summary says
    so, exit 130; the same command then runs just what is missing."""
    runs = tmp_path / "runs"
    journal = runs / "sweeps" / "cut" / "journal.jsonl"
    cmd = [sys.executable, "-m", "hydrocli", "sweep", str(ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"),
           "seed=range(1,9)", "duration=40", "-j", "2", "--runs-dir", str(runs), "--name", "cut", "--json"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                         start_new_session=True)
    while p.poll() is None and _rows(journal) < 1:  # (a point takes about 0.3 s: both workers are in one)
        time.sleep(0.01)
    # (both workers may be starting their next points now, and a point stopped before its first
    # tick keeps no row: a moment later both are in the loops of those points)
    time.sleep(0.1)
    assert p.poll() is None, p.stderr.read()
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    summary = json.loads(out)
    assert summary["interrupted"] and summary["counts"].get("interrupted", 0) >= 1, out
    rows = [json.loads(line) for line in journal.read_text().splitlines()]
    assert sum(r.get("class") == "interrupted" for r in rows) == summary["counts"]["interrupted"]
    done = summary["counts"].get("stable", 0)
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert again.returncode == 0, again.stderr
    resumed = json.loads(again.stdout)
    assert resumed["ran"] == 8 - done and resumed["counts"] == {"stable": 8}


def test_ctrl_c_of_a_sweep_on_a_local_dask_cluster_is_one_line(tmp_path, request):
    """Ctrl-C (SIGINT to the process group) of ``hydroservo sweep -e dask`` while its local
    cluster's workers run points: exit 130 and the command's one line, no traceback from the
    workers (they share the process group); the same command then finishes the sweep. Dask's
    default dashboard port (8787) is taken, as by another cluster: no warning of it either."""
    pytest.importorskip("distributed")
    taken = socket.socket()
    try:
        taken.bind(("0.0.0.0", 8787))
        taken.listen()
    except OSError:
        pass  # (taken already)
    request.addfinalizer(taken.close)
    runs = tmp_path / "runs"
    journal = runs / "sweeps" / "d" / "journal.jsonl"
    cmd = [sys.executable, "-m", "hydrocli", "sweep", str(REDUCED_OPEN_LOOP), "seed=range(1,41)", "duration=20",
           "metrics.settle_time=0", "-e", "dask", "-j", "2", "--runs-dir", str(runs), "--name", "d"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                         start_new_session=True)
    while p.poll() is None and _rows(journal) < 1:
        time.sleep(0.01)
    assert p.poll() is None, p.stderr.read()
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines() == ["interrupted: finished points are kept; run the same command to resume"]
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert again.returncode == 0 and "40 points (40 stable)" in again.stdout, again.stderr
    assert "Port 8787" not in again.stderr, again.stderr


def test_a_ctrl_c_as_a_bundle_is_sent_waits_until_the_pool_has_recorded_it(tmp_path, monkeypatch):
    """A Ctrl-C that arrives just as the pool hands a worker its next bundle is held until the
    pool has recorded what it sent (else the worker reports points the pool does not know it
    has: the interrupted sweep ended in an IndexError); the sweep ends interrupted, its rows
    done or interrupted, and the same sweep then completes."""
    from multiprocessing.connection import Connection

    from hydrocli.sweep import spec as sspec
    from hydrocli.sweep.executors import LocalPool
    from hydrocli.sweep.run import run_sweep

    parent, real, sends, inside = os.getpid(), Connection.send, [0], []

    def send(self, obj):
        real(self, obj)
        if os.getpid() == parent and isinstance(obj, list):  # (the parent's bundles, not the workers' messages)
            sends[0] += 1
            if sends[0] == 3:  # (a worker busy with its first point, the next one queued)
                try:
                    os.kill(parent, signal.SIGINT)
                    for _ in range(10000):  # (the handler runs within a few bytecodes, unless it is held)
                        pass
                except KeyboardInterrupt:
                    inside.append(True)
                    raise

    monkeypatch.setattr(Connection, "send", send)
    overrides = ["duration=1", "metrics.settle_time=0", "seed=range(1,13)"]
    res = run_sweep(sspec.from_cli(Path(REDUCED_OPEN_LOOP), overrides, name="cut"), tmp_path, LocalPool(2))
    assert res.interrupted and sends[0] == 3 and not inside
    # (no journal when no point had reached its first tick: a loaded machine's workers may still be
    # loading their first points then, and a point stopped before it ran keeps no row)
    journal = tmp_path / "sweeps" / "cut" / "journal.jsonl"
    rows = [json.loads(line) for line in journal.read_text().splitlines()] if journal.exists() else []
    assert all(r["state"] in ("done", "interrupted") for r in rows), rows
    monkeypatch.undo()
    again = run_sweep(sspec.from_cli(Path(REDUCED_OPEN_LOOP), overrides, name="cut"), tmp_path, LocalPool(2))
    assert again.exit_code == 0 and again.counts == {"stable": 12} and again.ran == 12 - sum(
        r["state"] == "done" for r in rows)


def test_dask_gives_the_local_table(tmp_path):
    pytest.importorskip("distributed")
    args = (REDUCED_OPEN_LOOP, ["duration=0.5", "metrics.settle_time=0", "reference.amplitude=0.5,1.0",
                                "reference.frequency=1,3"])
    from distributed import LocalCluster

    local = api.sweep(*args, runs_dir=tmp_path / "local", workers=2)
    # a small in-process cluster, reached by its address as a remote one would be
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as cluster:
        dask = api.sweep(*args, runs_dir=tmp_path / "dask", executor="dask", scheduler=cluster.scheduler_address)
    strip = lambda t: [{k: v for k, v in r.items() if k not in ("run_id", "path")} for r in t.rows]  # noqa: E731
    assert local.columns == dask.columns and strip(local) == strip(dask)
    assert dask.exit_code == 0 and dask.counts() == {"stable": 4}


def _dask_fault_sweep(monkeypatch, seeds: list[int], name: str):
    """A sweep of 0.2-s reduced_open_loop points, one per seed (``sweep_faults`` seeds misbehave),
    for a Dask cluster whose workers can import the faults: one task at a time per worker thread."""
    from hydrocli.sweep import executors
    from hydrocli.sweep import spec as sspec

    monkeypatch.setattr(executors, "DASK_WINDOW", 1)
    monkeypatch.setattr(executors, "DASK_PER_THREAD", 1)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT / "tests"), str(ROOT)]))
    return sspec.from_cli(Path(REDUCED_OPEN_LOOP), ["duration=0.2", "metrics.settle_time=0",
                                                    "seed=" + ",".join(map(str, seeds))], name=name)


@contextlib.contextmanager
def _faulty_cluster(n_workers: int):
    """A LocalCluster of single-threaded worker processes with the faults installed in each."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=50, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as cluster:
        with Client(cluster) as c:
            c.register_plugin(sweep_faults.dask_plugin(), name="faults")
        yield cluster


def _run_files_by_point(root: Path) -> dict[str, list[str]]:
    """Point key -> the run files of it in ``root``, by the ``sweep_point`` each file says."""
    files: dict = {}
    for run in root.glob("*/run.h5"):
        with h5py.File(run, "r") as f:
            files.setdefault(str(f.attrs["sweep_point"]), []).append(run.parent.name)
    return files


def test_dask_bundles_points_and_names_the_point_that_kills_its_worker(tmp_path, monkeypatch):
    """Dask tasks are bundles of points once the first have finished; a point that kills its
    worker (os._exit) inside a bundle fails the bundle, whose points then go again one per
    task: that point alone is ``worker_died``, every other one is stable.  Every point keeps
    its run file (``keep: all``): those the bundle ran before the fault are not run again,
    neither when Dask retries the bundle nor when it is split, so each leaves one run file."""
    pytest.importorskip("distributed")
    from hydrocli.sweep import executors
    from hydrocli.sweep.executors import DaskExecutor
    from hydrocli.sweep.run import run_sweep
    from hydrocli.sweep.manifest import SweepDir

    # (two single points first, then bundles)
    spec = _dask_fault_sweep(monkeypatch, [*range(1, 21), sweep_faults.EXIT, *range(21, 40)], "b")
    bundled = executors.dask_points  # (each row says the size of its task's bundle)
    monkeypatch.setattr(executors, "dask_points",
                        lambda tasks, root, **kw: [dict(r, bundle=len(tasks)) for r in bundled(tasks, root, **kw)])
    with _faulty_cluster(2) as cluster:
        res = run_sweep(spec, tmp_path, DaskExecutor(cluster.scheduler_address), keep="all")
    sd = SweepDir(tmp_path, "b")
    sizes = [r.get("bundle") for r in sd.rows().values()]
    assert sizes.count(1) >= 2 and max(s or 0 for s in sizes) > 1, sizes
    assert res.exit_code == 3 and res.counts == {"stable": 39, "worker_died": 1}, res.counts
    died = [r for r in res.table.rows if r["verdict"] == "worker_died"]
    assert len(died) == 1 and died[0]["seed"] == sweep_faults.EXIT, died
    files = _run_files_by_point(tmp_path)
    assert len(files) == 39 and all(len(ids) == 1 for ids in files.values()), \
        (len(files), {k[:8]: v for k, v in files.items() if len(v) != 1})
    assert sorted(r["run_id"] for r in sd.rows().values() if r.get("run_id")) == sorted(i for [i] in files.values())
    assert not sd.kept_dir.exists()  # (the command's record of kept rows goes with it)


def test_a_dask_point_whose_worker_dies_once_its_run_is_stored_leaves_one_run_file(tmp_path, monkeypatch):
    """A point whose worker dies just after its run file is stored, before the row is reported
    (``sweep_faults.STORED_EXIT``, once): Dask runs its task again, which takes the point's row
    from that run file (its run id was recorded in ``kept/`` first) instead of running and
    storing it a second time.  (Its own sweep: a second fault killing workers in the same
    sweep strikes innocent tasks queued beside it, Dask's allowed-failures.)"""
    pytest.importorskip("distributed")
    from hydrocli.sweep.executors import DaskExecutor
    from hydrocli.sweep.run import run_sweep
    from hydrocli.sweep.manifest import SweepDir

    spec = _dask_fault_sweep(monkeypatch, [*range(1, 7), sweep_faults.STORED_EXIT, *range(7, 12)], "s")
    with _faulty_cluster(2) as cluster:
        res = run_sweep(spec, tmp_path, DaskExecutor(cluster.scheduler_address), keep="all")
    assert (tmp_path / ".stored_exit").exists()  # (the fault fired: a worker died after storing)
    assert res.exit_code == 0 and res.counts == {"stable": 12}, res.counts
    files = _run_files_by_point(tmp_path)
    assert len(files) == 12 and all(len(ids) == 1 for ids in files.values()), \
        {k[:8]: v for k, v in files.items() if len(v) != 1}
    assert not SweepDir(tmp_path, "s").kept_dir.exists()


def test_ctrl_c_of_a_dask_sweep_keeps_the_points_an_unfinished_bundle_has_stored(tmp_path, monkeypatch):
    """Ctrl-C while a Dask bundle runs: the points of it that stored their run files (``--keep
    all``) are reported as done, from the command's record of them, and only the rest are
    interrupted (they run again on resume)."""
    pytest.importorskip("distributed")
    import _thread
    import threading

    from hydrocli.sweep import executors
    from hydrocli.sweep.executors import DaskExecutor
    from hydrocli.sweep.manifest import SweepDir
    from hydrocli.sweep.run import run_sweep

    seeds = [1, 2, 3, 4, sweep_faults.HANG, 5]
    spec = _dask_fault_sweep(monkeypatch, seeds, "c")
    sizes = iter([1, 5, 5, 5])  # (one point alone, then a bundle of five: 2, 3, 4, the hang, 5)
    monkeypatch.setattr(executors, "bundle_size", lambda *a, **kw: next(sizes))
    key = {p.params["seed"]: p.key for p in spec.build()}
    sd = SweepDir(tmp_path, "c")

    def interrupt_once_4_is_stored() -> None:
        # (the worker compiles the kernels first when the cache is cold: minutes in a fresh clone
        # beside other tests; past the deadline it interrupts anyway, and the checks below fail)
        deadline = time.monotonic() + 400
        while time.monotonic() < deadline and not any(sd.kept_dir.glob(f"*/{key[4]}.json")):
            time.sleep(0.02)
        time.sleep(0.3)  # (the hang has begun)
        _thread.interrupt_main()

    with _faulty_cluster(1) as cluster:
        # (Ctrl-C as the command takes it, whatever this process inherited: a test run started in
        # the background of a script ignores SIGINT, and interrupt_main then does nothing)
        before = signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            threading.Thread(target=interrupt_once_4_is_stored, daemon=True).start()
            res = run_sweep(spec, tmp_path, DaskExecutor(cluster.scheduler_address), keep="all")
        finally:
            signal.signal(signal.SIGINT, before)
    assert res.interrupted
    rows = sd.rows()
    assert [rows[key[s]]["state"] for s in (1, 2, 3, 4)] == ["done"] * 4, {s: rows.get(key[s]) for s in seeds}
    assert rows[key[sweep_faults.HANG]]["state"] == "interrupted" and rows[key[5]]["state"] == "interrupted"
    assert not sd.kept_dir.exists()


def test_a_dask_scheduler_that_cannot_be_reached_is_one_line_and_exit_2(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    from typer.testing import CliRunner

    from hydrocli.cli import app
    from hydrocli.sweep import executors

    monkeypatch.setattr(executors, "CONNECT_S", 1.0)
    r = CliRunner().invoke(app, ["sweep", str(REDUCED_OPEN_LOOP), "seed=1,2", "-e", "dask", "--scheduler",
                                 "tcp://127.0.0.1:1", "--runs-dir", str(tmp_path / "runs")])
    assert r.exit_code == 2, r.output
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: --scheduler tcp://127.0.0.1:1: cannot connect"), r.output


def test_a_worker_whose_parent_left_before_it_was_ready_exits_quietly(tmp_path):
    """A worker forked as the sweep ends (Ctrl-C while the pool starts): its "ready" finds the
    pipe closed, and it exits without a traceback."""
    code = ("import multiprocessing as mp; from hydrocli.sweep import executors as e; a, b = mp.Pipe(); "
            f"a.close(); e._worker_main(b, {str(tmp_path)!r}, None); print('left')")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0 and p.stdout.strip() == "left" and p.stderr == "", p.stderr


def test_an_interrupt_before_the_points_go_out_is_one_line_and_exit_130(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from hydrocli.cli import app
    from hydrocli.run.interrupt import Interrupted
    from hydrocli.sweep import run as sweep_run

    def interrupted(*a, **k):
        raise Interrupted("sigint")  # (as the Guard raises it while the sweep is validated and locked)

    monkeypatch.setattr(sweep_run, "run_sweep", interrupted)
    r = CliRunner().invoke(app, ["sweep", str(REDUCED_OPEN_LOOP), "seed=1,2", "--runs-dir", str(tmp_path / "r")])
    assert r.exit_code == 130 and r.output.strip() == \
        "interrupted (Ctrl-C): finished points are kept; run the same command to resume", r.output


def _pids_with(marker: str) -> list[int]:
    """The processes whose command line holds ``marker`` (the sweep's parent and its forked workers)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                if marker in (d / "cmdline").read_bytes().decode(errors="replace"):
                    out.append(int(d.name))
            except OSError:
                pass
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_started_before_the_sweep_is_read_go_with_a_refusal_or_nothing_to_run(tmp_path):
    """``hydroservo sweep`` forks its workers before it reads the sweep: a bad override ends in one
    line (exit 2), a resume with every point done runs none (exit 0), and neither leaves a
    worker behind."""
    runs = tmp_path / "runs-early-start"
    base = [sys.executable, "-m", "hydrocli", "sweep", str(REDUCED_OPEN_LOOP), "duration=0.2",
            "metrics.settle_time=0", "--runs-dir", str(runs), "-j", "2"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    bad = subprocess.run(base + ["seed=0,1", "plant.params.no_such_key=1"], capture_output=True, text=True,
                         env=env, cwd=ROOT, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith("error: ") and len(bad.stderr.splitlines()) == 1, bad.stderr
    assert "Traceback" not in bad.stderr and not (runs / "sweeps").exists()
    first = subprocess.run(base + ["seed=0,1", "--json"], capture_output=True, text=True, env=env, cwd=ROOT,
                           timeout=300)
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout)["ran"] == 2
    again = subprocess.run(base + ["seed=0,1", "--json"], capture_output=True, text=True, env=env, cwd=ROOT,
                           timeout=120)
    out = json.loads(again.stdout)
    assert again.returncode == 0 and out["ran"] == 0 and out["skipped"] == 2, again.stderr
    time.sleep(0.2)  # (a killed worker is reaped by the kernel as its parent exits)
    assert _pids_with(str(runs)) == []


@pytest.mark.parametrize("way, said", [("sigint", "interrupted by the user (Ctrl-C)"), ("sigterm", "interrupted by SIGTERM")])
def test_a_point_left_running_by_an_interrupt_says_how_the_sweep_was_interrupted(way, said):
    """A busy worker that sends no interrupted run back has its point recorded as interrupted
    the way the sweep was: Ctrl-C or SIGTERM."""
    import multiprocessing as mp
    from collections import deque
    from types import SimpleNamespace

    from hydrocli.sweep.executors import LocalPool

    mine, _theirs = mp.Pipe()
    w = SimpleNamespace(busy=False, current="k1", bundle=deque(), conn=mine,
                        proc=SimpleNamespace(is_alive=lambda: False, pid=0))
    got = []
    LocalPool(1)._interrupt([w], lambda *a: None, lambda key, row: got.append((key, row)), way)
    assert got == [("k1", {"key": "k1", "state": "interrupted", "class": "interrupted", "reason": said})]


def test_a_short_timeout_is_kept_to_the_millisecond_not_to_the_pools_wake_up(runs_dir):
    """--timeout 0.05 s on points that take about a second each: every one is stopped as a timeout
    (the pool waits no longer than the nearest deadline, not its 0.2-s wake-up)."""
    from hydrocli.sweep.executors import LocalPool

    pool = LocalPool(1, timeout=0.05)
    assert pool._wait_s([]) == 0.2
    t = api.sweep(CONFIGS / "rig_ch4_pressure_tracking.yaml", ["k3=250,500,750", "duration=40"], runs_dir=runs_dir,
                  workers=1, timeout=0.05, name="short")
    assert [r["verdict"] for r in t.rows] == ["timeout"] * 3, [(r["verdict"], r["reason"]) for r in t.rows]
