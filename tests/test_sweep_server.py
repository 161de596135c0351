"""The local pool's fork server (hydrocli.sweep.server): which command lines start it, a sweep
through it gives the rows a sweep forked from its own process gives, a worker's death and a
timeout are reported through it as they are from a plain fork, and the command leaves no
process behind."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from datetime import datetime
from pathlib import Path

import pytest
import typer

from conftest import REDUCED_OPEN_LOOP, ROOT

from hydrocli.sweep import server

LINUX = sys.platform.startswith("linux")


def test_which_command_lines_start_the_fork_server():
    w = server.wanted
    for argv in (["sweep", "configs/x.yaml", "k3=1,2"], ["sweep", "run", "s.yaml", "-j", "2"],
                 ["sweep", "x.yaml", "-e", "local"], ["sweep", "x.yaml", "--executor=local"], ["sweep", "x.yaml", "-elocal"],
                 ["--runs-dir", "r", "sweep", "x.yaml"], ["--runs-dir=r", "sweep", "run", "x.yaml"],
                 ["sweep", "--runs-dir", "r", "x.yaml"], ["sweep", "run", "--runs-dir=r", "x.yaml"]):
        assert w(argv), argv
    for argv in (["--runs-dir", "r", "sweep", "x.yaml", "k3=1,2"], ["sweep", "--runs-dir", "r", "x.yaml"],
                 ["sweep", "run", "--runs-dir", "r", "x.yaml"]):
        assert server.target(argv) == "x.yaml", argv
    for argv in (["run", "x.yaml"], ["sweep"], ["sweep", "run"], ["sweep", "--help"], ["sweep", "x.yaml", "--help"],
                 ["sweep", "x.yaml", "-h"], ["sweep", "x.yaml", "--dry-run"], ["sweep", "x.yaml", "-e", "dask"],
                 ["sweep", "x.yaml", "--executor", "dask"], ["sweep", "x.yaml", "--executor=dask"],
                 ["sweep", "x.yaml", "-edask"], ["sweep", "x.yaml", "-e"], ["sweep", "--runs-dir", "r", "status"],
                 *[["sweep", c, "x"] for c in sorted(server.NOT_RUN)]):
        assert not w(argv), argv


def test_the_process_entry_reaches_the_fork_server_without_the_heavy_standard_modules():
    """What runs before the fork server starts (the package's ``__init__``, the process entry and
    what they import) stays light: ``dataclasses`` (with ``inspect``), ``typing`` and
    ``tempfile`` are 20-30 ms that every sweep's first result would wait for."""
    code = ("import sys; import hydrocli.launch; "
            "print(' '.join(m for m in ('dataclasses', 'inspect', 'typing', 'tempfile', 'numpy', 'pydantic') "
            "if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == ""


def test_the_sweeps_target_is_read_where_it_usually_stands():
    t = server.target
    assert t(["sweep", "configs/x.yaml", "k3=1,2", "-j", "2"]) == "configs/x.yaml"
    assert t(["sweep", "run", "s.yaml"]) == "s.yaml"
    for argv in (["sweep", "-j", "2", "x.yaml"], ["sweep"], ["sweep", "run"], ["run", "x.yaml"]):
        assert t(argv) is None, argv  # (the workers then load their kernels with their first point)


WARM_CHILD = """
import json, os, sys
from hydrocli.sweep import server
os.environ[server.TARGET_ENV] = sys.argv[1]
import hydrocli.sweep.preload
from hydrocli.sweep import executors
print(json.dumps({"warm": sorted(map(str, executors.WARM)), "env_left": server.TARGET_ENV in os.environ}))
"""


@pytest.mark.parametrize("target, kinds", [(str(REDUCED_OPEN_LOOP), 1), (str(ROOT / "sweeps" / "ch4_k3_k4_map.yaml"), 1),
                                           ("rig_ch4_pressure_tracking", 1), ("no/such/file.yaml", 0)])
@pytest.mark.slow
def test_the_fork_server_loads_the_kernels_of_the_sweeps_base_config(target, kinds):
    """The server warms up on the target's base config (a config, or a sweep file's), so its
    workers inherit the kind as loaded; a target that does not load leaves it to the points."""
    proc = subprocess.run([sys.executable, "-c", WARM_CHILD, target], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(out["warm"]) == kinds and out["env_left"] is False


def test_the_sweep_commands_that_run_no_points_are_the_clis():
    """server.NOT_RUN (it reads the command line before the CLI is imported) names every
    ``hydroservo sweep`` command but ``run``."""
    from hydrocli.cli import sweep as cli_sweep

    assert server.NOT_RUN == set(typer.main.get_group(cli_sweep.app).commands) - {"run"}


class _SlowServer:
    """A multiprocessing context whose processes come from a fork server, each ``start`` taking
    ``delay`` s (a server still loading its preload), that records what happened when."""

    def __init__(self, delay: float, fail_at: int | None = None):
        import multiprocessing as mp
        import threading

        self.delay, self.fail_at, self.events = delay, fail_at, []
        self.lock = threading.Lock()
        self._mp = mp.get_context("fork")
        ctx = self

        class Process:
            def __init__(self, target=None, args=(), daemon=None):
                self.killed = False
                self.exitcode = None
                self.sentinel = -1

            def start(self):
                import time

                time.sleep(ctx.delay)
                with ctx.lock:
                    if ctx.fail_at is not None and sum(e == "forked" for e in ctx.events) == ctx.fail_at:
                        raise OSError("the fork server is gone")
                    ctx.events.append("forked")

            def is_alive(self):
                return not self.killed

            def kill(self):
                self.killed = True
                ctx.events.append("killed")

            def join(self, timeout=None):
                pass

        self.Process = Process

    def get_start_method(self):
        return "forkserver"

    def Pipe(self):
        return self._mp.Pipe()

    def meanwhile(self):
        with self.lock:
            self.events.append("meanwhile")


def test_the_first_tables_are_written_while_the_fork_server_still_loads():
    """The pool's workers come from the fork server once it has loaded its preload (up to a
    second after the command started): if the first has not come within a few milliseconds,
    the caller's work that need not delay the workers (the first tables) is done meanwhile
    (and not once they are ready and idle); from a server that forks at once, the workers
    come first and the work is left to the pool (it does it once the first points are out)."""
    from hydrocli.sweep.executors import SERVER_WAIT_S, LocalPool

    slow = _SlowServer(delay=0.3)
    workers, left = LocalPool(2)._fork(slow, "/nonexistent", 2, slow.meanwhile)
    assert left is None and len(workers) == 2
    assert slow.events == ["meanwhile", "forked", "forked"]

    ready = _SlowServer(delay=0.0)
    workers, left = LocalPool(2)._fork(ready, "/nonexistent", 2, ready.meanwhile)
    assert left == ready.meanwhile and ready.events == ["forked", "forked"]
    assert SERVER_WAIT_S < 0.1


def _settled(ctx: _SlowServer, within: float = 5.0) -> list:
    """``ctx.events`` once no fork is under way and none came for twice a fork's delay."""
    import time

    deadline = time.monotonic() + within
    last, since = None, time.monotonic()
    while time.monotonic() < deadline:
        with ctx.lock:
            now = list(ctx.events)
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since > 2 * ctx.delay + 0.1:
            break
        time.sleep(0.02)
    return last


@pytest.mark.slow
def test_an_interrupt_or_a_failure_while_the_workers_come_leaves_none_behind():
    """Ctrl-C during the work done while the fork server loads, or while the pool waits for
    its workers after it: the interrupt goes on up at once, every worker that comes is stopped
    (those forked so far by the pool, the one being forked by its thread when it comes) and no
    other is forked; a worker the server cannot fork: the error goes on up, and the workers it
    did fork are stopped."""
    import signal
    import threading

    from hydrocli.sweep.executors import LocalPool

    slow = _SlowServer(delay=0.3)

    def interrupted():
        slow.meanwhile()
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        LocalPool(3)._fork(slow, "/nonexistent", 3, interrupted)
    assert slow.events == ["meanwhile"]  # (at once: the first fork takes 0.3 s)
    events = _settled(slow)
    assert events.count("forked") == events.count("killed") >= 1 and events.count("forked") <= 2, events

    # a Ctrl-C while the pool waits for the workers, the tables written
    waiting = _SlowServer(delay=0.3)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGINT))
    try:
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            LocalPool(3)._fork(waiting, "/nonexistent", 3, waiting.meanwhile)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, before)
    events = _settled(waiting)
    assert events[0] == "meanwhile" and events.count("forked") == events.count("killed") >= 1, events
    assert events.count("forked") <= 2, events

    failing = _SlowServer(delay=0.1, fail_at=1)
    with pytest.raises(OSError, match="fork server is gone"):
        LocalPool(2)._fork(failing, "/nonexistent", 2, failing.meanwhile)
    assert failing.events == ["meanwhile", "forked", "killed"]


