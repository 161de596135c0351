"""The run store: the HDF5 layout of runs/<run_id>/run.h5, provenance, atomic writes, and
the runs that end early (interrupted, failed)."""

from __future__ import annotations

import datetime as dt
import hashlib
import os
import signal

import h5py
import numpy as np
import pytest

from conftest import MODEL_SIGNALS, OPEN_LOOP_SINE, REDUCED_OPEN_LOOP, short
from hydrocli import __version__
from hydrocli.run import runner
from hydrocli import storage
from hydrocli.storage import image
from hydrocli.backends.sim import SimBackend
from hydrocli.config import from_yaml_text
from hydrocli.model.controllers import REGISTRY
from hydrocli.model.params import PlantParams


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """One complete 1 s open-loop run, stored."""
    root = tmp_path_factory.mktemp("store_runs")
    cfg = short(OPEN_LOOP_SINE, 1.0, "seed=5")
    out = runner.execute(cfg, root)
    return cfg, out, root


def test_one_run_one_file(stored):
    cfg, out, root = stored
    assert out.status == "complete"
    run_dir = root / out.run_id
    assert out.path == run_dir / "run.h5" and out.path.is_file()
    assert sorted(os.listdir(run_dir)) == ["run.h5"]  # no .partial left behind
    assert out.run_id.endswith("_" + cfg.name)
    assert [d.name for d in root.iterdir()] == [out.run_id]


def test_root_attributes(stored):
    cfg, out, _ = stored
    with h5py.File(out.path, "r") as f:
        a = dict(f.attrs)
    assert a["run_id"] == out.run_id
    created = dt.datetime.fromisoformat(a["created"].replace("Z", "+00:00"))
    assert created.utcoffset() == dt.timedelta(0)
    assert abs((dt.datetime.now(dt.timezone.utc) - created).total_seconds()) < 600
    assert a["hydroservo_version"] == __version__
    assert a["config"] == cfg.resolved_yaml()
    assert a["config_sha256"] == hashlib.sha256(a["config"].encode()).hexdigest() == cfg.sha256()
    assert int(a["seed"]) == 5
    assert a["backend"] == "sim"
    assert a["status"] == "complete"
    assert int(a["ticks"]) == cfg.n_ticks == 1000


def test_stored_config_reproduces_the_run(stored):
    """The resolved YAML in the file is enough to redo the run bit for bit."""
    cfg, out, _ = stored
    with h5py.File(out.path, "r") as f:
        again = from_yaml_text(f.attrs["config"])
        sig = {k: ds[()] for k, ds in f["signals"].items()}
    assert again == cfg
    res = runner.simulate(again)
    for name in res.names:
        assert np.array_equal(res.signal(name), sig[name]), name


def test_signals_layout(stored):
    cfg, out, _ = stored
    with h5py.File(out.path, "r") as f:
        g = f["signals"]
        names = set(g)
        assert {"t", "reference", "velocity_estimate"} | set(MODEL_SIGNALS) <= names
        for name, unit in MODEL_SIGNALS.items():
            assert g[name].attrs["units"] == unit, name
        assert g["t"].attrs["units"] == "s"
        for name in names:
            ds = g[name]
            assert ds.ndim == 1 and ds.shape == (cfg.n_ticks,) and ds.dtype == np.float64, name
            assert isinstance(ds.attrs["units"], str), name
            assert isinstance(ds.attrs["description"], str) and ds.attrs["description"], name
        t = g["t"][()]
        assert np.array_equal(t, np.arange(cfg.n_ticks) * cfg.T)
        for name in names:
            assert np.isfinite(g[name][()]).all(), name
        # the stored signals are the loop's signals, bit for bit (streamed vs in memory)
        mem = runner.simulate(cfg)
        for name in names:
            np.testing.assert_array_equal(g[name][()], mem.signal(name), err_msg=name)


