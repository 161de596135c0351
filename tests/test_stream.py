"""The run file while the run runs (issue 6): rows streamed block by block, bit-identical to the
in-memory loop; every way out stops the backend first and keeps the rows; a live file reads
``running``, a dead writer's file ``crashed``; ``watch``; storage failures move the run to the
fallback folder instead of losing it."""

from __future__ import annotations

import errno
import os
import re
import threading
import time
import tracemalloc

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import CLOSED_LOOP_SINE, CONFIGS, OPEN_LOOP_SINE, REDUCED_OPEN_LOOP, short
from hydrocli.backends import registry
from hydrocli.run import runfile, runner
from hydrocli import storage
from hydrocli.storage import folders, image, writer
from hydrocli.backends import BackendFault
from hydrocli.backends.sim import SimBackend
from hydrocli.cli import app
from hydrocli.run.engine import signal_specs

NOISY = ("sensors.enabled=true", "sensors.load_pressure.noise=0.01", "sensors.position.noise=0.002", "seed=11")


def _stored(path):
    with h5py.File(path, "r") as f:
        return dict(f.attrs), {k: ds[()] for k, ds in f["signals"].items()}


# ---------------------------------------------------------------- bit for bit


@pytest.mark.parametrize("preset,extra", [
    ("ch2_open_loop_sine", NOISY),
    ("ch2_closed_loop_square", NOISY),
    ("rig_ch6_force_tracking_prephase", NOISY),
    ("reduced_adaptive", ()),
])
def test_streamed_rows_are_the_one_block_rows_bit_for_bit(tmp_path, preset, extra):
    """One block covering the whole run (the engine before streaming: reference evaluated for
    every tick at once, the whole noise table drawn at once) vs 500-row blocks through the
    writer thread into the file: every stored signal identical, bit for bit."""
    cfg = short(CONFIGS / f"{preset}.yaml", 1.1, *extra)
    whole = runner.simulate(cfg, block=cfg.n_ticks)
    out = runner.execute(cfg, tmp_path, block=500)
    assert out.status == "complete", out.reason
    a, sig = _stored(out.path)
    assert set(sig) == set(whole.names)
    for i, name in enumerate(whole.names):
        assert np.array_equal(sig[name], whole.data[:, i], equal_nan=True), name
    assert int(a["ticks"]) == cfg.n_ticks == sig["t"].size == 1100
    # and in memory with ragged blocks (the noise stream and the reference per block)
    ragged = runner.simulate(cfg, block=333)
    assert np.array_equal(ragged.data, whole.data, equal_nan=True)


def test_final_file_keeps_the_contract(tmp_path):
    out = runner.execute(short(CLOSED_LOOP_SINE, 0.5), tmp_path, block=128)
    with h5py.File(out.path, "r") as f:
        assert f.attrs["status"] == "complete" and f.attrs["way_out"] == "completion"
        g = f["signals"]
        assert g.attrs["sampling_interval"] == pytest.approx(1e-3)
        for name, ds in g.items():
            assert ds.dtype == np.float64 and ds.ndim == 1 and ds.shape == (500,), name
            assert {"units", "description", "origin"} <= set(ds.attrs), name
            if name != "t":
                assert list(ds.dims[0].keys()) == ["t"], name
            # a short run (its rows fit the metrics window) is written whole: plain, contiguous
            assert ds.compression is None and ds.chunks is None, name
        assert len(f["metrics"]) > 5 and f["metrics/position_p2p"].attrs["units"] == "m"
        assert f["plant_params/Ps"].attrs["units"] == "Pa"
        assert f.attrs["signals_sha256"] == storage.signals_checksum(g)
    assert sorted(os.listdir(out.path.parent)) == ["run.h5"]  # lock and partial gone
    assert not [d for d in os.listdir(tmp_path) if d.startswith(".")]  # no staging folder left