def _alive_with(mark: str) -> list[str]:
    """The processes whose environment holds ``mark``."""
    out = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/environ", "rb") as f:
                if mark.encode() in f.read():
                    out.append(pid)
        except OSError:
            pass
    return out


def _kill_marked(mark: str) -> None:
    """SIGKILL what is left of the processes a test started (only they carry its mark)."""
    import signal

    for pid in _alive_with(mark):
        try:
            os.kill(int(pid), signal.SIGKILL)
        except OSError:
            pass


def _first_row(journal: Path, within: float = 120.0) -> None:
    """Wait until a sweep's journal has its first row."""
    import time

    deadline = time.monotonic() + within
    while not (journal.exists() and journal.read_text().strip()) and time.monotonic() < deadline:
        time.sleep(0.02)


@pytest.mark.slow
@pytest.mark.skipif(not LINUX, reason="the fork server is used on Linux")
def test_a_sweep_through_the_fork_server_equals_a_forked_one_and_leaves_no_process(tmp_path):
    """``hydroservo sweep`` starts the fork server before it loads the CLI; its points' rows
    (checksums of the signals, metrics, verdicts) are those of the same sweep in this process's
    own pool, and when the command has returned no process it started is left (the server,
    its workers, multiprocessing's resource tracker)."""
    from hydrocli.sweep import spec as sspec
    from hydrocli.sweep.executors import LocalPool
    from hydrocli.sweep.run import run_sweep

    overrides = ["seed=1,2,3", "duration=0.3", "metrics.settle_time=0"]
    mark = f"HYDROSERVO_TEST_{uuid.uuid4().hex}"
    runs = tmp_path / "cli"
    code = ("import sys; from hydrocli.sweep import server; start = server.start; "
            "server.start = lambda *a: print('SERVER', start(*a), file=sys.stderr); "
            "sys.argv[0] = 'hydroservo'; from hydrocli.launch import main; main()")
    p = subprocess.run([sys.executable, "-c", code, "sweep", str(REDUCED_OPEN_LOOP), *overrides, "-j", "2",
                        "--runs-dir", str(runs), "--name", "s", "--json"], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT), **{mark: "1"}), cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "SERVER True" in p.stderr  # (it was the server's workers that ran the points)
    assert _alive_with(mark) == []
    run_sweep(sspec.from_cli(REDUCED_OPEN_LOOP, overrides, name="s"), tmp_path / "own", LocalPool(2))

    def rows(runs_dir: Path) -> dict:
        lines = (runs_dir / "sweeps" / "s" / "journal.jsonl").read_text().splitlines()
        return {r["key"]: (r["signals_hash"], r["class"], r["metrics"]) for r in map(json.loads, lines)}

    assert rows(runs) == rows(tmp_path / "own") and len(rows(runs)) == 3


