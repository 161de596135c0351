"""The kernel cache is keyed per module (hydrocli.core.kernels): an edit to one kernel module
recompiles its kernels and those of the modules importing it, and loads every other one."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

#: compiles (or loads) three kernels of three modules; detailed.derivatives calls
#: friction.friction_force; prints {kernel: [cache hits, cache misses]}
CHILD = r"""
import json
import numpy as np
from hydrocli.model import friction, sensors
from hydrocli.model.plants import detailed
from hydrocli.model.params import PlantParams

friction.friction_force(0.01, 100.0, 225.0, 225.0, 240.0, 220.0, -1700.0, 0.1, 20.0, 0.005)
sensors.measure(0.1, np.zeros((3, 5)), np.zeros(3), 0)
detailed.derivatives(np.zeros(6), 0.5, *detailed.pack(PlantParams()), np.zeros(6))
out = {}
for name, f in (("friction", friction.friction_force), ("sensors", sensors.measure),
                ("detailed", detailed.derivatives)):
    out[name] = [sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values())]
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def package_copy(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("kernel_cache")
    shutil.copytree(ROOT / "hydrocli", tmp / "pkg" / "hydrocli",
                    ignore=shutil.ignore_patterns("__pycache__"))
    env = dict(os.environ, PYTHONPATH=str(tmp / "pkg"), NUMBA_CACHE_DIR=str(tmp / "cache"))
    env.pop("NUMBA_CACHE_LOCATOR_CLASSES", None)

    def run() -> dict:
        proc = subprocess.run([sys.executable, "-c", CHILD], env=env, cwd=tmp, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return json.loads(proc.stdout.strip().splitlines()[-1])

    def edit(rel: str) -> None:
        f = tmp / "pkg" / "hydrocli" / rel
        f.write_text(f.read_text() + "\n# an edit\n")

    return run, edit, tmp


@pytest.mark.slow
def test_an_edit_recompiles_the_edited_module_and_its_importers_only(package_copy):
    run, edit, tmp = package_copy
    first = run()
    assert all(miss >= 1 and hit == 0 for hit, miss in first.values()), first  # a cold cache
    again = run()
    assert all(hit >= 1 and miss == 0 for hit, miss in again.values()), again  # all loaded
    # the kernels live in one folder per module (per checkout), under NUMBA_CACHE_DIR
    assert len(list((tmp / "cache").glob("kernels-*/*/model/friction/friction.friction_force-*.nbi"))) == 1
    assert len(list((tmp / "cache").glob("kernels-*/*/model/plants/detailed/detailed.derivatives-*.nbi"))) == 1

    edit("model/sensors.py")  # nothing imports sensors among these
    after = run()
    assert after["sensors"][1] >= 1, after
    assert after["friction"] == [after["friction"][0], 0] and after["friction"][0] >= 1, after
    assert after["detailed"][1] == 0, after

    edit("model/friction.py")  # detailed imports friction and embeds friction_force
    after = run()
    assert after["friction"][1] >= 1 and after["detailed"][1] >= 1, after
    assert after["sensors"][1] == 0, after


def test_module_key_follows_imports_transitively():
    from hydrocli.core import kernels

    pkg = kernels.PACKAGE

    def closure(rel):
        seen, todo = set(), [pkg / rel, *kernels._package_inits(pkg / rel)]
        while todo:
            g = todo.pop()
            if g not in seen:
                seen.add(g)
                todo.extend(kernels._imports(g) - seen)
        return {g.relative_to(pkg).as_posix() for g in seen}

    assert closure("model/friction.py") == {"__init__.py", "core/__init__.py", "core/files.py", "core/jit.py",
                                            "core/kernels.py", "model/__init__.py", "model/friction.py"}
    sim = closure("backends/sim.py")
    # from hydrocli.model.plants import adaptive, integrator: the package and both submodules, and
    # what they import in turn (detailed -> friction)
    assert {"model/plants/__init__.py", "model/plants/adaptive.py", "model/plants/integrator.py",
            "model/plants/detailed.py", "model/friction.py", "model/sensors.py", "model/layout.py"} <= sim
    assert "storage/store.py" not in sim and "cli/__init__.py" not in sim
    assert kernels.module_key(pkg / "model/friction.py") != kernels.module_key(pkg / "model/sensors.py")


def test_the_compile_notice_is_said_once_when_numba_compiles():
    from numba import njit

    from hydrocli.core.kernels import NOTICE, compile_notice

    said = []
    stop = compile_notice(said.append)
    try:
        @njit
        def fresh(x):
            return x * 2.0

        @njit
        def fresh2(x):
            return x * 3.0

        fresh(1.0)
        fresh2(1.0)
        assert said == [NOTICE]
    finally:
        stop()
    said.clear()

    @njit
    def later(x):
        return x - 1.0

    later(1.0)
    assert said == []


#: a short closed-loop run through the compiled tick; prints its rows' digest, the locator
#: numba chose for a kernel and where it caches, and the cache hits and misses of the kernels
FALLBACK_CHILD = r"""
import hashlib, json, sys
from hydrocli.model import friction
from hydrocli.config import load_config
from hydrocli.core.kernels import compile_notice
from hydrocli.run.runner import simulate

compiled = []
compile_notice(compiled.append)  # (said once, at the first compile of any kernel)
res = simulate(load_config(sys.argv[1], ["duration=0.5"]))
kernel = friction.friction_force  # (inlined in the run's tick: called here on its own)
kernel(0.01, 100.0, 225.0, 225.0, 240.0, 220.0, -1700.0, 0.1, 20.0, 0.005)
print(json.dumps({"status": res.status, "rows": hashlib.sha256(res.data.tobytes()).hexdigest(),
                  "compiled": bool(compiled), "locator": type(kernel._cache._impl.locator).__name__,
                  "cache": kernel._cache._cache_path, "hits": sum(kernel.stats.cache_hits.values()),
                  "misses": sum(kernel.stats.cache_misses.values())}))
"""


@pytest.mark.slow
def test_the_fallback_cache_compiles_and_gives_the_locator_s_results(tmp_path):
    """Where numba's private locator list cannot be used (here: the user set
    NUMBA_CACHE_LOCATOR_CLASSES), the kernels cache in one package-keyed NUMBA_CACHE_DIR: they
    compile, load from it the next time, and compute the rows the per-module locator computes."""
    import hashlib

    import numba.core.caching

    from conftest import CLOSED_LOOP_SINE
    from hydrocli.core import kernels
    from hydrocli.config import load_config
    from hydrocli.run.runner import simulate

    # this process: the per-module locator
    assert "NUMBA_CACHE_LOCATOR_CLASSES" not in os.environ
    assert numba.core.caching.CacheImpl._locator_classes[0].__name__ == "KernelLocator"
    here = simulate(load_config(CLOSED_LOOP_SINE, ["duration=0.5"]))
    assert here.status == "complete" and here.data.shape[0] == 500

    env = dict(os.environ, PYTHONPATH=str(ROOT), XDG_CACHE_HOME=str(tmp_path / "xdg"),
               NUMBA_CACHE_LOCATOR_CLASSES="UserProvidedCacheLocator")  # numba's NUMBA_CACHE_DIR locator
    env.pop("NUMBA_CACHE_DIR", None)

    def child() -> dict:
        proc = subprocess.run([sys.executable, "-c", FALLBACK_CHILD, str(CLOSED_LOOP_SINE)], env=env, cwd=tmp_path,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return json.loads(proc.stdout.strip().splitlines()[-1])

    cold, warm = child(), child()
    import hydrocli

    folder = tmp_path / "xdg" / "hydroservo" / f"numba-{hydrocli.__version__}-{kernels.package_key()[:16]}"
    for got in (cold, warm):
        assert got["status"] == "complete" and got["locator"] == "UserProvidedCacheLocator"
        assert Path(got["cache"]).is_relative_to(folder), got["cache"]
        assert got["rows"] == hashlib.sha256(here.data.tobytes()).hexdigest()  # the same bits (same machine)
    assert cold["compiled"] and cold["misses"] >= 1 and cold["hits"] == 0  # compiled into the fallback folder
    assert not warm["compiled"] and warm["hits"] >= 1 and warm["misses"] == 0  # and loaded from it
    assert list(folder.rglob("*.nbi"))


def test_a_numba_without_the_locator_list_takes_the_fallback():
    """``_install`` only touches numba's private ``CacheImpl._locator_classes`` when it is there:
    otherwise it says so (setup_cache then takes the package-keyed folder tested above)."""
    import types

    import numba.core.caching as caching

    from hydrocli.core import kernels

    assert kernels._install(types.SimpleNamespace(), "unused") is False
    no_list = types.SimpleNamespace(_CacheLocator=caching._CacheLocator,
                                    CacheImpl=types.SimpleNamespace(_locator_classes=()))
    assert kernels._install(no_list, "unused") is False
    hooked = types.SimpleNamespace(_CacheLocator=caching._CacheLocator,
                                   CacheImpl=types.SimpleNamespace(_locator_classes=[]))
    assert kernels._install(hooked, "unused") is True
    assert [c.__name__ for c in hooked.CacheImpl._locator_classes] == ["KernelLocator"]


BLAS_CHILD = """
import sys
import numpy as np
import hydrocli
from hydrocli.judge import fit_kernels
assert fit_kernels.all_finite(np.ones(3))  # numba's target set up: a kernel loaded
import numba.np.arraymath as arraymath, numba.np.linalg as linalg
out = {"setup_loaded_scipy_linalg": "scipy.linalg" in sys.modules, "have_blas": arraymath._HAVE_BLAS,
       "restored": arraymath.ensure_blas is linalg.ensure_blas and not hasattr(linalg.ensure_blas, "real")}
from numba import njit

@njit
def dot(a, b):
    return np.dot(a, b)

out["dot"] = float(dot(np.arange(3.0), np.arange(3.0)))
out["dot_loaded_scipy_linalg"] = "scipy.linalg" in sys.modules
print(json.dumps(out) if (json := __import__("json")) else "")
"""


@pytest.mark.slow
def test_numbas_setup_finds_blas_without_importing_scipy_linalg_and_a_blas_kernel_still_works():
    """The first kernel of a process sets numba's target up without scipy.linalg (0.08 s of
    CPU); numba still knows BLAS is there, and a kernel calling np.dot imports it then."""
    proc = subprocess.run([sys.executable, "-c", BLAS_CHILD], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out == {"setup_loaded_scipy_linalg": False, "have_blas": True, "restored": True, "dot": 5.0,
                   "dot_loaded_scipy_linalg": True}


def test_two_saves_of_one_kernels_index_at_once_keep_both_overloads(tmp_path):
    """numba's ``IndexDataCacheFile.save`` reads the index, adds its entry and writes it back,
    then writes the data: two processes saving two overloads at once lost one entry in 14 of 40
    pairs (two workers compiling a fresh cache).  The package holds each save under a lock of
    the index (hydrocli.core.kernels._lock_index_files): here the first save is held just after
    it read the index, and the second must wait for it, so both entries and their data stay."""
    import threading

    from hydrocli.core import jit

    jit.ready()  # (numba imported: its caching module, with the lock installed)
    from numba.core import caching

    assert getattr(caching.IndexDataCacheFile, "_hydrocli_locked", False)
    first = caching.IndexDataCacheFile(str(tmp_path), "k-1.py311", "stamp")
    second = caching.IndexDataCacheFile(str(tmp_path), "k-1.py311", "stamp")
    read, go = threading.Event(), threading.Event()
    load_index = first._load_index

    def read_then_wait():
        out = load_index()
        read.set()
        go.wait(10)
        return out

    first._load_index = read_then_wait
    a = threading.Thread(target=first.save, args=(("sig_a",), b"code a"))
    a.start()
    assert read.wait(10)
    b = threading.Thread(target=second.save, args=(("sig_b",), b"code b"))
    b.start()
    b.join(0.3)
    waited = b.is_alive()  # (the second save waits while the first holds the index)
    go.set()
    a.join(10)
    b.join(10)
    assert waited
    assert second.load(("sig_a",)) == b"code a" and second.load(("sig_b",)) == b"code b"