def test_runs_made_from_one_skeleton_carry_their_own_values(tmp_path):
    """The store makes the objects a kind of run always has once per process (a skeleton file
    image) and copies it: two runs of one kind, differing in a plant parameter and the noise,
    each hold their own parameters, metrics, signals and checksum; a run of another kind (other
    signals, other parameter sources) gets its own skeleton."""
    a = runner.execute(short(CLOSED_LOOP_SINE, 0.3, "plant.params.Ps=9e6", *NOISY), tmp_path)
    b = runner.execute(short(CLOSED_LOOP_SINE, 0.3, "plant.params.Ps=8e6", *NOISY[:-1], "seed=12"), tmp_path)
    c = runner.execute(short(OPEN_LOOP_SINE, 0.3), tmp_path)
    nominal = short(OPEN_LOOP_SINE, 0.3).plant.parameters().Ps
    for out, ps, override in ((a, 9e6, True), (b, 8e6, True), (c, nominal, False)):
        info = storage.info(tmp_path, out.run_id)  # verified against its checksum
        assert info.attrs["status"] == "complete" and info.attrs["run_id"] == out.run_id
        assert {k: v for k, (v, _) in info.metrics.items()} == {k: v for k, (v, _) in out.metrics.items()}
        value, units, src = storage.load_plant_params(out.path)["Ps"]
        assert value == ps and units == "Pa" and (src == "override") == override
        with h5py.File(out.path, "r") as f:
            assert f["signals"].attrs["sampling_interval"] == pytest.approx(1e-3)
            assert f["signals/position"].attrs["units"] == "m"
            assert list(f["signals/position"].dims[0].keys()) == ["t"]
    _, sa = _stored(a.path)
    _, sb = _stored(b.path)
    assert not np.array_equal(sa["position"], sb["position"])


def _fresh_skeletons():
    image._SKELETONS.clear()


