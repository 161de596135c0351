"""hydroservo commission end to end on the virtual rig: a served plant it has never seen
(plants a, b, c: up to 30 % from thesis_rig), its own process, wall-clock time.

Bounds are the issue's, with the load force scored by the commissioned config in simulation
on the plant itself (only a simulation knows the true position)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import CONFIGS, ROOT
from hydrocli import storage
from hydrocli.model.params import PlantParams
from test_docs import _run_file

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # the virtual rig in its own process, in wall-clock time, for minutes

ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
RIG = CONFIGS / "rig_ch6_force_tracking_1hz_daq.yaml"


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


def _check(plant: str, doc: dict, stderr: str, root: Path, sim_metrics: dict) -> None:
    """What a commissioning of ``plant`` on the virtual rig must give: ``doc`` (commission.json),
    its stage lines (``stderr``), the files in ``root``, and the commissioned config's metrics
    in simulation on the plant itself (``sim_metrics``)."""
    lines = [ln for ln in stderr.splitlines() if ln.startswith("[")]
    assert [ln.split()[1] for ln in lines] == ["excite", "identify", "map", "choose", "prove", "record"]
    assert doc["proof"]["verdict"] == "stable"
    assert doc["proof"]["metrics"]["rms_error_pct"]["value"] <= 10.0
    for name in ("k", "alpha", "gamma"):
        assert {"value", "low", "high", "unit"} <= set(doc["identified"][name])
    # the identified model against the served plant's (the rig's timing on a loaded machine
    # biases alpha and gamma first: docs/commission.md); alpha, gamma and k are required (the
    # commissioning stops without them), m and the friction levels may come out not determined
    # on a slow machine (their interval wide: the rig's timing blurs the acceleration), and are
    # then left out of the identified parameter file, m with the options that use it
    pfile = CONFIGS / "plants" / f"{plant}.yaml"
    truth = PlantParams(**yaml.safe_load(pfile.read_text())["plant"]["params"])
    folder = root / "commissions" / plant
    identified = yaml.safe_load((folder / "params.yaml").read_text())["plant"]["params"]
    for name in ("m", "k", "Fk_pos", "Fk_neg", "alpha", "gamma"):
        e = doc["identified"][name]
        if not e["reliable"] and name in ("m", "Fk_pos", "Fk_neg"):
            assert name not in identified, (name, e)
            if name == "m":
                assert any(n.startswith("m not determined") for n in doc["identification_notes"]), doc
            continue
        assert e["reliable"], (name, e)
        assert e["value"] == pytest.approx(getattr(truth, name), rel=0.10), (name, e["value"], getattr(truth, name))
    assert sim_metrics["load_force_rms_error_pct"]["value"] <= 15.0, sim_metrics


@pytest.mark.parametrize("plant", ["plant_b", "plant_c"])
def test_commission_a_plant_on_the_virtual_rig(plant, tmp_path):
    pfile = CONFIGS / "plants" / f"{plant}.yaml"
    proc, address = served(tmp_path, "--params", str(pfile))
    root = tmp_path / "runs"
    try:
        t0 = time.perf_counter()
        res = hydroservo("commission", RIG, f"backend.address={address}", "--name", plant, "--json", "--runs-dir", root)
        wall = time.perf_counter() - t0
    finally:
        stop(proc)
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads(res.stdout)
    assert wall <= 300.0
    sim = hydroservo("run", root / "commissions" / plant / "commissioned.yaml", "backend=sim",
                     f"plant.params={{file: {pfile}}}", "--json", "--runs-dir", root)
    assert sim.returncode == 0, sim.stderr
    _check(plant, doc, res.stderr, root, json.loads(sim.stdout)["metrics"])
    listed = json.loads(hydroservo("list", "--where", f"tag.commission={plant}", "--json", "--runs-dir", root).stdout)
    assert {r["run_id"] for r in doc["runs"]} <= {r["id"] for r in listed["runs"]}


def test_commission_md_commissions_plant_a_on_the_virtual_rig(tmp_path):
    """docs/commission.md's commands, verbatim (tests/test_docs.py runs them here, not itself):
    the rig served with plant_a, its commissioning, the commissioned config in simulation on
    plant_a, the commissioning's runs listed; then what they made, as for the other plants."""
    t0 = time.perf_counter()
    done = _run_file("docs/commission.md", tmp_path)
    wall = time.perf_counter() - t0
    assert wall <= 300.0
    (commission,) = [res for cmd, res in done if cmd.startswith("hydroservo commission ")]
    (listed,) = [res for cmd, res in done if cmd.startswith("hydroservo list ")]
    root = tmp_path / "runs"
    doc = json.loads((root / "commissions" / "plant_a" / "commission.json").read_text())
    latest = storage.list_runs(root)[0]  # (the commissioned config's run in simulation, the last one made)
    assert latest.attrs["backend"] == "sim", latest.attrs
    assert latest.run_id not in {r["run_id"] for r in doc["runs"]}
    sim_metrics = {k: {"value": v, "unit": u} for k, (v, u) in latest.metrics.items()}
    _check("plant_a", doc, commission.stderr, root, sim_metrics)
    assert all(r["run_id"] in listed.stdout for r in doc["runs"]), listed.stdout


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
    # (which safety limit stops it first, the end stop or the pressure, depends on the rig's timing)
    assert (last.startswith("error: commission sat: excite: excitation run sine")
            and re.search(r"safety: (position|load_pressure) .* (above|below) its limit", last)
            or last.startswith("error: commission sat: identify:") and "valve is at its stroke limit" in last), last
    assert "runs kept:" in last
    doc = json.loads((root / "commissions" / "sat" / "commission.json").read_text())
    assert doc["stage"] in ("excite", "identify") and doc["runs"] and doc["error"]
    kept = [r["run_id"] for r in doc["runs"]]
    assert all((root / r / "run.h5").is_file() for r in kept)
