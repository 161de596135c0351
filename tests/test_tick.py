"""The engine's tick, interpreted and compiled (issue 8): one function (``engine.ticks``), two
executors, the same rows bit for bit; faults and interrupts end alike."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from numba import njit

from conftest import CONFIGS, OPEN_LOOP_SINE, REDUCED_OPEN_LOOP, ROOT, short
from hydrocli.run import engine, judging, runner
from hydrocli.config import load_config
from hydrocli.model.controllers.open_loop import OpenLoop, TickArgs
from hydrocli.model.estimators import observe_step
from hydrocli.core.kernels import Kernel
from test_substeps import PINNED


def _run(cfg, tick, ex=None, **kw):
    ex = ex or runner.build(cfg)
    return engine.run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit,
                           ex.ref_unit, tick=tick, **kw)


def _same(a, b) -> None:
    assert a.names == b.names
    assert (a.status, a.reason, a.ticks_done, a.way_out) == (b.status, b.reason, b.ticks_done, b.way_out)
    assert a.data.shape == b.data.shape
    for i, name in enumerate(a.names):
        assert np.array_equal(a.data[:, i], b.data[:, i], equal_nan=True), name


@pytest.mark.parametrize("preset", sorted(PINNED))
def test_every_shipped_sim_preset_runs_the_same_rows_in_both_executors(preset):
    """Every shipped sim preset has a compiled tick, and it gives the interpreter's rows bit for
    bit (the compiled rows are also the pinned ones, tests/test_substeps.py)."""
    cfg = load_config(CONFIGS / f"{preset}.yaml", ["duration=1"])
    ex = runner.build(cfg)
    assert engine.compiled_tick(ex.backend, ex.controller) is not None
    comp = _run(cfg, "compiled", ex)
    assert comp.status == "complete"
    _same(comp, _run(cfg, "python"))


@pytest.mark.parametrize("preset,extra", [("ch2_open_loop_sine", []),
                                          ("rig_ch6_force_tracking_1hz", ["duration=0.5"]),
                                          ("reduced_backstepping", [])])
def test_substeps_auto_and_any_chunking_give_the_same_rows(preset, extra):
    """substeps: auto (its own advance kernel and log column), small blocks and progress points
    that cut the compiled chunks anywhere: still the interpreter's rows."""
    cfg = load_config(CONFIGS / f"{preset}.yaml", ["duration=1", "substeps=auto", *extra])
    ref = _run(cfg, "python")
    assert "substeps_used" in ref.names
    seen = []
    _same(ref, _run(cfg, "compiled", block=333, progress=seen.append, progress_every=70))
    assert seen[:3] == [0, 70, 140] and seen[-1] == cfg.n_ticks  # progress(k) after tick k, then the end


def test_a_diverging_plant_ends_at_the_same_tick_with_the_same_rows():
    cfg = short(REDUCED_OPEN_LOOP, 0.5, "plant.params.m=1e-6")
    py, comp = _run(cfg, "python", block=64), _run(cfg, "compiled", block=64)
    assert comp.status == "failed" and comp.way_out == "fault" and "diverged" in comp.reason
    assert 0 < comp.ticks_done < cfg.n_ticks and comp.ticks_done % 64  # mid-block
    _same(py, comp)


# ---- a controller of its own with a kernel (any part may provide one): NaN at tick 10


@njit(cache=False)
def nan_at_ten(k, y, r, r_dot, a):
    observe_step(a.op, a.of, a.ost, y, a.z, a.log, k % a.log.shape[0])
    return np.nan if k == 10 else r


class NanAtTen(OpenLoop):
    def step(self, k, y, r, r_dot):
        self._last = k % self.log.shape[0]
        return nan_at_ten(k, y, r, r_dot, TickArgs(**self._observer_args(), log=self.log))

    def _tick_kernel(self):
        return Kernel(__name__, "nan_at_ten", lambda k0: TickArgs(**self._observer_args(), log=self.log))


@pytest.mark.slow
def test_a_non_finite_command_ends_at_the_same_tick_with_the_same_rows():
    cfg = short(OPEN_LOOP_SINE, 0.1)
    out = {}
    for tick in ("python", "compiled"):
        ex = runner.build(cfg)
        ex.controller = NanAtTen(cfg.controller, ex.params, cfg.T, cfg.reference.quantity)
        out[tick] = _run(cfg, tick, ex, block=7)
    comp = out["compiled"]
    assert comp.status == "failed" and "non-finite command" in comp.reason and "0.0100 s" in comp.reason
    assert comp.ticks_done == 11 and np.isnan(comp.signal("command")[10])
    assert np.isfinite(comp.signal("command")[:10]).all()
    _same(out["python"], comp)


def test_a_replaced_step_runs_in_the_interpreter(interrupt_at):
    """A test (or a subclass) that replaces a part's method gets the interpreter, which calls it."""
    interrupt_at(100)
    cfg = short(OPEN_LOOP_SINE, 1.0)
    ex = runner.build(cfg)
    assert engine.compiled_tick(ex.backend, ex.controller) is None
    with pytest.raises(ValueError, match="no compiled tick"):
        _run(cfg, "compiled", ex)
    res = runner.simulate(cfg)
    assert res.status == "interrupted" and res.ticks_done == 100


def test_a_rig_backend_has_no_compiled_tick():
    cfg = load_config(CONFIGS / "rig_ch6_force_tracking_1hz_daq.yaml", [])
    ex = runner.build(cfg)
    assert engine.compiled_tick(ex.backend, ex.controller) is None