def _objects(path):
    """Every object of a file: name -> (its attributes, its value), the root as '' (the scale
    references are per file: test_final_file_keeps_the_contract checks them)."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            value = obj[()] if isinstance(obj, h5py.Dataset) else None
            out[name] = ({k: v for k, v in obj.attrs.items() if k not in ("DIMENSION_LIST", "REFERENCE_LIST")}, value)
        out[""] = (dict(f.attrs), None)
        f.visititems(visit)
    return out


def test_a_run_from_a_skeleton_holds_what_a_fresh_file_holds(tmp_path):
    """The final skeleton keeps the root attributes of the run that made it and has its data
    allocated early (signals, metric and parameter values spliced in as raw bytes): a later
    run of the kind, whose attributes differ (one gone, one changed in type, one new) and whose
    plant parameter and noise differ, holds exactly what the same run written from a skeleton
    of its own holds: every object, attribute and value, bit for bit."""
    cfg_a = short(CLOSED_LOOP_SINE, 0.3, "plant.params.Ps=9e6", *NOISY)
    cfg_b = short(CLOSED_LOOP_SINE, 0.3, "plant.params.Ps=8e6", *NOISY[:-1], "seed=12")
    _fresh_skeletons()
    runner.execute(cfg_a, tmp_path / "a", extra_attrs={"only_a": "x", "changes": 1, "same": "s"})
    n = len(image._SKELETONS)
    b = runner.execute(cfg_b, tmp_path / "b", extra_attrs={"changes": "one", "same": "s", "only_b": 2.5})
    assert len(image._SKELETONS) == n  # b came from a's skeleton
    _fresh_skeletons()
    c = runner.execute(cfg_b, tmp_path / "c", extra_attrs={"changes": "one", "same": "s", "only_b": 2.5})
    ob, oc = _objects(b.path), _objects(c.path)
    assert set(ob) == set(oc)
    for name in ob:
        (ab, vb), (ac, vc) = ob[name], oc[name]
        if name == "":
            for k in ("run_id", "created"):
                ab.pop(k), ac.pop(k)
        assert set(ab) == set(ac), name
        for k in ab:
            assert type(ab[k]) is type(ac[k]) and np.array_equal(ab[k], ac[k]), (name, k)
        assert (vb is None and vc is None) or (vb.tobytes() == vc.tobytes()), name
    root = ob[""][0]
    assert "only_a" not in root and root["changes"] == "one" and root["only_b"] == 2.5 and root["same"] == "s"
    assert root["status"] == "complete" and root["reason"] == "" and root["seed"] == 12
    info = storage.info(tmp_path / "b", b.run_id)  # its checksum verified
    assert {k: v for k, (v, _) in info.metrics.items()} == {k: v for k, (v, _) in b.metrics.items()}
    assert storage.load_plant_params(b.path)["Ps"][0] == 8e6


def test_a_skeleton_run_at_another_rate_gets_its_sampling_interval(tmp_path):
    """Same signals and rows (300), another rate: one skeleton, each file its own interval."""
    _fresh_skeletons()
    a = runner.execute(short(CLOSED_LOOP_SINE, 0.3), tmp_path)
    b = runner.execute(short(CLOSED_LOOP_SINE, 0.6, "rate=500"), tmp_path)
    assert len(image._SKELETONS) == 1
    for out, dt in ((a, 1e-3), (b, 2e-3)):
        with h5py.File(out.path, "r") as f:
            assert f["signals"].attrs["sampling_interval"] == dt and f["signals/t"].size == 300
            assert f.attrs["rate_Hz"] == 1 / dt
        assert storage.info(tmp_path, out.run_id).attrs["status"] == "complete"


def test_signals_too_large_to_splice_are_written_through_hdf5(tmp_path, monkeypatch):
    """Past image.SPLICE_MAX the final skeleton leaves the signals unallocated and HDF5 writes
    them: the same file contents, bit for bit, as the spliced one."""
    cfg = short(CLOSED_LOOP_SINE, 0.4, *NOISY)
    _fresh_skeletons()
    spliced = runner.execute(cfg, tmp_path / "a")
    monkeypatch.setattr(image, "SPLICE_MAX", 0)
    _fresh_skeletons()
    written = runner.execute(cfg, tmp_path / "b")
    oa, ob = _objects(spliced.path), _objects(written.path)
    assert set(oa) == set(ob)
    for name in oa:
        (_, va), (_, vb) = oa[name], ob[name]
        assert (va is None and vb is None) or va.tobytes() == vb.tobytes(), name
    assert oa[""][0]["signals_sha256"] == ob[""][0]["signals_sha256"]
    assert storage.info(tmp_path / "b", written.run_id).attrs["status"] == "complete"
    with h5py.File(written.path, "r") as f:
        assert f["signals/position"].chunks is None and f["signals/position"].size == 400


def test_a_long_run_is_streamed_compressed_and_copied_chunk_for_chunk(tmp_path, monkeypatch):
    """Past the metrics window (2^18 ticks; 3000 here) the streamed chunks are gzip + shuffle
    and the final file copies them as they are: the same rows, bit for bit, as a short run's
    whole write, in HDF5 1.8's chunk index."""
    cfg = short(CLOSED_LOOP_SINE, 5.0, *NOISY)
    plain = runner.execute(cfg, tmp_path / "a", block=700)
    monkeypatch.setattr(runfile, "METRICS_MAX_TICKS", 3000)
    packed = runner.execute(cfg, tmp_path / "b", block=700)
    assert plain.status == packed.status == "complete"
    _, a = _stored(plain.path)
    _, b = _stored(packed.path)
    with h5py.File(packed.path, "r") as f:
        for name, ds in f["signals"].items():
            assert ds.compression == "gzip" and ds.shuffle and ds.chunks == (storage.CHUNK,), name
            if name != "t":
                assert list(ds.dims[0].keys()) == ["t"], name
        assert f.attrs["signals_sha256"] == storage.signals_checksum(a)
    assert set(a) == set(b) and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)
    assert os.path.getsize(packed.path) < 0.8 * os.path.getsize(plain.path)


def test_readers_of_the_contract_xarray_h5py(tmp_path):
    """xarray (h5netcdf engine, group "signals") names the axis t and carries the units."""
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    out = runner.execute(short(CLOSED_LOOP_SINE, 0.5), tmp_path)
    ds = xr.open_dataset(out.path, engine="h5netcdf", group="signals", phony_dims="sort")
    try:
        assert ds["position"].dims == ("t",) and ds["position"].attrs["units"] == "m"
        assert ds["t"].size == 500 and float(ds["t"][-1]) == pytest.approx(0.499)
        assert ds["load_pressure"].attrs["origin"] in ("measured", "sim")
    finally:
        ds.close()


