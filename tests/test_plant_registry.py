"""A new plant is its own module and one registration: tests/toy_plant.py (a linear plant that
nothing in hydrocli names) is registered from the test with one entry in
hydrocli.model.plants.PLANTS, and then validates by name, runs through the whole pipeline (the
integrator, the sim backend's kernels compiled for it, the compiled tick, the store) and gives
the exact step map of its own equations.  (The same for a backend: tests/test_backend_registry.py.)"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

import toy_plant
from conftest import REDUCED_OPEN_LOOP
from hydrocli import storage
from hydrocli.config import ConfigError, load_config
from hydrocli.model.plants import PLANTS
from hydrocli.run import runner

STATES = ("position_true", "velocity_true", "load_pressure_true", "valve_position_true")


@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(PLANTS, "toy_plant", toy_plant)  # the one registration


def test_a_plant_registered_from_a_test_runs_to_a_stored_run_of_its_own_equations(tmp_path, registered):
    cfg = load_config(REDUCED_OPEN_LOOP, ["plant.model=toy_plant", "duration=0.5", "metrics.settle_time=0"])
    assert cfg.plant.model == "toy_plant" and "model: toy_plant" in cfg.resolved_yaml()
    out = runner.execute(cfg, tmp_path)
    assert out.status == "complete" and out.metrics
    sig, _, attrs = storage.load_signals(out.path)
    assert attrs["plant_model"] == "toy_plant" and sig["t"].size == cfg.n_ticks
    # the exact zero-order-hold step map of x' = A x + B u: x[k+1] = Ad x[k] + Bd u[k]
    A, B = toy_plant.matrices(cfg.plant.parameters())
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4] = A, B
    E = expm(M * cfg.T)
    Ad, Bd = E[:4, :4], E[:4, 4]
    X = np.column_stack([sig[n] for n in STATES])
    u = sig["command"]
    predicted = X[:-1] @ Ad.T + np.outer(u[:-1], Bd)
    scale = np.sqrt(np.mean(X * X, axis=0))
    assert np.all(scale > 0)
    err = np.max(np.abs(predicted - X[1:]) / scale)  # 1.3e-9 here
    assert err < 1e-6   # RK4 at h = 0.1 ms against the exact map
    # and it is not the registered model it was copied from: eq. 2.3's orifice gives other numbers
    reduced = runner.execute(load_config(REDUCED_OPEN_LOOP, ["duration=0.5", "metrics.settle_time=0"]), tmp_path)
    sig_r, _, _ = storage.load_signals(reduced.path)
    assert np.max(np.abs(sig_r["load_pressure_true"] - sig["load_pressure_true"])) > 1e-3 * scale[2]


def test_an_unregistered_plant_is_refused_with_the_registered_ones_named():
    with pytest.raises(ConfigError, match=r"plant.model: got 'toy_plant' \(allowed: reduced or detailed\)"):
        load_config(REDUCED_OPEN_LOOP, ["plant.model=toy_plant"])


def test_the_registered_plant_is_allowed_only_while_it_is_registered(registered):
    assert load_config(REDUCED_OPEN_LOOP, ["plant.model=toy_plant"]).plant.model == "toy_plant"
    with pytest.raises(ConfigError, match=r"allowed: reduced or detailed or toy_plant"):
        load_config(REDUCED_OPEN_LOOP, ["plant.model=nope"])