def test_metrics_layout(stored):
    cfg, out, _ = stored
    with h5py.File(out.path, "r") as f:
        m = f["metrics"]
        assert len(m) > 0
        for name, ds in m.items():
            assert ds.shape == () and ds.dtype == np.float64, name
            assert isinstance(ds.attrs["units"], str), name
        assert m["position_p2p"].attrs["units"] == "m"
        assert m["load_pressure_max"].attrs["units"] == "Pa"
        x = f["signals/position"][()]
        assert m["position_p2p"][()] == pytest.approx(np.ptp(x), rel=1e-12)
        assert m["position_max"][()] == x.max()
        u = f["signals/command"][()]
        assert m["command_rms"][()] == pytest.approx(np.sqrt(np.mean(u ** 2)), rel=1e-12)
    assert set(out.metrics) == set(storage.info(stored[2], out.run_id).metrics)


def test_plant_params_layout(stored):
    _, out, _ = stored
    with h5py.File(out.path, "r") as f:
        g = f["plant_params"]
        assert set(g) == set(PlantParams.names())
        assert g["Ps"][()] == 1.0342e7 and g["Ps"].attrs["units"] == "Pa"
        assert g["k"].attrs["units"] == "N/m" and g["k"].attrs["source"]


def test_find_by_prefix_and_path(stored):
    _, out, root = stored
    assert storage.find(root, out.run_id) == out.path
    assert storage.find(root, out.run_id[:10]) == out.path
    assert storage.find(root, str(out.path)) == out.path
    assert storage.find(root, str(out.path.parent)) == out.path
    with pytest.raises(storage.StoreError, match="no such run"):
        storage.find(root, "19990101T000000000Z_nothing")
    assert [r.run_id for r in storage.list_runs(root)] == [out.run_id]


def test_run_ids_are_unique_and_sort_by_time(tmp_path):
    ids = [storage.stage(tmp_path, "x")[0] for _ in range(5)]
    assert len(set(ids)) == 5
    assert ids == sorted(ids)
    stamp = ids[0].split("_")[0]
    dt.datetime.strptime(stamp[:-4], "%Y%m%dT%H%M%S")
    assert stamp.endswith("Z")


def test_partial_file_is_renamed_only_when_whole(tmp_path):
    """A crash while writing leaves run.h5.partial, never a half-written run.h5."""

    class Boom(RuntimeError):
        pass

    class BrokenMetrics(dict):
        def items(self):
            raise Boom

    d = tmp_path / "r"
    d.mkdir()
    with pytest.raises(Boom):
        storage.write_run(d, {"status": "complete", "run_id": "r"}, [("t", np.arange(3.0), "s", "time")],
                        BrokenMetrics(), {})
    assert not (d / "run.h5").exists()
    assert (d / "run.h5.partial").exists()


# ---------------------------------------------------------------- runs that end early


def _status(path):
    with h5py.File(path, "r") as f:
        return dict(f.attrs), {k: ds[()] for k, ds in f["signals"].items()}


def test_interrupted_run_is_stored(tmp_path, interrupt_at):
    interrupt_at(100)
    cfg = short(OPEN_LOOP_SINE, 1.0)
    out = runner.execute(cfg, tmp_path)
    assert out.status == "interrupted"
    a, sig = _status(out.path)
    assert a["status"] == "interrupted" and "interrupted" in a["reason"]
    assert int(a["ticks"]) == 100 < int(a["ticks_planned"]) == cfg.n_ticks
    assert sig["t"].shape == (100,) and np.array_equal(sig["t"], np.arange(100) * cfg.T)
    assert np.isfinite(sig["position"]).all() and np.ptp(sig["position"]) > 0
    assert sorted(os.listdir(out.path.parent)) == ["run.h5"]


def test_interrupt_from_the_progress_callback(tmp_path):
    """Ctrl-C arriving between ticks (the progress callback runs every 500 ticks)."""
    calls = []

    def progress(k):
        calls.append(k)
        if k >= 500 and calls.count(k) == 1 and len([c for c in calls if c >= 500]) == 1:
            raise KeyboardInterrupt

    out = runner.execute(short(OPEN_LOOP_SINE, 2.0), tmp_path, progress=progress)
    assert out.status == "interrupted"
    a, sig = _status(out.path)
    assert a["status"] == "interrupted"
    assert 500 <= int(a["ticks"]) <= 501 and sig["t"].size == int(a["ticks"])
    assert np.isfinite(sig["velocity_true"]).all()