@pytest.mark.slow
def test_memory_does_not_grow_with_the_duration(tmp_path, monkeypatch):
    """Python-side allocations (numpy included) of a 20 s run in 500-row blocks stay under
    one n-sized copy of its rows (20 s at 1 kHz x 18 signals = 2.9 MB): no n-sized array for the
    logs, the reference or the noise; the metrics read a bounded tail (2000 rows here)."""
    monkeypatch.setattr(runfile, "METRICS_MAX_TICKS", 2000)
    cfg = short(OPEN_LOOP_SINE, 20.0, *NOISY)
    runner.execute(short(OPEN_LOOP_SINE, 0.1), tmp_path)  # warm: kernels loaded
    tracemalloc.start()
    try:
        out = runner.execute(cfg, tmp_path, block=500)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert out.status == "complete" and int(_stored(out.path)[0]["ticks"]) == 20000
    assert "last 2000 ticks" in out.window_note
    assert peak < 2.0e6, f"peak {peak / 1e6:.2f} MB"


# ---------------------------------------------------------------- ways out


class _Recorder:
    """Records, in order, the backend's stop() and every block the loop hands to the writer."""

    def __init__(self, monkeypatch):
        from hydrocli.storage import FileSink

        self.events = []
        stop, submit = SimBackend.stop, FileSink.submit
        rec = self.events

        def stop_(self):
            rec.append("stop")
            return stop(self)

        def submit_(self, buf, m):
            rec.append(("append", m))
            return submit(self, buf, m)

        monkeypatch.setattr(SimBackend, "stop", stop_)
        monkeypatch.setattr(FileSink, "submit", submit_)

    def after_stop(self):
        return self.events[self.events.index("stop") + 1:]


def test_completion_stops_first_then_writes_the_last_block(tmp_path, monkeypatch):
    rec = _Recorder(monkeypatch)
    out = runner.execute(short(OPEN_LOOP_SINE, 1.0), tmp_path, block=300)
    assert out.status == "complete"
    assert rec.events == [("append", 300)] * 3 + ["stop", ("append", 100)]


def test_an_exception_in_a_part_fails_the_run_with_its_rows(tmp_path, monkeypatch):
    rec = _Recorder(monkeypatch)
    from hydrocli.model.controllers import REGISTRY

    cls = REGISTRY["open_loop"]
    step = cls.step

    def broken(self, k, y, r, r_dot):
        if k == 450:
            raise ZeroDivisionError("float division by zero")
        return step(self, k, y, r, r_dot)

    monkeypatch.setattr(cls, "step", broken)
    out = runner.execute(short(OPEN_LOOP_SINE, 1.0), tmp_path, block=200)
    assert out.status == "failed"
    a, sig = _stored(out.path)
    assert a["status"] == "failed" and a["way_out"] == "exception"
    assert a["reason"] == "ZeroDivisionError: float division by zero at t = 0.4500 s"
    assert int(a["ticks"]) == 450 and np.array_equal(sig["t"], np.arange(450) * 1e-3)
    assert np.isfinite(sig["position"]).all()
    assert rec.after_stop() == [("append", 50)] and rec.events.count("stop") == 1
    # an exception is not a divergence: the verdict says the run failed, not that the loop diverged
    assert a["verdict"] == "failed" and a["verdict_reason"] == f"the run failed: {a['reason']}"


def test_an_exception_raised_while_another_is_handled_names_both(tmp_path, monkeypatch):
    """The reason carries the exception an exception came from (CPython's SystemError for a C
    function that returned with an exception pending names that exception only as its cause)."""
    from hydrocli.model.controllers import REGISTRY

    cls = REGISTRY["open_loop"]
    step = cls.step

    def broken(self, k, y, r, r_dot):
        if k == 120:
            try:
                raise KeyError("gain")
            except KeyError as exc:
                raise SystemError("a C function returned a result with an exception set") from exc
        return step(self, k, y, r, r_dot)

    monkeypatch.setattr(cls, "step", broken)
    out = runner.execute(short(OPEN_LOOP_SINE, 0.5), tmp_path)
    a, _ = _stored(out.path)
    assert a["reason"] == ("SystemError: a C function returned a result with an exception set (from KeyError: "
                           "'gain') at t = 0.1200 s")
    assert a["verdict"] == "failed"


def test_a_backend_fault_gives_its_message(tmp_path, monkeypatch):
    rec = _Recorder(monkeypatch)
    advance = SimBackend.advance
    calls = {"n": 0}

    def faulty(self):
        calls["n"] += 1
        if calls["n"] == 4100:
            raise BackendFault("position limit 0.05 m crossed (x1 = 0.0503 m)")
        return advance(self)

    monkeypatch.setattr(SimBackend, "advance", faulty)
    out = runner.execute(short(OPEN_LOOP_SINE, 6.0), tmp_path, block=4096)
    a, sig = _stored(out.path)
    assert a["status"] == "failed" and a["way_out"] == "fault"
    assert a["reason"] == "position limit 0.05 m crossed (x1 = 0.0503 m) at t = 4.0990 s"
    assert sig["t"].size == 4099 == int(a["ticks"])
    assert rec.after_stop() == [("append", 4099 - 4096)]


