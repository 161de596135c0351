"""hydroservo commission end to end on the virtual rig: a served plant it has never seen
(plant_a: up to 30 % from thesis_rig), its own process, wall-clock time.

Bounds are the issue's, with the load force scored by the commissioned config in simulation
on the plant itself (only a simulation knows the true position)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import CONFIGS, ROOT

pytestmark = pytest.mark.slow  # the virtual rig in its own process, in wall-clock time, for minutes

ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
RIG = CONFIGS / "rig_ch6_force_tracking_1hz_daq.yaml"
PLANT_A = CONFIGS / "plants" / "plant_a.yaml"


def hydroservo(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "hydrocli", *map(str, args)], capture_output=True, text=True,
                          env=ENV, cwd=ROOT, timeout=timeout)


def served(tmp_path: Path, *args: str):
    sock = tmp_path / "rig.sock"
    proc = subprocess.Popen([sys.executable, "-m", "hydrocli", "rig", "serve", str(RIG), *args, "--socket", str(sock),
                             "--log", str(tmp_path / "rig.log")], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            env=ENV, cwd=ROOT)
    line = proc.stdout.readline().decode().strip()
    assert line == f"unix:{sock}", line
    return proc, line


def stop(proc):
    proc.terminate()
    proc.wait(10)
    proc.stdout.close()


def test_commission_plant_a_on_the_virtual_rig(tmp_path):
    proc, address = served(tmp_path, "--params", str(PLANT_A))
    root = tmp_path / "runs"
    try:
        t0 = time.perf_counter()
        res = hydroservo("commission", RIG, f"backend.address={address}", "--name", "a", "--json", "--runs-dir", root)
        wall = time.perf_counter() - t0
    finally:
        stop(proc)
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads(res.stdout)
    assert wall <= 300.0
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("[")]
    assert [ln.split()[1] for ln in lines] == ["excite", "identify", "map", "choose", "prove", "record"]
    assert doc["proof"]["verdict"] == "stable"
    assert doc["proof"]["metrics"]["rms_error_pct"]["value"] <= 10.0
    for name in ("k", "alpha", "gamma"):
        assert {"value", "low", "high", "unit"} <= set(doc["identified"][name])
    folder = root / "commissions" / "a"
    sim = hydroservo("run", folder / "commissioned.yaml", "backend=sim", f"plant.params={{file: {PLANT_A}}}",
                     "--json", "--runs-dir", root)
    assert sim.returncode == 0, sim.stderr
    m = json.loads(sim.stdout)["metrics"]
    # the load force is k_plant/k_identified of the tracked estimate: each 1 % of k is 7.7 % of the
    # amplitude at the 1013 N mean (docs/commission.md), so the bound follows the identified k
    k_err = abs(doc["identified"]["k"]["value"] / 12007.5 - 1.0)
    assert m["load_force_rms_error_pct"]["value"] <= max(15.0, 100 * 7.7 * k_err + 5.0), (m, k_err)
    listed = json.loads(hydroservo("list", "--where", "tag.commission=a", "--json", "--runs-dir", root).stdout)
    assert {r["run_id"] for r in doc["runs"]} <= {r["id"] for r in listed["runs"]}


def test_a_rig_whose_valve_saturates_ends_with_a_clear_message(tmp_path):
    """The served valve is 100 times as sensitive as the config says.  On the rig the safe
    output alone (-0.05 V) then drives the piston to its end stop before the first tick, so the
    first excitation run stops at the safety limit; in simulation the same plant reaches the
    identification, which finds the spool at its stroke (tests/test_commission.py).  Either
    way: one line naming the stage and the runs kept, exit 2, commission.json says where."""
    proc, address = served(tmp_path, "plant.params.K=1.27e-3")
    root = tmp_path / "runs"
    try:
        res = hydroservo("commission", RIG, f"backend.address={address}", "--name", "sat", "--runs-dir", root)
    finally:
        stop(proc)
    assert res.returncode == 2, res.stderr[-2000:]
    last = res.stderr.strip().splitlines()[-1]
    assert (last.startswith("error: commission sat: excite: excitation run sine") and "safety: position" in last
            or last.startswith("error: commission sat: identify:") and "valve is at its stroke limit" in last), last
    assert "runs kept:" in last
    doc = json.loads((root / "commissions" / "sat" / "commission.json").read_text())
    assert doc["stage"] in ("excite", "identify") and doc["runs"] and doc["error"]
    kept = [r["run_id"] for r in doc["runs"]]
    assert all((root / r / "run.h5").is_file() for r in kept)
