"""Shared fixtures and helpers of the test suite.

Every test that writes runs gets its own folder: ``HYDROSERVO_RUNS`` is pointed
at a temporary directory for every test, so nothing lands in the repo's runs/.

The suite runs a few hundred ``python -m hydrocli`` subprocesses; ``PYTHONDONTWRITEBYTECODE``
(set in some shells and containers) would have each of them compile the package's source
again, so it is dropped here: the suite caches bytecode as Python does by default.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
SHIPPED_CONFIGS = sorted(CONFIGS.glob("*.yaml"))
OPEN_LOOP_SINE = CONFIGS / "ch2_open_loop_sine.yaml"
CLOSED_LOOP_SINE = CONFIGS / "ch2_closed_loop_sine.yaml"
REDUCED_OPEN_LOOP = CONFIGS / "reduced_open_loop.yaml"

#: MODEL.md §1: the signal names and units every run must log
MODEL_SIGNALS = {
    "position": "m",
    "velocity_true": "m/s",
    "load_pressure": "Pa",
    "valve_position": "m",
    "command": "V",
    "force": "N",
    "friction": "N",
}


@pytest.fixture(autouse=True)
def _isolated_runs_dir(tmp_path_factory, monkeypatch):
    """No test writes to the repository's runs/ folder by accident."""
    monkeypatch.setenv("HYDROSERVO_RUNS", str(tmp_path_factory.mktemp("env_runs")))


@pytest.fixture
def runs_dir(tmp_path) -> Path:
    """A runs folder that does not exist yet (so tests can check nothing was created)."""
    return tmp_path / "runs"


@pytest.fixture
def interrupt_at(monkeypatch):
    """interrupt_at(k): the open-loop controller raises KeyboardInterrupt at tick k (a Ctrl-C)."""

    def arm(tick: int = 100) -> None:
        from hydrocli.model.controllers import REGISTRY

        cls = REGISTRY["open_loop"]
        step = cls.step

        def interrupted(self, k, y, r, r_dot):
            if k == tick:
                raise KeyboardInterrupt
            return step(self, k, y, r, r_dot)

        monkeypatch.setattr(cls, "step", interrupted)

    return arm


@pytest.fixture(scope="session")
def params():
    from hydrocli.model.params import PlantParams

    return PlantParams()


def load(path: Path | str = OPEN_LOOP_SINE, *overrides: str):
    """load_config with overrides given as positional strings."""
    from hydrocli.config import load_config

    return load_config(path, list(overrides))


def short(path: Path | str = OPEN_LOOP_SINE, duration: float = 1.0, *overrides: str):
    """A preset shortened to ``duration`` seconds, metrics over the whole run."""
    return load(path, f"duration={duration}", "metrics.settle_time=0", *overrides)


def simulate(cfg):
    from hydrocli.run import runner

    return runner.simulate(cfg)


def window(res, t0: float, t1: float = np.inf) -> np.ndarray:
    """Boolean mask of the rows with t0 <= t <= t1."""
    t = res.signal("t")
    return (t >= t0) & (t <= t1)


def pytest_collection_modifyitems(config, items):
    """A ``realtime`` test (paced by the wall clock) is a ``slow`` one too: the fast tier
    (``-m "not slow"``) never has it."""
    for item in items:
        if item.get_closest_marker("realtime") is not None and item.get_closest_marker("slow") is None:
            item.add_marker(pytest.mark.slow)