@pytest.mark.parametrize("signame,way,text", [("SIGINT", "sigint", "Ctrl-C"), ("SIGTERM", "sigterm", "SIGTERM")])
def test_a_signal_in_the_loop_is_stored_as_interrupted_and_says_which(tmp_path, monkeypatch, signame, way, text):
    import signal

    rec = _Recorder(monkeypatch)

    def progress(k):
        if k == 1500:
            os.kill(os.getpid(), getattr(signal, signame))

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    out = runner.execute(short(OPEN_LOOP_SINE, 3.0), tmp_path, progress=progress, block=1000)
    a, sig = _stored(out.path)
    assert a["status"] == "interrupted" and a["way_out"] == way and text in a["reason"]
    assert 1500 <= int(a["ticks"]) <= 1501 and sig["t"].size == int(a["ticks"])
    assert rec.events[0] == ("append", 1000) and rec.events[1] == "stop"
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_a_signal_while_the_file_is_made_leaves_nothing(tmp_path, monkeypatch):
    """Ctrl-C while the run folder and file are created (before the first tick): nothing is
    left, and the interrupt is raised (the CLI says so in one line, exit 130)."""
    import signal

    from hydrocli.run.interrupt import Interrupted

    # (a simulation's streamed file is made at its first hand-over, lazily: what it makes at
    # the start is its start sidecar)
    create = storage.RunWriter._write_start

    def slow_create(self):
        os.kill(os.getpid(), signal.SIGINT)  # arrives in the middle of making the run's start files
        return create(self)

    monkeypatch.setattr(storage.RunWriter, "_write_start", slow_create)
    with pytest.raises(Interrupted):
        runner.execute(short(OPEN_LOOP_SINE, 0.5), tmp_path)
    assert os.listdir(tmp_path) == []


def test_a_signal_while_the_final_file_is_written_keeps_the_run(tmp_path, monkeypatch):
    import signal

    checksum = writer._write_tables_and_checksum
    sent = []

    def interrupted_checksum(f, *args):
        if not sent and f.filename.endswith(".partial"):
            sent.append(1)
            os.kill(os.getpid(), signal.SIGTERM)
        return checksum(f, *args)

    monkeypatch.setattr(writer, "_write_tables_and_checksum", interrupted_checksum)
    cfg = short(OPEN_LOOP_SINE, 0.5)
    out = runner.execute(cfg, tmp_path)
    assert sent and out.status == "interrupted"
    a, sig = _stored(out.path)
    assert a["status"] == "interrupted" and "while the run was stored (all 500 ticks ran)" in a["reason"]
    assert sig["t"].size == 500 and len(h5py.File(out.path)["metrics"]) > 0


# ---------------------------------------------------------------- running, crashed, watch


def _live_writer(run_dir, cfg):
    ex = runner.build(cfg)
    specs = signal_specs(ex.backend, ex.controller, ex.ref_unit)
    run_dir.mkdir(parents=True)
    return storage.RunWriter(run_dir, runfile.start_attrs(cfg, ex.traits, run_dir.name), specs, {}), len(specs)


