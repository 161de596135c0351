"""The part contract: every registered plant and controller, and the sim backend, declare their
layouts once, pack by name with a completeness check, type their flags, and give every kernel
its role's fixed signature; the per-plant kernels never share a numba cache index."""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import OPEN_LOOP_SINE, REDUCED_OPEN_LOOP, ROOT
from hydrocli.core.kernels import SIGNATURES, variant
from hydrocli.model.controllers import REGISTRY
from hydrocli.model.estimators import Observer
from hydrocli.model.layout import layout, pack, pack_flags, unpack
from hydrocli.model.params import PlantParams
from hydrocli.model.plants import KERNELS, PLANTS, adaptive, integrator, spec
from hydrocli.run import runner
from test_contracts import controller_experiment


def _params_of(fn):
    return tuple(inspect.signature(getattr(fn, "py_func", fn)).parameters)


def _check_layout(lay, flags: bool) -> None:
    """``lay`` packs every name once, refuses a missing or an unknown name, and round-trips."""
    if lay is None:
        return
    names = lay._fields
    assert list(lay) == list(range(len(names)))  # indices 0..n-1, in order
    put = pack_flags if flags else pack
    full = {n: (i % 2 == 0) if flags else float(i) + 0.5 for i, n in enumerate(names)}
    vec = put(lay, full)
    assert vec.dtype == (np.int64 if flags else np.float64) and vec.shape == (len(names),)
    assert unpack(lay, vec) == {n: int(v) if flags else v for n, v in full.items()}
    if names:
        with pytest.raises(ValueError, match="missing"):
            put(lay, {n: v for n, v in full.items() if n != names[0]})
    with pytest.raises(ValueError, match="unknown"):
        put(lay, {**full, "no_such_name": 1})


def test_pack_refuses_float_flags_and_duplicate_names():
    F = layout("F", ("a", "b"))
    with pytest.raises(TypeError, match="a flag is a bool or an int"):
        pack_flags(F, {"a": True, "b": 0.5})
    with pytest.raises(ValueError, match="duplicate"):
        layout("G", ("a", "a"))


# ---------------------------------------------------------------- plants


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_every_plant_declares_its_layouts_once(name):
    s = spec(name)
    _check_layout(s.params, flags=False)
    _check_layout(s.flags, flags=True)
    assert s.state is integrator.X
    p, f = PLANTS[name].pack(PlantParams())
    assert p.dtype == np.float64 and p.shape == (len(s.params),)
    assert f.dtype == np.int64 and f.shape == (len(s.flags),)
    assert unpack(s.params, p) == {n: getattr(PlantParams(), n) for n in s.params._fields}


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_every_plant_kernel_has_the_fixed_signature(name):
    s = spec(name)
    assert set(s.kernels) == set(KERNELS)
    for role, fn in s.kernels.items():
        assert _params_of(fn) == KERNELS[role], (name, role)


def test_the_plants_flags_are_typed():
    _, f = PLANTS["detailed"].pack(PlantParams(), valve="first_order", spring="contact")
    D = PLANTS["detailed"].F
    assert f.dtype == np.int64 and f[D.second_order] == 0 and f[D.contact] == 1
    _, f = PLANTS["detailed"].pack(PlantParams())
    assert f[D.second_order] == 1 and f[D.contact] == 0


def test_each_plant_s_kernels_have_their_own_cache_index():
    """The variants of one generic kernel for two plants are two numba functions with two index
    files (a shared index, rewritten whole by whichever process saves last, can name the other
    plant's machine code)."""
    seen = {}
    for name, plant in sorted(PLANTS.items()):
        for mod, fn in ((integrator, "advance"), (adaptive, "advance")):
            d = getattr(variant(mod, plant=plant), fn)
            assert d.py_func.__globals__["plant"] is plant
            seen[(mod.__name__, fn, name)] = d._cache._cache_file._index_path
    assert len(set(seen.values())) == len(seen), seen
    assert integrator.for_plant(PLANTS["detailed"]) is integrator.for_plant(PLANTS["detailed"])


# ---------------------------------------------------------------- controllers and the backend


