"""The CLI pauses Python's cyclic collector through start-up and the loop (hydrocli.run.lifecycle,
issue 8): what makes that safe, and where it is resumed."""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import threading
import time

import pytest
from typer.testing import CliRunner

import hydrocli.run.runner as runner_mod
from conftest import CONFIGS, OPEN_LOOP_SINE, ROOT, SHIPPED_CONFIGS
from hydrocli.run import lifecycle
from hydrocli.cli import app
from hydrocli.config import load_config

SIM_PRESETS = [p for p in SHIPPED_CONFIGS if load_config(p).backend.type == "sim"]


@pytest.fixture
def restored_gc():
    """Leave the collector as the test found it (enabled, nothing frozen, not paused)."""
    was = gc.isenabled()
    yield
    lifecycle._paused = False
    gc.unfreeze()
    (gc.enable if was else gc.disable)()


def _cyclic_garbage_of_the_loop(monkeypatch, cfg, tmp_path) -> int:
    """Objects in reference cycles that one run's loop leaves behind (collector off in it)."""
    loop = runner_mod.run_loop
    got = {}

    def counted(*a, **k):
        gc.collect()
        gc.disable()
        try:
            return loop(*a, **k)
        finally:
            got["n"] = gc.collect()
            gc.enable()

    # (warm first: the first run of a kind in a process leaves a one-time few hundred objects
    # from numba loading its kernels, e.g. 739 for the first numba run, 7 for a next kind)
    runner_mod.execute(cfg.model_copy(update={"duration": 0.1}), tmp_path / "warm")
    monkeypatch.setattr(runner_mod, "run_loop", counted)
    out = runner_mod.execute(cfg, tmp_path / "runs")
    assert out.status == "complete", out.reason
    return got["n"]


@pytest.mark.slow
@pytest.mark.parametrize("path", SIM_PRESETS, ids=lambda p: p.stem)
def test_the_loop_of_every_sim_preset_makes_no_cyclic_garbage(path, tmp_path, monkeypatch, restored_gc):
    # (3 s of each: every part's kernels and Python objects run; the long run is below)
    assert _cyclic_garbage_of_the_loop(monkeypatch, load_config(path, ["duration=3"]), tmp_path) == 0


@pytest.mark.slow
def test_a_long_loop_makes_none_either(tmp_path, monkeypatch, restored_gc):
    cfg = load_config(CONFIGS / "rig_ch4_pressure_tracking.yaml", ["duration=60"])  # 15 hand-overs of rows
    assert _cyclic_garbage_of_the_loop(monkeypatch, cfg, tmp_path) == 0


def test_the_check_itself_sees_cyclic_garbage(tmp_path, monkeypatch, restored_gc):
    """A loop that does leave a cycle behind is counted (so the tests above can fail)."""
    step = runner_mod.run_loop

    def leaky(*a, **k):
        for _ in range(5):
            node: dict = {}
            node["self"] = node
        return step(*a, **k)

    monkeypatch.setattr(runner_mod, "run_loop", leaky)
    assert _cyclic_garbage_of_the_loop(monkeypatch, load_config(OPEN_LOOP_SINE, ["duration=0.5"]), tmp_path) >= 5


def test_pause_and_resume_freeze_what_exists_and_collect_again(restored_gc):
    lifecycle.pause()
    assert not gc.isenabled() and lifecycle.paused()
    frozen_before = gc.get_freeze_count()
    lifecycle.resume()
    assert gc.isenabled() and not lifecycle.paused() and gc.get_freeze_count() > frozen_before
    lifecycle.resume()  # twice: nothing more
    assert gc.isenabled()


def test_a_process_that_never_paused_is_left_alone(restored_gc):
    gc.disable()  # a user's own choice (or a rig loop's)
    lifecycle.resume()
    assert not gc.isenabled() and gc.get_freeze_count() == 0


def test_run_resumes_after_its_loop_and_short_commands_stay_paused(tmp_path, restored_gc, monkeypatch):
    runs = tmp_path / "runs"
    seen = {}
    loop = runner_mod.run_loop

    def watched(*a, **k):
        seen["paused in the loop"] = lifecycle.paused() and not gc.isenabled()
        return loop(*a, **k)

    monkeypatch.setattr(runner_mod, "run_loop", watched)
    lifecycle.pause()  # what hydrocli.cli.entry does first
    r = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), "duration=0.5", "--runs-dir", str(runs)])
    assert r.exit_code == 0, r.output
    assert seen["paused in the loop"] and gc.isenabled() and not lifecycle.paused()

    lifecycle.pause()
    for args in (["list", "--runs-dir", str(runs)], ["validate", str(OPEN_LOOP_SINE)], ["--help"]):
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 0, r.output
        assert lifecycle.paused() and not gc.isenabled(), args