@pytest.mark.slow
def test_a_file_being_written_reads_running_and_a_dead_writer_crashed(tmp_path):
    cfg = short(OPEN_LOOP_SINE, 10.0)
    root = tmp_path / "runs"
    w, ncol = _live_writer(root / "r1", cfg)
    rows = np.arange(2 * 300 * ncol, dtype=float).reshape(600, ncol)
    w.append(rows[:300])
    w.append(rows[300:])
    info = storage.info(root, "r1")  # opened while the writer holds it in SWMR mode
    assert info.attrs["status"] == "running" and int(info.attrs["ticks"]) == 600
    sig, _, attrs = storage.load_signals(root / "r1" / "run.h5")
    assert np.array_equal(sig["t"], rows[:, 0]) and attrs["status"] == "running"
    result = CliRunner().invoke(app, ["list", "--runs-dir", str(root)])
    assert result.exit_code == 0 and "running" in result.stdout
    # the writer dies without finishing (as after SIGKILL: the kernel drops its lock)
    w.close_stream()
    w.release()
    assert storage.info(root, "r1").attrs["status"] == "crashed"
    result = CliRunner().invoke(app, ["show", "r1", "--runs-dir", str(root)])
    assert result.exit_code == 0 and re.search(r"^status +crashed$", result.stdout, re.M), result.stdout
    assert re.search(r"^ticks +600 of 10000$", result.stdout, re.M)
    result = CliRunner().invoke(app, ["watch", "r1", "--runs-dir", str(root)])
    assert result.exit_code == 1 and result.stdout.startswith("crashed")
    result = CliRunner().invoke(app, ["plot", "r1", "--runs-dir", str(root), "--out", str(tmp_path / "plots")])
    assert result.exit_code == 0, result.output
    assert any(f.suffix == ".png" for f in (tmp_path / "plots").iterdir())


def test_watch_follows_a_live_run_until_it_ends(tmp_path):
    cfg = short(OPEN_LOOP_SINE, 2.0)
    root = tmp_path / "runs"
    w, ncol = _live_writer(root / "live", cfg)
    block = np.zeros((400, ncol))

    failed = []

    def writer():
        try:
            for i in range(5):
                block[:, 0] = (np.arange(400) + 400 * i) * 1e-3
                block[:, 1] = 0.01 * i  # position, m
                w.append(block)
                time.sleep(0.15)
            w.finish({**w.attrs, "status": "complete", "reason": "", "ticks": w.rows}, {})
        except BaseException as exc:  # (said below: a writer that fails would leave the watch waiting)
            failed.append(exc)
            raise

    th = threading.Thread(target=writer)
    th.start()
    try:
        result = CliRunner().invoke(app, ["watch", "live", "--runs-dir", str(root), "--interval", "0.05",
                                          "--timeout", "60"])
    finally:
        th.join()
    assert not failed, f"the writer failed: {failed[0]!r}"
    lines = result.stdout.strip().splitlines()
    assert result.exit_code == 0, result.stdout
    assert lines[-1].startswith("complete") and "t     1.999 s" in lines[-1] and "100.0 %" in lines[-1]
    assert "x1 40 mm" in lines[-1]
    running = [ln for ln in lines if ln.startswith("running")]
    assert running and len({ln.split()[2] for ln in running}) >= 2  # model time moved while watched


def test_watch_of_a_run_that_outlasts_its_timeout_exits_124(tmp_path):
    """``watch --timeout`` gives up while the run goes on: exit 124 (timeout(1)'s) and a line
    that says so, not 0 as if it had completed."""
    cfg = short(OPEN_LOOP_SINE, 2.0)
    root = tmp_path / "runs"
    w, ncol = _live_writer(root / "live", cfg)
    block = np.zeros((400, ncol))
    block[:, 0] = np.arange(400) * 1e-3
    w.append(block)
    result = CliRunner().invoke(app, ["watch", "live", "--runs-dir", str(root), "--interval", "0.05",
                                      "--timeout", "0.2"])
    assert result.exit_code == 124, result.output
    assert result.stdout.strip().splitlines()[-1].startswith("running")
    assert result.stderr.strip() == "still running after --timeout 0.2 s"
    w.finish({**w.attrs, "status": "complete", "reason": "", "ticks": w.rows}, {})


def test_a_streamed_run_finishes_while_a_reader_of_its_process_holds_its_file_open(tmp_path):
    """HDF5 refuses to open a file a second time in one process with other locking flags: the
    writer's read-back of its streamed rows at its end opens the file as readers do
    (``readers.open_read``), so a reader of the same process (``watch`` in a thread, a
    notebook) that holds it open does not make the run fail (the race the watch test hit)."""
    cfg = short(OPEN_LOOP_SINE, 2.0)
    w, ncol = _live_writer(tmp_path / "live", cfg)
    block = np.zeros((400, ncol))
    block[:, 0] = np.arange(400) * 1e-3
    w.append(block)
    w.close_stream()  # (finish's first step: a reader that opens now takes open_read's first flags)
    with storage.open_read(w.path) as held:
        path = w.finish({**w.attrs, "status": "complete", "reason": "", "ticks": w.rows}, {})
        assert held["signals"][w.specs[0][0]].shape == (400,)
    with storage.open_read(path) as f:
        assert f.attrs["status"] == "complete" and f["signals"][w.specs[0][0]].shape == (400,)