@pytest.mark.parametrize("plant_model", sorted(PLANTS))
@pytest.mark.parametrize("controller_name", sorted(REGISTRY))
def test_every_controller_declares_its_layouts_and_a_fixed_step(controller_name, plant_model):
    ex = runner.build(controller_experiment(controller_name, plant_model))
    c = ex.controller
    s = c.spec()
    _check_layout(s.params, flags=False)
    _check_layout(s.flags, flags=True)
    _check_layout(s.state, flags=False)
    if s.params is not None:
        assert c.params.shape == (len(s.params),) and c.params.dtype == np.float64
    if s.flags is not None:
        assert c.flags.shape == (len(s.flags),) and c.flags.dtype == np.int64
    if s.state is not None:
        assert c.state.shape == (len(s.state),)
    assert tuple(n for n, _, _ in s.log) == tuple(n for n, _, _ in c.signals)
    ob = c.observer
    _check_layout(Observer.params_layout, flags=False)
    _check_layout(Observer.flags_layout, flags=True)
    assert ob.params.shape == (len(Observer.params_layout),) and ob.flags.dtype == np.int64
    k = c.tick_kernel()
    assert k is not None and _params_of(s.kernels["step"]) == SIGNATURES["step"]
    a = k.args(0)
    assert hasattr(a, "_fields"), "a step kernel takes the part's arrays as one NamedTuple"
    for field, value in zip(a._fields, a):
        if isinstance(value, np.ndarray) and field in ("bf", "of", "cf", "f"):
            assert value.dtype == np.int64, field  # flags are typed


@pytest.mark.parametrize("preset", [OPEN_LOOP_SINE, REDUCED_OPEN_LOOP])
def test_the_sim_backend_s_kernels_have_the_fixed_signatures(preset):
    from conftest import short

    ex = runner.build(short(preset, 0.01))
    sample, advance = ex.backend.tick_kernels()
    for role, k in (("sample", sample), ("advance", advance)):
        fn = getattr(sys.modules[k.module], k.name)
        assert _params_of(fn) == SIGNATURES[role], (role, k)
        assert hasattr(k.args(0), "_fields")
    assert sample.module == "hydrocli.backends.sim__" + ex.backend.plant.__name__.rpartition(".")[2]


def test_each_composition_s_tick_has_a_name_of_its_own():
    """numba names compiled code by module, qualified name, argument types and a per-process
    counter; the two plants' compositions take the same argument types, so their ``ticks`` must
    differ by name, or a process that loads both from the cache (compiled in two processes)
    could run one plant's tick on the other's arrays."""
    from conftest import short
    from hydrocli.run.engine import compiled_tick

    runs = {}
    for preset in (OPEN_LOOP_SINE, REDUCED_OPEN_LOOP):
        ex = runner.build(short(preset, 0.01))
        run = compiled_tick(ex.backend, ex.controller).run
        runs[preset] = sys.modules[run.py_func.__module__]._ticks.py_func.__qualname__
    names = list(runs.values())
    assert names[0] != names[1] and all(n.startswith("ticks_") for n in names), runs


# ---------------------------------------------------------------- the numba cache, two plants at once

#: one short run of the preset in argv[1]; prints the digest of its rows
CHILD = r"""
import hashlib, json, sys
from hydrocli.config import load_config
from hydrocli.run.runner import simulate

out = {}
for path in sys.argv[1:]:
    res = simulate(load_config(path, ["duration=0.3", "metrics.settle_time=0"]))
    out[path] = [res.status, hashlib.sha256(res.data.tobytes()).hexdigest()]
print(json.dumps(out))
"""


@pytest.mark.slow
def test_two_plants_compiled_at_once_into_one_fresh_cache_load_back_the_same_bits(tmp_path):
    """Two fresh processes compile the detailed and the reduced plant's kernels at the same time
    into one empty NUMBA_CACHE_DIR; a third process then loads both from that cache: every
    run's rows are the same bits as the process that compiled them."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("NUMBA_CACHE_LOCATOR_CLASSES", None)
    presets = (str(OPEN_LOOP_SINE), str(REDUCED_OPEN_LOOP))

    def start(*paths):
        return subprocess.Popen([sys.executable, "-c", CHILD, *paths], env=env, cwd=tmp_path,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def result(proc) -> dict:
        out, err = proc.communicate(timeout=900)
        assert proc.returncode == 0, err[-2000:]
        return json.loads(out.strip().splitlines()[-1])

    first = [start(p) for p in presets]  # at once
    compiled = {}
    for proc in first:
        compiled.update(result(proc))
    loaded = result(start(*presets))
    assert set(compiled) == set(loaded) == set(presets)
    for path in presets:
        assert compiled[path][0] == "complete", path
        assert loaded[path] == compiled[path], path
    assert compiled[presets[0]][1] != compiled[presets[1]][1]
    # and the cache holds one index per plant for a generic kernel
    index = sorted(p.name for p in (tmp_path / "cache").rglob("*.nbi") if p.name.startswith("integrator.advance__"))
    assert len(index) == 2 and "advance__detailed-" in index[0] and "advance__reduced-" in index[1], index