@pytest.mark.parametrize("args", [["plot", "no-such-run"], ["sweep", "status", "no-such-sweep"],
                                  ["watch", "no-such-run"], ["identify", "no-such-run"]], ids=lambda a: a[0])
def test_long_or_drawing_commands_resume_before_they_start(args, tmp_path, restored_gc):
    lifecycle.pause()
    r = CliRunner().invoke(app, [*args, "--runs-dir", str(tmp_path)])
    assert r.exit_code == 2, r.output  # (no such run: the command started, and said so)
    assert gc.isenabled() and not lifecycle.paused()


# ---------------------------------------------------------------- the exit


def test_a_clean_short_command_may_end_without_finalization(monkeypatch):
    monkeypatch.setattr(lifecycle, "_command", "list")
    monkeypatch.setattr(sys, "gettrace", lambda: None)  # (pytest-cov or a debugger may trace this process)
    monkeypatch.setattr(sys, "getprofile", lambda: None)
    assert lifecycle.why_not_exit_now() == ""


@pytest.mark.parametrize("case", ["not short", "thread", "child", "hdf5", "tracer"])
def test_anything_that_needs_the_interpreter_s_exit_keeps_it(case, monkeypatch, tmp_path):
    monkeypatch.setattr(lifecycle, "_command", "list")
    monkeypatch.setattr(sys, "gettrace", lambda: None)
    monkeypatch.setattr(sys, "getprofile", lambda: None)
    release = threading.Event()
    keep = []
    if case == "not short":
        monkeypatch.setattr(lifecycle, "_command", "plot")
        want = "'plot' is not a command that ends without it"
    elif case == "thread":
        t = threading.Thread(target=release.wait)
        t.start()
        keep.append(t)
        want = "a thread that is not a daemon is alive"
    elif case == "child":
        import multiprocessing

        p = multiprocessing.get_context("spawn").Process(target=time.sleep, args=(30,), daemon=True)
        p.start()
        keep.append(p)
        want = "a child process is alive"
    elif case == "hdf5":
        import h5py

        keep.append(h5py.File(tmp_path / "open.h5", "w"))
        want = "an HDF5 file is open"
    else:
        monkeypatch.setattr(sys, "gettrace", lambda: (lambda *a: None))
        want = "a tracer or profiler is installed"
    try:
        assert lifecycle.why_not_exit_now() == want
        monkeypatch.setattr(lifecycle, "_command", "list")
        monkeypatch.setattr(sys, "gettrace", lambda: None)
    finally:
        release.set()
        for k in keep:
            if isinstance(k, threading.Thread):
                k.join()
            elif hasattr(k, "terminate"):
                k.terminate()
                k.join()
            else:
                k.close()
    assert lifecycle.why_not_exit_now() == ""


def test_exit_codes_are_python_s():
    assert [lifecycle.exit_code(c) for c in (None, 0, 3, 130)] == [0, 0, 3, 130]
    assert lifecycle.exit_code("a message") == 1


_PROBE = """
import atexit, os, sys
class Teardown:
    def __del__(self, write=os.write):
        write(2, b"finalized\\n")
keep = Teardown()  # deleted by the interpreter's module teardown, if it runs
atexit.register(lambda: sys.stderr.write("atexit ran\\n"))
sys.argv = ["hydroservo", *sys.argv[1:]]
from hydrocli.cli import entry
entry()
"""


#: the probe on a Python without CPython's private ``atexit._run_exitfuncs``
_PROBE_WITHOUT_RUN_EXITFUNCS = "import atexit\ndel atexit._run_exitfuncs\n" + _PROBE


def _probe(*args, cwd, probe=_PROBE):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", probe, *args], capture_output=True, text=True, env=env, cwd=cwd,
                          timeout=300)