def test_a_simulation_hands_its_column_buffers_over_and_a_pool_buffer_is_copied(tmp_path):
    """A simulation's sink gives each block's buffer (laid out by column) to the writer, which
    keeps it as it is; a rig's pooled buffer is reused, so the writer copies it."""
    from hydrocli.storage import FileSink

    specs = [("a", "m", ""), ("b", "Pa", "")]
    (tmp_path / "r").mkdir()
    w = storage.RunWriter(tmp_path / "r", {"ticks_planned": 10, "rate_Hz": 1000.0}, specs, {}, keep=100, lazy=True,
                        durable=False)
    sink = FileSink(w, 2, 10, threaded=False)
    buf = sink.acquire()
    assert buf.shape == (10, 2) and buf.T.flags.c_contiguous
    buf[:] = np.arange(20.0).reshape(10, 2)
    sink.submit(buf, 10)
    kept = w._kept[0]
    assert np.shares_memory(kept, buf) and np.array_equal(kept, np.arange(20.0).reshape(10, 2).T)
    pooled = np.arange(20.0).reshape(10, 2)  # row-major, the caller's to reuse
    (tmp_path / "s").mkdir()
    w2 = storage.RunWriter(tmp_path / "s", {"ticks_planned": 10, "rate_Hz": 1000.0}, specs, {}, keep=100, lazy=True,
                         durable=False)
    w2.append(pooled)
    pooled[:] = -1.0
    assert not np.shares_memory(w2._kept[0], pooled) and w2._kept[0][1, 9] == 19.0
    for wr in (w, w2):
        wr.discard()


# ---------------------------------------------------------------- storage failures


@pytest.fixture
def fallback(tmp_path, monkeypatch):
    root = tmp_path / "fallback"
    for where in (storage, folders):  # (the runner asks the face, the hand-over its module)
        monkeypatch.setattr(where, "fallback_root", lambda: root)
    return root


def _fail_appends_under(monkeypatch, root, after: int, err=errno.ENOSPC):
    append = storage.RunWriter.append
    calls = {"n": 0}

    def failing(self, rows, **kw):
        if str(self.dir).startswith(str(root)):
            calls["n"] += 1
            if calls["n"] > after:
                raise OSError(err, os.strerror(err))
        return append(self, rows, **kw)

    monkeypatch.setattr(storage.RunWriter, "append", failing)


def test_a_full_disk_mid_run_moves_the_run_to_the_fallback_folder(tmp_path, fallback, monkeypatch):
    runs = tmp_path / "runs"
    _fail_appends_under(monkeypatch, runs, after=2)
    cfg = short(OPEN_LOOP_SINE, 2.0, *NOISY)
    out = runner.execute(cfg, runs, block=300)
    assert out.status == "complete"
    assert out.path.parent.parent == fallback and "No space left on device" in out.stored_instead
    a, sig = _stored(out.path)
    assert a["status"] == "complete" and int(a["ticks"]) == 2000
    whole = runner.simulate(cfg, block=cfg.n_ticks)
    for i, name in enumerate(whole.names):
        assert np.array_equal(sig[name], whole.data[:, i]), name
    assert os.listdir(runs) == []  # nothing half-stored left behind


def test_cli_says_where_the_run_went_and_exits_non_zero(tmp_path, fallback, monkeypatch):
    runs = tmp_path / "runs"
    _fail_appends_under(monkeypatch, runs, after=0, err=errno.EFBIG)
    result = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), "duration=0.5", "--runs-dir", str(runs)])
    assert result.exit_code == 1
    err = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "File too large" in err[0] and f"stored in {fallback}" in err[0]
    assert "Traceback" not in result.stderr
    (run,) = [d for d in fallback.iterdir() if not d.name.startswith(".")]  # (not the index)
    assert storage.info(fallback, run.name).attrs["status"] == "complete"


