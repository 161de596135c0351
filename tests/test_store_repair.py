"""A crashed run's file, which its dead writer left marked open for writing (SWMR), is closed
by the first ``list`` or ``show`` that finds it (hydrocli.storage.repair), so plain h5py opens
it: every row stored before the crash bit-identical, every attribute kept, status crashed,
the checksum the readers verify; idempotent; never while the writer lives.  The real SIGKILL
of a real run, read with xarray too: tests/test_crash.py."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import ROOT
from hydrocli import storage
from hydrocli.storage import folders, repair

pytestmark = [pytest.mark.slow,  # every crash is a real writer process that SIGKILLs itself
              pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals and flock")]

RUN_ID = "20260101T000000000Z_fake_crash"
SPECS = [("t", "s", "time"), ("position", "m", "piston position"), ("force", "N", "piston force")]
ROWS = 3 * 4096 + 1000  # three whole chunks and part of a fourth

#: a writer that streams ROWS rows (a fixed random series), flushes, and SIGKILLs itself
_WRITER = """
import os, signal, sys
from pathlib import Path
import numpy as np
from hydrocli.storage import writer
d = Path(sys.argv[1])
d.mkdir(parents=True)
specs = {specs!r}
w = writer.RunWriter(d, {{"name": "fake_crash", "rate_Hz": 1000.0, "duration_s": 600.0, "ticks_planned": 600000,
                         "config": "duration: 600\\n", "seed": 7}}, specs,
                     {{"A1": (1.2e-3, {{"unit": "m^2", "source": "thesis", "description": "piston area"}})}},
                     compress={compress}, durable=False)