@pytest.mark.slow
@pytest.mark.skipif(not LINUX, reason="the fork server is used on Linux")
def test_a_worker_from_the_fork_server_takes_its_parents_model_version(tmp_path, monkeypatch):
    """The fork server never hashed the package's sources; its workers take the version their
    parent made (17 ms less in each worker's first point), which their rows then carry."""
    from hydrocli.sweep import keys
    from hydrocli.sweep import spec as sspec
    from hydrocli.sweep.executors import LocalPool
    from hydrocli.sweep.run import run_sweep

    monkeypatch.setattr(keys, "_MODEL_VERSION", ["0.0.0+adopted"])
    assert server.start()
    try:
        run_sweep(sspec.from_cli(REDUCED_OPEN_LOOP, ["seed=1,2", "duration=0.3", "metrics.settle_time=0"], name="s"),
                  tmp_path, LocalPool(2))
    finally:
        server.stop()
    lines = (tmp_path / "sweeps" / "s" / "journal.jsonl").read_text().splitlines()
    assert [json.loads(x)["model_version"] for x in lines] == ["0.0.0+adopted"] * 2


@pytest.mark.slow
@pytest.mark.skipif(not LINUX, reason="the fork server is used on Linux")
def test_a_sweep_killed_with_sigkill_leaves_no_process(tmp_path):
    """SIGKILL of ``hydroservo sweep`` while its workers run long points: the fork server and
    the workers (which hold the server's "alive" pipe) go within seconds, not when their
    points end."""
    import time

    mark = f"HYDROSERVO_TEST_{uuid.uuid4().hex}"
    cmd = [sys.executable, "-m", "hydrocli", "sweep", str(ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"),
           "seed=1,2", "duration=3000", "-j", "2", "--runs-dir", str(tmp_path / "runs")]  # (a point: about 20 s)
    p = subprocess.Popen(cmd, env=dict(os.environ, PYTHONPATH=str(ROOT), **{mark: "1"}), cwd=tmp_path,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while len(_alive_with(mark)) < 5 and time.monotonic() < deadline:  # itself, tracker, server, 2 workers
            time.sleep(0.05)
        assert len(_alive_with(mark)) >= 5
        time.sleep(0.5)  # (the workers are in their points)
        p.kill()
        p.wait()
        deadline = time.monotonic() + 5
        while _alive_with(mark) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _alive_with(mark) == []
    finally:
        _kill_marked(mark)


@pytest.mark.slow
@pytest.mark.skipif(not LINUX, reason="the fork server is used on Linux")
def test_ctrl_c_while_the_fork_server_starts_is_one_line(tmp_path):
    """Ctrl-C (SIGINT to the process group) while the fork server still imports its preload:
    the command's one line and exit 130, no traceback from the server, no process left."""
    import signal
    import time

    mark = f"HYDROSERVO_TEST_{uuid.uuid4().hex}"
    cmd = [sys.executable, "-m", "hydrocli", "sweep", str(REDUCED_OPEN_LOOP), "seed=1,2", "-j", "2",
           "--runs-dir", str(tmp_path / "runs")]
    p = subprocess.Popen(cmd, env=dict(os.environ, PYTHONPATH=str(ROOT), **{mark: "1"}), cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)

    def server() -> int | None:
        for pid in _alive_with(mark):
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    if b"forkserver" in f.read():
                        return int(pid)
            except OSError:
                pass
        return None

    deadline = time.monotonic() + 30
    while server() is None and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    pid = server()
    assert p.poll() is None and pid is not None
    time.sleep(0.05)  # (the server is importing the package: 0.3 s or more)
    os.kill(pid, signal.SIGINT)  # the server first, so that it has time to print, were it to
    time.sleep(0.1)
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err and len(err.splitlines()) == 1, err
    deadline = time.monotonic() + 5
    while _alive_with(mark) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _alive_with(mark) == []


@pytest.mark.slow
@pytest.mark.skipif(not LINUX, reason="the fork server is used on Linux")
def test_a_fork_server_killed_mid_sweep_is_named_and_the_sweep_goes_on(tmp_path):
    """SIGKILL of the fork server while its workers run points: those points are recorded as
    worker_died with the server named as the cause (not "exited with code 255"), a new server
    forks the next workers, and every other point runs."""
    import signal

    mark = f"HYDROSERVO_TEST_{uuid.uuid4().hex}"
    runs = tmp_path / "runs"
    journal = runs / "sweeps" / "k" / "journal.jsonl"
    cmd = [sys.executable, "-m", "hydrocli", "sweep", str(ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"),
           "seed=range(1,7)", "duration=150", "-j", "2", "--runs-dir", str(runs), "--name", "k", "--json"]
    p = subprocess.Popen(cmd, env=dict(os.environ, PYTHONPATH=str(ROOT), **{mark: "1"}), cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def server_pid() -> int | None:  # (the command's child that runs the server, not a worker it forked)
        for pid in _alive_with(mark):
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    cmdline = f.read()
                with open(f"/proc/{pid}/stat") as f:
                    parent = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            if b"forkserver" in cmdline and parent == p.pid:
                return int(pid)
        return None

    try:
        _first_row(journal)  # (a point: about 1.3 s; the first one done, the next two running)
        pid = server_pid()
        assert pid is not None and p.poll() is None
        os.kill(pid, signal.SIGKILL)
        out, err = p.communicate(timeout=180)
    finally:
        _kill_marked(mark)
    assert p.returncode == 3, err  # (some points failed: those the server took with it)
    rows = [json.loads(line) for line in journal.read_text().splitlines()]
    died = [r for r in rows if r["class"] == "worker_died"]
    assert 1 <= len(died) <= 2 and all("fork server, which died" in r["reason"] for r in died), died
    assert sum(r["class"] == "stable" for r in rows) == 6 - len(died)


@pytest.mark.slow
@pytest.mark.skipif(not LINUX, reason="the fork server is used on Linux")
def test_sigterm_to_the_process_group_keeps_the_busy_points_interrupted_runs(tmp_path):
    """SIGTERM to the whole process group (a service manager's stop, ``kill -- -PGID``) mid-sweep:
    the fork server outlives it (were it to die, its workers would die with it, by their parent
    death signal, and take their interrupted runs along), so the busy points are stored as
    interrupted runs, as on Ctrl-C; exit 130, no process left."""
    import signal
    import time

    mark = f"HYDROSERVO_TEST_{uuid.uuid4().hex}"
    runs = tmp_path / "runs"
    journal = runs / "sweeps" / "k" / "journal.jsonl"
    cmd = [sys.executable, "-m", "hydrocli", "sweep", str(ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"),
           "seed=range(1,7)", "duration=150", "-j", "2", "--runs-dir", str(runs), "--name", "k"]
    p = subprocess.Popen(cmd, env=dict(os.environ, PYTHONPATH=str(ROOT), **{mark: "1"}), cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _first_row(journal)  # (a point: about 1.3 s; the first one done, the next two running)
        assert p.poll() is None
        time.sleep(0.2)
        killed = time.time()
        os.killpg(p.pid, signal.SIGTERM)
        out, err = p.communicate(timeout=60)
    finally:
        _kill_marked(mark)
    assert p.returncode == 130 and "Traceback" not in err, err
    rows = {}
    for line in journal.read_text().splitlines():
        row = json.loads(line)
        rows[row["key"]] = row
    stopped = [r for r in rows.values() if r.get("state") == "interrupted"]
    assert stopped and all(not str(r.get("reason", "")).startswith("interrupted by") for r in stopped), stopped
    # no worker started a point after the SIGTERM (a queued one): every done point had started before it
    started = [datetime.fromisoformat(r["finished"].replace("Z", "+00:00")).timestamp() - r["wall_s"]
               for r in rows.values() if r.get("state") == "done"]
    assert all(s < killed + 0.01 for s in started), (killed, started)
    deadline = time.monotonic() + 5
    while _alive_with(mark) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _alive_with(mark) == []