@pytest.mark.slow
def test_a_short_command_ends_after_its_exit_handlers_without_finalization(tmp_path):
    runs = tmp_path / "runs"
    r = _probe("run", str(OPEN_LOOP_SINE), "duration=1", "--json", "--runs-dir", str(runs), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["status"] == "complete"  # the whole output, flushed
    assert "atexit ran" in r.stderr and "finalized" not in r.stderr
    (run,) = [d for d in runs.iterdir() if not d.name.startswith(".")]
    shown = _probe("show", run.name, "--config", "--runs-dir", str(runs), cwd=tmp_path)
    assert shown.returncode == 0 and shown.stdout.startswith("name: ch2_open_loop_sine")
    assert "atexit ran" in shown.stderr and "finalized" not in shown.stderr
    bad = _probe("run", str(tmp_path / "missing.yaml"), cwd=tmp_path)
    assert bad.returncode == 2 and "no such config file" in bad.stderr and "finalized" not in bad.stderr


#: the probe, telling whether the process ended through ``os._exit`` (``exit_now``)
_PROBE_EXIT = _PROBE.replace("from hydrocli.cli import entry", """_exit, _main = os._exit, os.getpid()
def _told(code):
    if os.getpid() == _main:  # (not a child of its: plot reads a run in a forked child)
        os.write(2, b"ended now\\n")
    _exit(code)
os._exit = _told
from hydrocli.cli import entry""")


@pytest.mark.slow
def test_a_sweep_ends_after_its_exit_handlers_without_finalization(tmp_path):
    runs = tmp_path / "runs"
    r = _probe("sweep", str(OPEN_LOOP_SINE), "seed=1,2", "duration=0.5", "-j", "2", "--json", "--runs-dir", str(runs),
               cwd=tmp_path, probe=_PROBE_EXIT)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["ran"] == 2  # the whole output, flushed
    assert "atexit ran" in r.stderr and "ended now" in r.stderr
    assert (runs / "sweeps" / "ch2_open_loop_sine" / "table.csv").read_text().count("\n") == 3


@pytest.mark.slow
def test_other_commands_exit_as_python_does(tmp_path):
    runs = tmp_path / "runs"
    made = _probe("run", str(OPEN_LOOP_SINE), "duration=0.5", "--json", "--runs-dir", str(runs), cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    r = _probe("plot", json.loads(made.stdout)["run_id"], "--out", str(tmp_path / "plots"), "--runs-dir", str(runs),
               cwd=tmp_path, probe=_PROBE_EXIT)
    assert r.returncode == 0, r.stderr
    assert "atexit ran" in r.stderr and "ended now" not in r.stderr


def test_without_cpython_s_exit_handler_runner_the_usual_exit_is_taken(monkeypatch):
    import atexit

    monkeypatch.setattr(lifecycle, "_command", "list")
    monkeypatch.setattr(sys, "gettrace", lambda: None)
    monkeypatch.setattr(sys, "getprofile", lambda: None)
    monkeypatch.delattr(atexit, "_run_exitfuncs")
    monkeypatch.setattr(os, "_exit", lambda code: pytest.fail("os._exit called"))
    assert lifecycle.exit_now(0) is None  # returned: the caller exits as usual


@pytest.mark.slow
def test_without_cpython_s_exit_handler_runner_a_command_gives_the_same_result(tmp_path):
    """The fallback of the private ``atexit._run_exitfuncs`` (hydrocli.run.lifecycle.exit_now): the
    interpreter's usual exit, with the same exit status, output and exit handlers; only the
    finalization it skipped now runs."""
    runs = tmp_path / "runs"
    out = {}
    for way, probe in (("fast", _PROBE), ("fallback", _PROBE_WITHOUT_RUN_EXITFUNCS)):
        r = _probe("run", str(OPEN_LOOP_SINE), "duration=1", "--json", "--runs-dir", str(runs / way), cwd=tmp_path,
                   probe=probe)
        assert r.returncode == 0, r.stderr
        assert "atexit ran" in r.stderr
        assert ("finalized" in r.stderr) == (way == "fallback"), r.stderr
        doc = json.loads(r.stdout)
        (run,) = [d for d in (runs / way).iterdir() if not d.name.startswith(".")]
        shown = _probe("show", run.name, "--config", "--runs-dir", str(runs / way), cwd=tmp_path, probe=probe)
        bad = _probe("run", str(tmp_path / "missing.yaml"), cwd=tmp_path, probe=probe)
        out[way] = (doc["status"], doc["metrics"], shown.returncode, shown.stdout, bad.returncode, bad.stderr.splitlines()[0])
    assert out["fast"][0] == "complete" and out["fast"][1] and out["fast"][2] == 0 and out["fast"][4] == 2
    assert out["fallback"] == out["fast"]


def test_a_monitoring_tool_keeps_the_interpreter_s_exit(monkeypatch):
    """Python 3.12+: cProfile, coverage (sysmon) and debuggers register with sys.monitoring,
    and sys.getprofile() no longer shows them."""

    class Monitoring:
        def __init__(self, tools):
            self.tools = tools

        def get_tool(self, i):
            return self.tools.get(i)

    monkeypatch.setattr(lifecycle, "_command", "list")
    monkeypatch.setattr(sys, "gettrace", lambda: None)
    monkeypatch.setattr(sys, "getprofile", lambda: None)
    monkeypatch.setattr(sys, "monitoring", Monitoring({}), raising=False)
    assert lifecycle.why_not_exit_now() == ""
    monkeypatch.setattr(sys, "monitoring", Monitoring({2: "cProfile"}), raising=False)
    assert lifecycle.why_not_exit_now() == "a tracer or profiler is installed"


def test_a_numba_compile_resumes_the_collector(restored_gc, monkeypatch):
    """A cache miss compiles for seconds and leaves ~100 000 objects in cycles: collect from then on."""
    from numba import njit

    monkeypatch.setattr(lifecycle, "_listening", False)
    lifecycle.pause()
    lifecycle.resume_when_numba_compiles()
    assert lifecycle.paused()

    @njit
    def fresh(x):  # (never cached: compiled now)
        return 2.0 * x + 1.0

    assert fresh(1.0) == 3.0
    assert gc.isenabled() and not lifecycle.paused()


_EMBED = """
import gc, sys
from hydrocli.cli import main
for args in (["list", "--runs-dir", sys.argv[1]], ["validate", sys.argv[2]]):
    sys.argv = ["hydroservo", *args]
    try:
        main()
    except SystemExit as exc:
        print("exit", exc.code, "gc", gc.isenabled(), "frozen", gc.get_freeze_count() > 0)
print("the script goes on")
"""


@pytest.mark.slow
def test_a_script_that_calls_main_keeps_its_process(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", _EMBED, str(tmp_path / "runs"), str(OPEN_LOOP_SINE)],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(("exit", "the script"))]
    assert lines == ["exit 0 gc True frozen False", "exit 0 gc True frozen False", "the script goes on"]


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="closes fd 1 before exec")
def test_a_process_started_with_stdout_closed_runs_and_says_nothing_on_stderr(tmp_path):
    """``hydroservo ... >&-``: Python's sys.stdout is None; the commands still run, without a traceback."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    runs = tmp_path / "runs"
    for args in (["run", str(OPEN_LOOP_SINE), "duration=0.5", "--json", "--runs-dir", str(runs)],
                 ["list", "--runs-dir", str(runs)]):
        r = subprocess.run([sys.executable, "-m", "hydrocli", *args], stderr=subprocess.PIPE, text=True, env=env,
                           cwd=tmp_path, timeout=300, preexec_fn=lambda: os.close(1))
        assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert [d for d in runs.iterdir() if not d.name.startswith(".")]


def test_an_interrupt_while_the_cli_loads_is_one_line_and_exit_130(monkeypatch, capsys):
    """The console script's entry (hydrocli.launch.main) installs the signal handlers before it
    imports the CLI, so a Ctrl-C while typer and click load is one line and exit 130, not a
    traceback of whichever module was importing."""
    import signal
    import sys

    from hydrocli import launch

    class Interrupting:
        def find_spec(self, name, path=None, target=None):
            if name == "hydrocli.cli":
                raise KeyboardInterrupt
            return None

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    monkeypatch.delitem(sys.modules, "hydrocli.cli", raising=False)
    monkeypatch.setattr(sys, "meta_path", [Interrupting(), *sys.meta_path])
    try:
        with pytest.raises(SystemExit) as exit_:
            launch.main()
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
    assert exit_.value.code == 130
    err = capsys.readouterr().err
    assert err == "interrupted (Ctrl-C) before the run started: nothing stored\n"