rows = np.random.default_rng(7).standard_normal(({rows}, len(specs)))
rows[:, 0] = np.arange({rows}) * 1e-3
w.append(rows[:{rows} // 2])
w.append(rows[{rows} // 2:])
w.f.flush()
os.kill(os.getpid(), signal.SIGKILL)
"""


def expected_rows() -> np.ndarray:
    rows = np.random.default_rng(7).standard_normal((ROWS, len(SPECS)))
    rows[:, 0] = np.arange(ROWS) * 1e-3
    return rows


def crash(root: Path, compress: bool = True) -> Path:
    """A run folder under ``root`` whose writer was SIGKILLed after storing ROWS rows."""
    run_dir = root / RUN_ID
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", _WRITER.format(specs=SPECS, compress=compress, rows=ROWS),
                        str(run_dir)], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == -9, p.stderr[-2000:]
    return run_dir


def snapshot(path: Path) -> dict:
    """Everything a reader sees of a run file (read with SWMR, so a crashed one too)."""
    def attrs(obj):
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in obj.attrs.items()
                if k not in ("DIMENSION_LIST", "REFERENCE_LIST")}

    with h5py.File(path, "r", swmr=True, locking=False) as f:
        return {"root": attrs(f), "groups": sorted(f),
                "signals": {k: (ds[()].tobytes(), ds.dtype.str, attrs(ds)) for k, ds in f["signals"].items()},
                "signals_attrs": attrs(f["signals"]),
                "plant_params": {k: (ds[()], attrs(ds)) for k, ds in f["plant_params"].items()}}


@pytest.mark.parametrize("compress", [True, False])
def test_list_closes_a_crashed_file_so_plain_h5py_opens_it_with_every_row(tmp_path, compress):
    root = tmp_path / "runs"
    run_dir = crash(root, compress)
    path = run_dir / "run.h5"
    assert folders.left_open(path)
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    before = snapshot(path)

    (entry,) = storage.list_runs(root)

    assert entry.status == "crashed" and int(entry.attrs["ticks"]) == ROWS and not entry.problem
    assert not folders.left_open(path)
    after = snapshot(path)
    with h5py.File(path, "r") as f:  # plain h5py, default flags
        assert f.attrs["status"] == "crashed"
        assert "died before it closed the file" in f.attrs["reason"] and str(ROWS) in f.attrs["reason"]
        assert int(f.attrs["ticks"]) == ROWS
        # every row, bit for bit; t still the dimension scale of the others
        rows = expected_rows()
        for i, (name, _, _) in enumerate(SPECS):
            assert f["signals"][name][()].tobytes() == rows[:, i].tobytes()
        assert f["signals/t"].is_scale and f["signals/position"].dims[0]["t"] == f["signals/t"]
        assert f["signals/position"].compression == ("gzip" if compress else None)
        assert f.attrs["signals_sha256"] == storage.signals_checksum(f["signals"])
    assert after["signals"] == before["signals"] and after["plant_params"] == before["plant_params"]
    assert after["signals_attrs"] == before["signals_attrs"] and after["groups"] == before["groups"]
    kept = {k: v for k, v in before["root"].items() if k not in ("status", "reason")}
    assert {k: after["root"][k] for k in kept} == kept
    # the readers verify the new checksum, and the folder is left as a finished run's
    info = storage.info(root, RUN_ID)
    assert info.attrs["status"] == "crashed" and int(info.attrs["ticks"]) == ROWS
    sig, units, _ = storage.load_signals(path)
    assert sig["force"].tobytes() == expected_rows()[:, 2].tobytes() and units["force"] == "N"
    assert sorted(p.name for p in run_dir.iterdir()) == ["run.h5"]


def test_closing_is_idempotent_and_a_second_list_leaves_the_file_alone(tmp_path):
    root = tmp_path / "runs"
    run_dir = crash(root)
    storage.list_runs(root)
    path = run_dir / "run.h5"
    st, data = os.stat(path), path.read_bytes()
    assert repair.close_crashed(run_dir) is False
    (entry,) = storage.list_runs(root)
    storage.info(root, RUN_ID)
    assert entry.status == "crashed" and path.read_bytes() == data and os.stat(path).st_mtime_ns == st.st_mtime_ns


def test_show_closes_a_crashed_file_too(tmp_path):
    root = tmp_path / "runs"
    run_dir = crash(root)
    info = storage.info(root, RUN_ID)
    assert info.attrs["status"] == "crashed" and int(info.attrs["ticks"]) == ROWS
    assert not folders.left_open(run_dir / "run.h5")
    h5py.File(run_dir / "run.h5", "r").close()


def test_a_file_whose_writer_holds_the_lock_is_never_touched(tmp_path):
    root = tmp_path / "runs"
    run_dir = crash(root)
    path = run_dir / "run.h5"
    data = path.read_bytes()
    lock = folders.take_lock(run_dir, "here")  # (a live writer holds it so: flock is per open file)
    try:
        (entry,) = storage.list_runs(root)
        assert entry.status == "running"
        assert repair.close_crashed(run_dir) is False
        assert path.read_bytes() == data and folders.left_open(path)
    finally:
        folders.release_lock(run_dir, lock, remove=False)
    assert storage.list_runs(root)[0].status == "crashed" and not folders.left_open(path)


def test_two_lists_at_once_leave_one_sound_closed_file(tmp_path):
    root = tmp_path / "runs"
    run_dir = crash(root)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [subprocess.Popen([sys.executable, "-m", "hydrocli", "list", "--runs-dir", str(root)], env=env, cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(3)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [e for _, e in outs]
    assert all("crashed" in o for o, _ in outs)
    with h5py.File(run_dir / "run.h5", "r") as f:
        assert f.attrs["status"] == "crashed"
        assert f["signals/position"][()].tobytes() == expected_rows()[:, 1].tobytes()
    assert sorted(p.name for p in run_dir.iterdir()) == ["run.h5"]


def test_the_value_copy_when_raw_chunks_cannot_be_had_keeps_the_same_bytes(tmp_path, monkeypatch):
    root = tmp_path / "runs"
    run_dir = crash(root)
    before = snapshot(run_dir / "run.h5")

    def refuse(*args, **kwargs):
        raise OSError("no raw chunk")

    monkeypatch.setattr(repair, "copy_chunks", refuse)
    assert repair.close_crashed(run_dir) is True
    after = snapshot(run_dir / "run.h5")
    assert after["signals"] == before["signals"]
    assert storage.info(root, RUN_ID).attrs["status"] == "crashed"


def test_a_file_that_cannot_be_written_beside_is_left_as_it_was(tmp_path, monkeypatch):
    root = tmp_path / "runs"
    run_dir = crash(root)
    data = (run_dir / "run.h5").read_bytes()

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(repair, "signals_checksum", full)
    (entry,) = storage.list_runs(root)  # (list goes on: the file is still read with SWMR)
    assert entry.status == "crashed" and int(entry.attrs["ticks"]) == ROWS
    assert (run_dir / "run.h5").read_bytes() == data
    assert not [p for p in os.listdir(run_dir) if p.endswith(".tmp")]


def test_left_open_reads_only_the_superblock_flags(tmp_path):
    p = tmp_path / "x.h5"
    with h5py.File(p, "w", libver="latest") as f:
        f.create_dataset("x", shape=(0,), maxshape=(None,), chunks=(16,), dtype="f8")
        f.swmr_mode = True
        f.flush()
        assert folders.left_open(p)
    assert not folders.left_open(p)
    with h5py.File(p, "w") as f:  # a version 0 superblock: no such flags
        assert not folders.left_open(p)
    (tmp_path / "y.h5").write_bytes(b"not hdf5 at all")
    assert not folders.left_open(tmp_path / "y.h5") and not folders.left_open(tmp_path / "none.h5")


def test_show_closes_a_run_the_index_still_has_as_running(tmp_path):
    """An index entry made while the writer lived says running; show after its death closes it."""
    root = tmp_path / "runs"
    run_dir = crash(root)
    lock = folders.take_lock(run_dir, "here")
    try:
        assert storage.list_runs(root)[0].status == "running"
    finally:
        folders.release_lock(run_dir, lock, remove=False)
    assert storage.cached_entry(run_dir).status == "running"
    assert storage.info(root, RUN_ID).attrs["status"] == "crashed"
    assert not folders.left_open(run_dir / "run.h5")
    with h5py.File(run_dir / "run.h5", "r") as f:
        assert f.attrs["status"] == "crashed" and int(f.attrs["ticks"]) == ROWS


def test_a_list_after_the_close_imports_neither_numpy_nor_h5py(tmp_path):
    root = tmp_path / "runs"
    crash(root)
    storage.list_runs(root)  # closes it, and the index takes the closed file's entry
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "hydrocli", "list", "--runs-dir", str(root)],
                       env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "crashed" in p.stdout, p.stderr[-2000:]
    mods = {line.split("|")[-1].strip().split(".")[0] for line in p.stderr.splitlines()
            if line.startswith("import time:")}
    assert "hydrocli" in mods and not mods & {"numpy", "h5py"}
