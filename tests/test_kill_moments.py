"""A run SIGKILLed at each moment of its file's life leaves what every HDF5 reader opens.

Real processes (``runner.execute`` of the open-loop preset, 30 s simulated), each killing
itself with SIGKILL at one moment: while its file is still a temporary beside ``run.h5``,
just after the file is renamed into place (before it is opened in SWMR mode), in the loop
(after its first block is stored), and while the final file is written (before its rename).
Then ``hydroservo list`` (a process of its own) has seen the run once, and plain
``h5py.File(path)`` and ``xarray.open_dataset(path, engine="h5netcdf")`` open the file: it
says ``crashed`` and holds every row stored before the kill, bit for bit.  A run killed
before its file was in place has no ``run.h5`` (its start sidecar tells ``list`` the run)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import OPEN_LOOP_SINE, ROOT

pytestmark = [pytest.mark.slow,  # real processes, each compiling and killed
              pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals and flock")]

#: the patch that kills the process at each moment (the writer's own functions, replaced)
_MOMENTS = {
    "in_the_temporary": "writer._set_attrs = die",
    "placed_before_swmr": "writer._open_swmr_write = die",
    "in_the_loop": """
append = writer.RunWriter.append
def first_block(self, *a, **k):
    append(self, *a, **k)
    self.f.flush()
    die()
writer.RunWriter.append = first_block""",
    "in_finish": "writer.commit = die",
}

_SCRIPT = """
import os, signal, sys
from pathlib import Path
from hydrocli.config import load_config
from hydrocli.run import runner
from hydrocli.storage import writer
def die(*a, **k):
    os.kill(os.getpid(), signal.SIGKILL)
{patch}
runner.execute(load_config({config!r}, ["duration=30"]), Path(sys.argv[1]))
"""


def _killed(runs: Path, moment: str) -> Path:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", _SCRIPT.format(patch=_MOMENTS[moment], config=str(OPEN_LOOP_SINE)),
                        str(runs)], env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == -9, p.stderr[-2000:]
    (run,) = [d for d in runs.iterdir() if not d.name.startswith(".")]
    return run


def _stored(path: Path) -> dict[str, np.ndarray]:
    """The rows a reader saw before ``list`` (SWMR, as hydroservo reads a crashed file)."""
    with h5py.File(path, "r", swmr=True, locking=False) as f:
        n = min(ds.shape[0] for ds in f["signals"].values())
        return {k: ds[:n] for k, ds in f["signals"].items()}


def _list(runs: Path) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "hydrocli", "list", "--runs-dir", str(runs)], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return p.stdout


@pytest.mark.parametrize("moment", ["placed_before_swmr", "in_the_loop", "in_finish"])
def test_a_file_killed_at_any_moment_opens_everywhere_after_list(tmp_path, moment):
    runs = tmp_path / "runs"
    run = _killed(runs, moment)
    path = run / "run.h5"
    stored = _stored(path)
    if moment == "in_the_loop":
        assert 0 < stored["t"].size < 30_000
        with pytest.raises(OSError, match="already open for write"):
            h5py.File(path, "r")
    else:  # a closed file that still says running
        assert stored["t"].size == (30_000 if moment == "in_finish" else 0)

    listed = _list(runs)
    assert run.name in listed and "crashed" in listed

    with h5py.File(path) as f:  # plain h5py: no swmr, default locking
        assert f.attrs["status"] == "crashed" and int(f.attrs["ticks"]) == stored["t"].size
        assert sorted(f["signals"]) == sorted(stored)
        for k, v in stored.items():
            assert f["signals"][k][()].tobytes() == v.tobytes(), k
    assert sorted(os.listdir(run)) == ["run.h5"]  # no sidecar, lock, partial or temporary left
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    with xr.open_dataset(path, engine="h5netcdf", group="signals") as ds:
        assert ds.sizes["t"] == stored["t"].size
        assert np.array_equal(ds["t"].values, stored["t"]) and np.array_equal(ds["force"].values, stored["force"])
    with xr.open_dataset(path, engine="h5netcdf") as root:
        assert root.attrs["status"] == "crashed"
    assert "crashed" in _list(runs)  # the second look changes nothing


def test_a_run_killed_before_its_file_was_in_place_has_none_and_lists_crashed(tmp_path):
    runs = tmp_path / "runs"
    run = _killed(runs, "in_the_temporary")
    assert not (run / "run.h5").exists() and (run / "run.start.json").is_file()
    listed = _list(runs)
    assert run.name in listed and "crashed" in listed
    assert not (run / "run.h5").exists()