def test_interrupt_that_persists_through_the_last_progress_call_still_stores_the_run(tmp_path):
    """A callback that raises KeyboardInterrupt on every call from k >= 500 on (a held Ctrl-C,
    or a progress bar torn down by the interrupt): the run must still be stored as interrupted.
    Today engine.run_loop calls progress(k) once more *after* its try/except, so the second
    KeyboardInterrupt escapes and nothing is stored."""

    def progress(k):
        if k >= 500:
            raise KeyboardInterrupt

    try:
        out = runner.execute(short(OPEN_LOOP_SINE, 2.0), tmp_path, progress=progress)
    except KeyboardInterrupt:  # must not abort the test session
        left = sorted(p.name for p in tmp_path.rglob("*"))
        pytest.fail(f"KeyboardInterrupt escaped runner.execute; nothing stored (run folder holds {left})")
    assert out.status == "interrupted"
    a, sig = _status(out.path)
    assert a["status"] == "interrupted" and 0 < int(a["ticks"]) < 2000


def test_sigterm_is_stored_as_interrupted(tmp_path):
    sent = []

    def progress(k):
        if k == 500 and not sent:
            sent.append(k)
            os.kill(os.getpid(), signal.SIGTERM)

    before = signal.getsignal(signal.SIGTERM)
    out = runner.execute(short(OPEN_LOOP_SINE, 2.0), tmp_path, progress=progress)
    assert sent and out.status == "interrupted"
    assert _status(out.path)[0]["status"] == "interrupted"
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is put back


def test_failed_run_diverging_plant(tmp_path):
    out = runner.execute(short(REDUCED_OPEN_LOOP, 0.5, "plant.params.m=1e-6"), tmp_path)
    assert out.status == "failed"
    a, sig = _status(out.path)
    assert a["status"] == "failed" and "diverg" in a["reason"] and "t = " in a["reason"]
    assert 0 < int(a["ticks"]) < 500 and sig["t"].size == int(a["ticks"])


def test_failed_run_backend_fault(tmp_path, monkeypatch):
    advance = SimBackend.advance
    calls = {"n": 0}

    def faulty(self):
        calls["n"] += 1
        if calls["n"] == 50:
            return "valve amplifier fault"
        return advance(self)

    monkeypatch.setattr(SimBackend, "advance", faulty)
    cfg = short(OPEN_LOOP_SINE, 0.5)
    out = runner.execute(cfg, tmp_path)
    assert out.status == "failed"
    a, sig = _status(out.path)
    assert a["status"] == "failed"
    assert a["reason"] == "valve amplifier fault at t = 0.0500 s"
    assert int(a["ticks"]) == 50 and np.array_equal(sig["t"], np.arange(50) * cfg.T)
    with h5py.File(out.path, "r") as f:
        assert len(f["metrics"]) > 0  # metrics of what ran


def test_time_is_the_dimension_scale_of_every_signal(tmp_path):
    import h5py

    out = runner.execute(short(OPEN_LOOP_SINE, 0.2), tmp_path)
    with h5py.File(out.path) as f:
        g = f["signals"]
        assert g.attrs["sampling_interval"] == pytest.approx(1e-3)
        assert g.attrs["sampling_interval_units"] == "s"
        for name, ds in g.items():
            if name != "t":
                assert list(ds.dims[0].keys()) == ["t"], name


def test_runs_in_concurrent_threads_each_store_their_file(tmp_path, monkeypatch):
    """Dask's threaded workers run points side by side in one process: skeletons built at the
    same moment get names of their own (HDF5 keeps in-memory files by name, process-wide; a
    shared name made all but one fail with 'file already open' and lose their rows)."""
    import threading

    from conftest import REDUCED_OPEN_LOOP, short

    monkeypatch.setattr(image, "_SKELETONS", {})  # every thread builds its skeleton now
    cfg = short(REDUCED_OPEN_LOOP, 0.2)
    outs, errors = [], []

    def go():
        try:
            outs.append(runner.execute(cfg, tmp_path))
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=go) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(outs) == 6
    assert all(o.status == "complete" and not o.storage_failed and not o.stored_instead for o in outs)
    assert all(o.path.is_file() and o.path.parent.parent == tmp_path for o in outs)