@pytest.mark.slow
def test_an_interrupt_during_a_compiled_chunk_is_stored_as_interrupted_with_its_rows(tmp_path, monkeypatch):
    """SIGINT from another process while a compiled chunk runs: numba does not see it; the engine
    does, right after the chunk, and the run is stored interrupted with every tick done."""
    chunk = 60000  # about 0.15 s of compiled ticks
    runner.simulate(short(OPEN_LOOP_SINE, 0.01))  # load the kernels first (a signal there is before any tick)
    monkeypatch.setattr(engine, "COMPILED_CHUNK", chunk)
    real = engine.compiled_tick
    killer = subprocess.Popen(["sh", "-c", f"read x; sleep 0.03; kill -INT {os.getpid()}"], stdin=subprocess.PIPE)
    calls = []

    def armed(backend, controller):
        fast = real(backend, controller)
        block = fast.block

        def armed_block(k0):
            run, head = block(k0)

            def run_and_kill(*args):
                if not calls:  # the kill arrives while the first chunk runs
                    killer.stdin.write(b"go\n")
                    killer.stdin.flush()
                calls.append(args[3:6])
                return run(*args)

            return run_and_kill, head
        fast.block = armed_block
        return fast

    monkeypatch.setattr(engine, "compiled_tick", armed)
    try:
        out = runner.execute(short(OPEN_LOOP_SINE, 240.0), tmp_path, block=chunk)
    finally:
        killer.wait(timeout=30)
    assert calls[0] == (0, 0, chunk)
    assert out.status == "interrupted" and "Ctrl-C" in out.reason
    ticks = out.result.ticks_done
    assert ticks % chunk == 0 and 0 < ticks < 240000  # whole chunks: the one the signal met is kept
    from hydrocli import storage

    sig, _, attrs = storage.load_signals(out.path)
    assert attrs["status"] == "interrupted" and int(attrs["ticks"]) == ticks
    assert np.array_equal(sig["t"], np.arange(ticks) * 1e-3) and np.isfinite(sig["position"]).all()


#: a warm ``run`` in a fresh process: the numba compiles it triggered (0 with a warm cache)
CHILD = r"""
import json, sys
from numba.core import event

compiles = []


class Count(event.Listener):
    def on_start(self, ev):
        compiles.append(str(ev.data.get("dispatcher", "")))

    def on_end(self, ev):
        pass


event.register("numba:compile", Count())
from hydrocli.cli import app

try:
    app(["run", sys.argv[1], "--json", "--runs-dir", sys.argv[2]])
except SystemExit:
    pass
print(json.dumps(compiles))
"""


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["ch2_open_loop_sine", "rig_ch4_pressure_tracking"])
def test_a_warm_run_compiles_nothing(tmp_path, preset):
    """The compiled tick is a cached kernel like the others: the second process loads everything."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-c", CHILD, str(CONFIGS / f"{preset}.yaml"), str(tmp_path / "runs")]
    for attempt in range(2):  # the first may compile (a cold cache)
        p = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        compiles = json.loads(p.stdout.strip().splitlines()[-1])
    assert compiles == []
    assert len([d for d in (tmp_path / "runs").iterdir() if not d.name.startswith(".")]) == 2  # (not the index)


def test_a_composition_that_fails_ends_the_run_like_any_exception(monkeypatch):
    """Composing the compiled tick happens inside the loop's ways out: the safe stop, a failed run."""
    from hydrocli.backends.sim import SimBackend
    from hydrocli.run import engine

    def broken(*a):
        raise RuntimeError("no composition")

    stops = []
    stop = SimBackend.stop
    monkeypatch.setattr(engine, "tick_runner", broken)  # (the engine's name for core.kernels.tick_runner)
    monkeypatch.setattr(SimBackend, "stop", lambda self: (stops.append(1), stop(self)))
    res = _run(short(OPEN_LOOP_SINE, 0.1), "auto")
    assert res.status == "failed" and res.way_out == "exception" and "no composition" in res.reason
    assert res.ticks_done == 0 and stops == [1]


def test_ctrl_c_while_the_metrics_are_computed_says_one_line(tmp_path, monkeypatch):
    """A faster loop makes a late Ctrl-C more likely to land in the metrics (tests/test_crash.py
    hits it): the run is stored interrupted and the CLI says so in one line, no 'not stable'."""
    from typer.testing import CliRunner

    from hydrocli.cli import app

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(judging, "judge", interrupted)
    res = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), "duration=0.2", "--runs-dir", str(tmp_path)])
    assert res.exit_code == 130
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and not ln.startswith("note:")]
    assert len(lines) == 1 and "interrupted" in lines[0] and "while the metrics were computed" in lines[0], lines


def test_an_edit_to_a_composed_module_makes_a_new_composition(tmp_path, monkeypatch):
    """The composition's file is named by the module keys of the engine and the parts' modules
    (hydrocli.core.kernels.module_key: a module and what it imports): an edit to any of them gives a
    new file, so a stale compiled tick is never loaded."""
    from pathlib import Path

    from hydrocli.core import kernels

    cfg = short(OPEN_LOOP_SINE, 0.01)
    ex = runner.build(cfg)
    sample, advance = ex.backend.tick_kernels()
    step = ex.controller.tick_kernel()
    monkeypatch.setattr(kernels, "_GENERATED", [tmp_path])
    real_key = kernels.module_key
    for edited in (None, "sim.py", "open_loop.py", "engine.py"):
        monkeypatch.setattr(kernels, "_RUNNERS", {})
        monkeypatch.setattr(kernels, "module_key", lambda f, e=edited: real_key(f) + ("*" if Path(f).name == e else ""))
        kernels.tick_runner(sample, step, advance)
    files = sorted(tmp_path.glob("tick_*.py"))
    assert len(files) == 4
    assert all("from hydrocli.run.engine import bind_tick" in f.read_text() for f in files)
