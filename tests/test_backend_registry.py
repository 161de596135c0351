"""The backend registry: a backend is its own module plus one registration, and the run pipeline
follows its traits (kind, durability, laziness, hand-over block, sink), never its type."""

from __future__ import annotations

import threading
from typing import Literal

import numpy as np
import pytest

from conftest import OPEN_LOOP_SINE, short
from hydrocli.backends import registry
from hydrocli.core.schema import Strict
from hydrocli.run import runner
from hydrocli import storage

#: what the constant backend measures: x1 [m], PL [Pa], xv [m]
CONSTANT = (0.0125, 2.5e6, 1.5e-5)
SIGNALS = (
    ("position", "m", "x1, constant"),
    ("load_pressure", "Pa", "PL, constant"),
    ("valve_position", "m", "xv, constant"),
    ("command_seen", "V", "the command applied at t_k"),
)


class ConstBackend:
    """No plant: the same measurements at every tick, the command logged as it came."""

    signals = SIGNALS

    def __init__(self):
        self.y = np.array([*CONSTANT, np.nan])
        self.log = np.full((1, len(SIGNALS)), np.nan)
        self.k = 0
        self.stopped = 0

    def begin(self, n_ticks: int) -> np.ndarray:
        self.log = np.full((n_ticks, len(SIGNALS)), np.nan)
        return self.log

    def sample(self, k: int) -> np.ndarray:
        self.k = k
        self.log[k % self.log.shape[0], :3] = CONSTANT
        return self.y

    def apply(self, u: float) -> None:
        self.log[self.k % self.log.shape[0], 3] = u

    def advance(self) -> None:
        return None

    def stop(self) -> None:
        self.stopped += 1

    def run_attrs(self) -> dict:
        return {"const_backend": "yes"}


class ConstBackendConfig(Strict):
    type: Literal["const"] = "const"


#: deliberately unlike sim's traits: a file from the start, fsynced, small blocks, a writer thread
TRAITS = registry.Traits(kind=registry.HARDWARE, durable=True, lazy=False, block=128, sink=registry.SINK_THREAD)


@pytest.fixture
def const_backend():
    made = []

    def factory(cfg, P):
        made.append(ConstBackend())
        return made[-1]

    registry.register("const", factory, TRAITS)
    try:
        yield made
    finally:
        registry.unregister("const")


def const_config(duration: float = 0.5):
    """A validated open-loop config (no true states used) whose backend section is the test's own."""
    return short(OPEN_LOOP_SINE, duration).model_copy(update={"backend": ConstBackendConfig()})


#: the config schema names the built-in backends' sections; the test's own serialises as it is
#: (``backend: {type: const}`` in the stored config), with pydantic's warning that it is not one of them
SECTION_NOT_IN_SCHEMA = pytest.mark.filterwarnings("ignore:Pydantic serializer warnings:UserWarning")


@SECTION_NOT_IN_SCHEMA
def test_a_backend_registered_from_a_test_runs_through_the_whole_pipeline_to_a_stored_run(
        tmp_path, const_backend, monkeypatch):
    cfg = const_config(0.5)
    n = cfg.n_ticks
    appends, writers, seen = [], [], {}
    append, init = storage.RunWriter.append, storage.RunWriter.__init__

    def counted_append(self, *a, **k):
        appends.append(threading.current_thread().name)
        return append(self, *a, **k)

    def kept_init(self, *a, **k):
        writers.append(self)
        return init(self, *a, **k)

    monkeypatch.setattr(storage.RunWriter, "append", counted_append)
    monkeypatch.setattr(storage.RunWriter, "__init__", kept_init)

    def progress(k):
        if k and "live" not in seen:  # not lazy: the run file is there, status running, during the loop
            (run_dir,) = [p for p in tmp_path.iterdir() if not p.name.startswith(".")]
            seen["live"] = (run_dir / storage.FILENAME).is_file()

    out = runner.execute(cfg, tmp_path, progress=progress)
    assert len(const_backend) == 1 and const_backend[0].stopped >= 1
    assert out.status == "complete" and out.path.is_file() and out.path.parent.parent == tmp_path
    sig, _, attrs = storage.load_signals(out.path)
    assert sig["t"].size == n and attrs["ticks"] == n and attrs["status"] == "complete"
    assert attrs["backend"] == "const" and attrs["kind"] == "rig" and attrs["const_backend"] == "yes"
    assert "backend:\n  type: const\n" in attrs["config"]
    assert np.all(sig["position"] == CONSTANT[0]) and np.all(sig["load_pressure"] == CONSTANT[1])
    assert np.array_equal(sig["command_seen"], sig["command"])  # the command reached the backend
    assert out.metrics and out.verdict != "unknown"  # judged like any run
    # the traits, not the type, ran it: a durable file from the start, 128-tick hand-overs on a writer thread
    assert seen.get("live") is True and len(writers) == 1 and writers[0].durable and not writers[0].lazy
    assert len(appends) >= -(-n // TRAITS.block) and set(appends) == {"hydroservo-writer"}
    storage.record(out.path.parent, out.attrs, out.metrics, out.params)
    (entry,) = storage.list_runs(tmp_path)
    assert entry.run_id == out.run_id and entry.status == "complete"


@SECTION_NOT_IN_SCHEMA
def test_the_pipeline_follows_the_traits_a_backend_declares(tmp_path, const_backend):
    # the same backend with sim's traits: no file until the end, one hand-over, on the loop thread
    registry.unregister("const")
    registry.register("const", lambda cfg, P: ConstBackend(), registry.traits("sim"))
    cfg = const_config(0.3)
    seen = []
    out = runner.execute(cfg, tmp_path, progress=lambda k: seen.append(
        any((p / storage.FILENAME).is_file() for p in tmp_path.iterdir() if not p.name.startswith("."))))
    assert out.status == "complete" and out.attrs["kind"] == "sim"
    assert seen and not any(seen)  # lazy: a run within one hand-over writes only its final file
    assert "hydroservo-writer" not in {t.name for t in threading.enumerate()}


def test_registering_a_taken_name_is_refused_and_an_unknown_one_named():
    with pytest.raises(ValueError, match="registered already"):
        registry.register("sim", lambda cfg, P: None, registry.traits("sim"))
    with pytest.raises(ValueError, match="built in"):
        registry.unregister("daq")
    with pytest.raises(KeyError, match="'nope' is not registered.*sim, daq"):
        registry.get("nope")
    with pytest.raises(ValueError, match="Traits.sink"):
        registry.Traits(kind=registry.SIMULATED, durable=False, lazy=True, block=1, sink="memory")


def test_the_built_in_backends_declare_what_the_pipeline_did_for_them():
    sim, daq = registry.traits("sim"), registry.traits("daq")
    assert (sim.kind, sim.durable, sim.lazy, sim.block, sim.sink) == (
        registry.SIMULATED, False, True, 16384, registry.SINK_INLINE)
    assert (daq.kind, daq.durable, daq.lazy, daq.block, daq.sink) == (
        registry.HARDWARE, True, False, 4096, registry.SINK_THREAD)
    assert (sim.run_kind, daq.run_kind) == ("sim", "rig")