def test_an_unwritable_runs_folder_runs_into_the_fallback(tmp_path, fallback, monkeypatch):
    runs = tmp_path / "runs"
    stage = storage.stage

    def read_only(root, name, run_id=None):
        if root == runs:
            raise storage.StoreUnwritable(f"--runs-dir {root}: cannot make a run folder in it (Read-only file system)")
        return stage(root, name, run_id)

    monkeypatch.setattr(storage, "stage", read_only)
    out = runner.execute(short(OPEN_LOOP_SINE, 0.3), runs)
    assert out.status == "complete" and "Read-only file system" in out.stored_instead
    assert out.path.parent.parent == fallback


def test_a_failing_final_write_moves_the_finished_run(tmp_path, fallback, monkeypatch):
    runs = tmp_path / "runs"
    finish = storage.RunWriter.finish

    def full(self, attrs, metrics, last_word=None, dest_dir=None):
        if dest_dir is None:
            raise OSError(errno.ENOSPC, "No space left on device")
        return finish(self, attrs, metrics, last_word, dest_dir)

    monkeypatch.setattr(storage.RunWriter, "finish", full)
    out = runner.execute(short(OPEN_LOOP_SINE, 0.3), runs)
    assert out.status == "complete" and out.path.parent.parent == fallback
    assert _stored(out.path)[0]["status"] == "complete" and os.listdir(runs) == []


def test_when_the_fallback_fails_too_the_rows_so_far_are_kept_and_the_run_fails(tmp_path, fallback, monkeypatch):
    runs = tmp_path / "runs"
    _fail_appends_under(monkeypatch, tmp_path, after=1)  # runs/ and the fallback both fail
    result = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), "duration=40", "--runs-dir", str(runs)])
    assert result.exit_code == 1 and "Traceback" not in result.stderr
    assert len([ln for ln in result.stderr.splitlines() if ln.startswith("error:")]) == 1
    (run,) = [d for d in runs.iterdir() if not d.name.startswith(".")]  # (not the index)
    info = storage.info(runs, run.name)
    assert info.attrs["status"] == "failed" and "StorageError" in info.attrs["reason"]
    assert int(info.attrs["ticks"]) == registry.traits("sim").block == 16384  # the block stored before the failure
    assert not list(fallback.iterdir())


@pytest.mark.slow
def test_real_file_size_limit_in_a_subprocess(tmp_path):
    """RLIMIT_FSIZE for real (HDF5 must never meet it: h5py cannot close such a file and the
    interpreter then crashes): the run moves or fails cleanly, one error line, no traceback."""
    import resource
    import subprocess
    import sys

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (2_000_000, 2_000_000))

    env = {**os.environ, "PYTHONPATH": str(CONFIGS.parent), "TMPDIR": str(tmp_path)}
    p = subprocess.run([sys.executable, "-m", "hydrocli", "run", str(OPEN_LOOP_SINE), "duration=60",
                        "--runs-dir", str(tmp_path / "runs")], preexec_fn=limit, capture_output=True,
                       text=True, env=env, timeout=120)
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr
    assert len([ln for ln in p.stderr.splitlines() if ln.startswith("error:")]) == 1
    assert "File too large" in p.stderr


@pytest.mark.parametrize("tick", ["python", "compiled"])
def test_rows_are_handed_over_at_least_once_a_second_of_wall_time(tmp_path, monkeypatch, tick):
    """On a slow (paced) backend a block of B ticks lasts longer than a second: the rows filled
    so far are handed over anyway (here the clock is made to say a second passed every time).
    A paced backend has no compiled tick (python); the compiled tick looks at the clock between
    its chunks (here made as short as the interpreter's look, 64 ticks)."""
    from hydrocli.run import engine
    from hydrocli.backends.sim import SimBackend

    rec = _Recorder(monkeypatch)
    monkeypatch.setattr(engine, "FLUSH_EVERY_S", 0.0)
    if tick == "python":
        monkeypatch.setattr(SimBackend, "tick_kernels", lambda self: None)
    else:
        monkeypatch.setattr(engine, "COMPILED_CHUNK", engine._CLOCK_MASK + 1)
    out = runner.execute(short(OPEN_LOOP_SINE, 0.3), tmp_path, block=4096)
    assert out.status == "complete"
    mask = engine._CLOCK_MASK + 1
    assert rec.events[:3] == [("append", mask)] * 3  # every mask+1 ticks, inside one block
    assert sum(m for e in rec.events if e != "stop" for m in [e[1]]) == 300
    a, sig = _stored(out.path)
    assert np.array_equal(sig["t"], np.arange(300) * 1e-3)
