"""The parts' kernels are declared through hydrocli.core.jit: numba is imported only when a kernel
is first needed, so validating configs (a sweep's parent: every point; ``validate``, which builds
the parts too) never loads it, and
the first kernel used makes every declared kernel its dispatcher, in place."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types

import numpy as np
import pytest

from conftest import ROOT
from hydrocli.core import jit

CHILD = r'''
import json, sys
from pathlib import Path
from hydrocli.core import jit
from hydrocli.sweep import spec as sspec
import hydrocli.sweep.run, hydrocli.sweep.executors, hydrocli.run.runner  # (what a sweep's parent imports)
spec = sspec.from_cli(Path("configs/rig_ch4_pressure_tracking.yaml"), ["seed=range(0,20)", "k3=250,500"], name="x")
points = spec.build()
from hydrocli.run import lifecycle
from hydrocli.run.build import build
lifecycle.pause()  # (as the CLI starts: the collector paused, resumed by numba's first compile)
build(points[0].cfg)  # (what validate does: the parts built, no kernel made)
before = {"numba": "numba" in sys.modules, "llvmlite": "llvmlite" in sys.modules, "pending": jit.pending(),
          "points": len(points), "waiting": len(jit._THEN)}
from hydrocli.judge import fit_kernels
from hydrocli.model import friction
from hydrocli.run import runner
import numpy as np
ok = bool(fit_kernels.all_finite(np.ones(4)))  # the first kernel used: numba set up, every kernel made
after = {"numba": "numba" in sys.modules, "pending": jit.pending(), "ok": ok, "waiting": len(jit._THEN),
         "friction": type(friction.friction_force).__name__, "fit": type(fit_kernels.gram).__name__}
res = runner.simulate(points[0].cfg.model_copy(update={"duration": 0.05}))
after["status"], after["ticks"] = res.status, int(res.ticks_done)
print(json.dumps({"before": before, "after": after}))
'''


@pytest.mark.slow
def test_validating_a_sweeps_points_loads_no_numba_and_the_first_kernel_makes_them_all():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, cwd=ROOT, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["before"] == {"numba": False, "llvmlite": False, "pending": got["before"]["pending"], "points": 40,
                             "waiting": 1}  # (the collector's listener for numba's compile events)
    assert got["before"]["pending"] > 40  # (every part's kernels, declared and waiting)
    assert got["after"] == {"numba": True, "pending": 0, "ok": True, "waiting": 0, "friction": "CPUDispatcher",
                            "fit": "CPUDispatcher", "status": "complete", "ticks": 50}


def _fake_module(name: str) -> types.ModuleType:
    mod = types.ModuleType(name)
    sys.modules[name] = mod
    return mod


def test_deferred_kernels_become_dispatchers_where_they_are_named(monkeypatch):
    """Declared before numba: Deferred objects; ``ready()`` makes each its dispatcher in its own
    module, in another module that imported it by name and in a class attribute, so a kernel
    that calls another (a global, as numba needs) compiles; attributes and calls go through."""
    pytest.importorskip("numba")
    monkeypatch.setattr(jit, "_PENDING", [])  # (this test's kernels alone)
    a = _fake_module("hydrocli._jit_probe_a")
    b = _fake_module("hydrocli._jit_probe_b")
    try:
        code = compile("def twice(x):\n    return 2.0 * x\n\ndef four_times(x):\n    return twice(twice(x))\n",
                       "<jit probe>", "exec")
        exec(code, a.__dict__)
        with monkeypatch.context() as m:
            m.setattr(jit, "_numba_ready", lambda: None)  # (as in a process that has not imported numba)
            a.twice = jit.njit(cache=False)(a.twice)
            a.four_times = jit.njit(a.four_times)
        assert type(a.twice) is jit.Deferred and jit.pending() == 2
        b.four_times = a.four_times  # from hydrocli._jit_probe_a import four_times
        b.Holder = type("Holder", (), {"kernel": a.twice, "__module__": b.__name__})
        assert b.four_times(1.5) == 6.0  # the first use: every deferred kernel made, in declaration order
        assert jit.pending() == 0
        for k in (a.twice, a.four_times, b.four_times, b.Holder.kernel):
            assert type(k).__name__ == "CPUDispatcher", k
        assert b.four_times is a.four_times and b.Holder.kernel is a.twice
        assert a.four_times(np.float64(0.25)) == 1.0 and a.four_times.py_func.__name__ == "four_times"
    finally:
        sys.modules.pop(a.__name__, None)
        sys.modules.pop(b.__name__, None)


def test_njit_refuses_an_eager_signature():
    with pytest.raises(TypeError, match="keyword options"):
        jit.njit("float64(float64)")
