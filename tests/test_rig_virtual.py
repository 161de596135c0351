"""The daq backend on the virtual rig, for real: separate processes, a Unix socket, wall-clock time.

Short runs (about a second each); assertions on states, counts and generous bounds, never on
tight timings (the machine is a loaded 2-core VM)."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import CONFIGS, OPEN_LOOP_SINE, ROOT
from hydrocli.backends.drivers.virtual import (BAD_VERSION, HELLO_LEN, OK, OP_HELLO, OP_STATUS, OP_WRITE, PROTOCOL,
                                               REP, REQ)
from hydrocli.cli import app

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # a virtual rig in its own process, in wall-clock time

ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
DAQ = ["backend.type=daq", "metrics.settle_time=0"]


@contextmanager
def rig_server(tmp_path: Path, *overrides: str, config: Path = OPEN_LOOP_SINE):
    """`hydroservo rig serve` as its own process; yields (address, log file, process)."""
    sock, log = tmp_path / "rig.sock", tmp_path / "rig.log"
    proc = subprocess.Popen([sys.executable, "-m", "hydrocli", "rig", "serve", str(config), *DAQ, *overrides,
                             "--socket", str(sock), "--log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=ENV, cwd=ROOT)
    try:
        line = proc.stdout.readline().decode().strip()
        assert line == f"unix:{sock}", line
        yield line, log, proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)
        proc.stdout.close()


@pytest.fixture(scope="module")
def shared_rig(tmp_path_factory):
    """One standalone rig for the tests that need no faults (each session starts the plant afresh)."""
    with rig_server(tmp_path_factory.mktemp("shared_rig"), "backend.watchdog=0.1") as server:
        yield server


def status(address: str, timeout: float = 5.0) -> dict:
    """Ask the rig what it outputs (a new connection: the runner must have gone)."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    deadline = time.monotonic() + timeout
    while True:
        try:
            s.connect(address[len("unix:"):])
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
    s.sendall(REQ.pack(OP_STATUS, 0.0))
    buf = b""
    while len(buf) < REP.size:
        buf += s.recv(REP.size - len(buf))
    s.close()
    _, u, tripped, since, t = REP.unpack(buf)
    return {"output": u, "tripped": bool(tripped), "since": since, "t": t}


def recv_exact(s: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = s.recv(n - len(buf))
        assert chunk, "the rig closed the connection"
        buf += chunk
    return buf


def hello(s: socket.socket) -> tuple[tuple, dict]:
    """The handshake of this version's wire protocol: (the answer, the served plant)."""
    s.sendall(REQ.pack(OP_HELLO, float(PROTOCOL)))
    reply = REP.unpack(recv_exact(s, REP.size))
    assert reply[0] == OK and reply[4] == PROTOCOL, reply
    n = HELLO_LEN.unpack(recv_exact(s, HELLO_LEN.size))[0]
    return reply, json.loads(recv_exact(s, n))


def wait_for(pred, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def run_cli(tmp_path, *args):
    res = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), *DAQ, *args, "--runs-dir", str(tmp_path / "runs"),
                                   "--json"])
    out = json.loads(res.stdout.strip().splitlines()[-1]) if res.stdout.strip() else {}
    return res, out


def test_private_rig_run_completes_with_timing_in_the_file(tmp_path):
    res, out = run_cli(tmp_path, "duration=1")
    assert res.exit_code == 0, res.output
    assert out["status"] == "complete"
    m = out["metrics"]
    for k in ("tick_lateness_p50", "tick_lateness_p99", "tick_lateness_max", "tick_compute_p50",
              "tick_compute_p99", "tick_overruns"):
        assert k in m and m[k]["value"] >= 0
    assert m["tick_lateness_p50"]["value"] <= m["tick_lateness_p99"]["value"] <= m["tick_lateness_max"]["value"]
    with h5py.File(out["path"]) as f:
        a = f.attrs
        assert a["backend"] == "daq" and a["daq_driver"] == "virtual" and a["ticks"] == 1000
        assert a["timing_mode"] == "software-timed on demand"
        assert a["rt_gc_off"].startswith("yes") and a["rt_sched_fifo"] == "not requested"
        assert a["safe_output"] == "written (-0.05 V) at stop"
        assert "client connected" in a["rig_log"] and "output -> safe -0.05 V" in a["rig_log"]
        sig = f["signals"]
        assert sig["tick_lateness"].attrs["units"] == "s" and sig["position"].attrs["origin"] == "measured"
        assert "position_true" not in sig and "force" not in sig
        # the virtual rig measures through the 12-bit converter: position moves in whole counts
        x = sig["position"][:]
        counts = x / (0.0075 * 20.0 / 4096)
        assert np.allclose(counts, np.round(counts), atol=1e-6)
        assert np.ptp(x) > 0.005  # the open-loop sine moves the piston by millimetres


def test_closed_loop_on_the_rig_tracks_like_the_sim(tmp_path, shared_rig):
    # the plant in wall-clock time behind the rig agrees with the sim plant (same config): the tracking
    # error of a closed loop is within what jitter and 12-bit quantisation explain (open loop would
    # integrate every late tick into a position drift, so the comparison is closed loop)
    from hydrocli.config import load_config
    from hydrocli.judge.metrics import compute
    from hydrocli.run.runner import simulate

    cfg = CONFIGS / "ch2_closed_loop_sine.yaml"
    res = CliRunner().invoke(app, ["run", str(cfg), *DAQ, "duration=2", f"backend.address={shared_rig[0]}",
                                   "--runs-dir", str(tmp_path / "runs"), "--json"])
    assert res.exit_code == 0, res.output
    rig = json.loads(res.stdout)["metrics"]["rms_error"]["value"]
    sim_cfg = load_config(cfg, ["duration=2", "metrics.settle_time=0"])
    sim = compute(simulate(sim_cfg).as_dict(), sim_cfg)["rms_error"][0]
    assert sim > 0.003  # the P loop lags the 1 Hz sine by millimetres in sim ...
    assert abs(rig - sim) < 0.25 * sim  # ... and on the rig alike


def test_rig_killed_mid_run_is_device_loss_failed_exit_1(tmp_path):
    with rig_server(tmp_path) as (address, log, proc):
        runner = CliRunner()
        import threading

        def kill_when_connected():
            wait_for(lambda: "first command" in log.read_text() if log.exists() else False, 120)
            time.sleep(0.5)
            proc.send_signal(signal.SIGKILL)

        th = threading.Thread(target=kill_when_connected)
        th.start()
        res = runner.invoke(app, ["run", str(OPEN_LOOP_SINE), *DAQ, "duration=20", f"backend.address={address}",
                                  "--runs-dir", str(tmp_path / "runs")])
        th.join()
    assert res.exit_code == 1, res.output
    err = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and err[0].startswith("error: run failed: device lost: ")
    path = next((tmp_path / "runs").glob("*/run.h5"))
    with h5py.File(path) as f:
        assert f.attrs["status"] == "failed"
        ticks = int(f.attrs["ticks"])
        assert 200 < ticks < 5000  # killed ~0.5 s into the run: the rows up to the loss are kept
        assert f["signals/t"].shape == (ticks,)
        assert "device lost" in f.attrs["safe_output"] or f.attrs["safe_output"].startswith("not written")


def test_rig_watchdog_goes_safe_when_commands_stop(shared_rig):
    address, log, proc = shared_rig
    start = len(log.read_text())
    if True:  # a hung runner: connected, one command, then silent
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(address[len("unix:"):])
        hello(s)
        for op, v in ((OP_WRITE, 2.0), (OP_STATUS, 0.0)):
            s.sendall(REQ.pack(op, v))
            reply = REP.unpack(s.recv(REP.size))
        assert reply[1] == 2.0 and reply[2] == 0.0  # holding 2 V, watchdog not tripped
        # a hung runner: connected, silent
        assert wait_for(lambda: "watchdog: no command for" in log.read_text()[start:], 5)
        s.sendall(REQ.pack(OP_STATUS, 0.0))
        _, u, tripped, since, _ = REP.unpack(s.recv(REP.size))
        assert u == -0.05 and tripped == 1.0 and since > 0.1
        line = next(ln for ln in log.read_text()[start:].splitlines() if "watchdog: no command for" in ln)
        idle = float(re.search(r"no command for ([0-9.]+) s \(limit 0.1 s\)", line).group(1))
        assert 0.1 <= idle < 1.0  # tripped at its watchdog time (generous bound for a loaded machine)
        assert line.endswith("output -> safe -0.05 V")
        s.close()


def test_position_limit_inside_the_working_range_trips(tmp_path, shared_rig):
    # open loop 1 V sine: the piston rises past 8 mm within the first half second
    res, out = run_cli(tmp_path, "duration=1", "backend.safety.position=[-0.02, 0.008]",
                       f"backend.address={shared_rig[0]}")
    assert res.exit_code == 1
    assert out["status"] == "failed"
    hit = re.fullmatch(r"safety: position ([0-9.]+) m above its limit 0\.008 m \(backend\.safety\.position\) "
                       r"at t = \d\.\d{4} s", out["reason"])
    assert hit and float(hit.group(1)) > 0.008, out["reason"]
    with h5py.File(out["path"]) as f:
        x = f["signals/position"][:]
        t = f["signals/t"][:]
        ticks = int(f.attrs["ticks"])
        assert f.attrs["safe_output"] == "written (-0.05 V) at stop"
    t_trip = float(out["reason"].rsplit("t = ", 1)[1].split()[0])
    assert t_trip == pytest.approx(ticks * 1e-3)  # the tick that crossed is the first one not kept
    # every kept tick was inside the limit, and the first sample beyond it stopped the run: it tripped
    # at the tick the limit was crossed (how far beyond depends on how late that tick was)
    assert np.all(x <= 0.008) and x[-1] > 0.004
    assert 0.1 < t[-1] < 0.9


def test_ctrl_c_is_interrupted_with_the_safe_output_written(tmp_path, interrupt_at, shared_rig):
    interrupt_at(300)
    address = shared_rig[0]
    if True:
        res, out = run_cli(tmp_path, "duration=2", f"backend.address={address}")
        assert res.exit_code == 130
        assert out["status"] == "interrupted"
        st = status(address)
        assert st["output"] == -0.05
        with h5py.File(out["path"]) as f:
            assert f.attrs["safe_output"] == "written (-0.05 V) at stop" and int(f.attrs["ticks"]) == 300


def test_injected_stall_is_an_overrun_and_stop_acts(tmp_path):
    # the stall comes once per session, early (50 ms after the first command), before this loaded
    # machine is likely to make a tick 30 ms late by itself
    faults = ["backend.virtual.faults.stall.at=0.05", "backend.virtual.faults.stall.duration=0.05",
              "backend.timing.overrun.threshold=0.03"]
    with rig_server(tmp_path, *faults) as (address, log, proc):
        res, out = run_cli(tmp_path, "duration=1", *faults, f"backend.address={address}")
        assert res.exit_code == 0 and out["status"] == "complete"  # policy warn: counted, the run goes on
        m = out["metrics"]
        assert m["tick_overruns"]["value"] >= 1 and m["tick_lateness_max"]["value"] >= 0.045
        with h5py.File(out["path"]) as f:
            assert int(f.attrs["overruns"]) >= 1 and f.attrs["overrun_policy"] == "warn"
        res, out = run_cli(tmp_path, "duration=1", *faults, "backend.timing.overrun.policy=stop",
                           f"backend.address={address}")
        assert res.exit_code == 1 and out["status"] == "failed"  # policy stop: the run ends at the overrun
        late_ms = float(re.match(r"overrun: tick \d+ started ([0-9.]+) ms late \(threshold 30 ms, "
                                 r"backend\.timing\.overrun\.policy: stop\) at t = ", out["reason"]).group(1))
        assert late_ms > 30
        # the first session's stall was logged by the rig (the second run may have been stopped by a
        # tick this loaded machine made late by itself before its stall came: the policy acted either way)
        assert log.read_text().count("fault: stalling the runner's I/O for 0.05 s") >= 1


def test_device_disappears_and_sensor_stuck_at_rail(tmp_path):
    res, out = run_cli(tmp_path, "duration=2", "backend.virtual.faults.disappear_at=0.3")
    assert res.exit_code == 1 and out["status"] == "failed"
    assert out["reason"].startswith("device lost: the virtual rig closed the connection at t = ")
    assert 0.1 < float(out["reason"].rsplit("t = ", 1)[1].split()[0]) < 1.5
    res, out = run_cli(tmp_path, "duration=0.5", "backend.virtual.faults.stuck.channel=load_pressure",
                       "backend.virtual.faults.stuck.at=0.2")
    assert out["status"] == "complete"
    with h5py.File(out["path"]) as f:
        pl, t = f["signals/load_pressure"][:], f["signals/t"][:]
    lsb_pa = 1.5232e6 * 20.0 / 4096
    # stuck at its high rail (code 2047): -1.5232e6 Pa/V * 2047 counts -> the most negative reading
    rail = np.isclose(pl, -1.5232e6 * 2047 * 20.0 / 4096, atol=lsb_pa / 10)
    first = int(np.argmax(rail))
    assert rail[-1] and np.all(rail[first:])  # stuck from some tick on, to the end
    assert np.all(pl[t < 0.05] > -1.5e6) and t[first] > 0.05  # and not before the fault's time


def test_rig_check_reports_channels_and_a_stuck_sensor(tmp_path, shared_rig):
    cli = CliRunner()
    res = cli.invoke(app, ["rig", "check", str(OPEN_LOOP_SINE), "backend.type=daq", "--seconds", "0.3",
                           f"backend.address={shared_rig[0]}"])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0].startswith(f"virtual rig at {shared_rig[0]}: 300 samples per channel at 1000 Hz, output held at the safe")
    row = next(ln for ln in lines if ln.strip().startswith("position"))
    assert "Dev1/ai0" in row and "-75..75 mm" in row and row.endswith("ok")
    assert lines[-1] == "safe output -0.05 V written; device closed"
    res = cli.invoke(app, ["rig", "check", str(OPEN_LOOP_SINE), "backend.type=daq", "--seconds", "0.2", "--json",
                           "backend.virtual.faults.stuck.channel=position", "backend.virtual.faults.stuck.at=0"])
    assert res.exit_code == 1
    d = json.loads(res.stdout)
    assert not d["ok"]
    pos = d["channels"][0]
    assert pos["channel"] == "position" and pos["verdict"] == "at its rail"
    assert pos["mean"] == pytest.approx(0.0075 * 2047 * 20.0 / 4096)
    res = cli.invoke(app, ["rig", "check", str(OPEN_LOOP_SINE)])
    assert res.exit_code == 2 and "rig check needs a daq backend" in res.output


def _private_rig_of(pid: int, timeout: float = 120.0) -> tuple[int, Path]:
    """(pid, log file) of the private rig a runner process started."""
    found: list = []

    def look():
        try:
            kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        except OSError:
            return False
        for kid in kids:
            try:
                argv = Path(f"/proc/{kid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"hydrocli.rig.virtual" in argv:
                found.append((int(kid), Path(argv[argv.index(b"--log") + 1].decode())))
                return True
        return False

    assert wait_for(look, timeout)
    return found[0]


def _gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0] in ("Z", "X")
    except (OSError, IndexError):
        return True


def test_sigterm_and_sigkill_of_the_runner_with_a_private_rig(tmp_path):
    def start():
        return subprocess.Popen([sys.executable, "-m", "hydrocli", "run", str(OPEN_LOOP_SINE), *DAQ, "duration=60",
                                 "--runs-dir", str(tmp_path / "runs")], env=ENV, cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    # SIGTERM: interrupted, the safe output written first, the private rig stopped with the run
    runner = start()
    rig_pid, log = _private_rig_of(runner.pid)
    assert wait_for(lambda: log.exists() and "first command" in log.read_text(), 120)
    time.sleep(0.5)
    runner.send_signal(signal.SIGTERM)
    assert runner.wait(30) == 130
    runner.stderr.close()
    path = next((tmp_path / "runs").glob("*/run.h5"))
    with h5py.File(path) as f:
        assert f.attrs["status"] == "interrupted" and f.attrs["safe_output"] == "written (-0.05 V) at stop"
        assert "command: output -> safe -0.05 V (from the runner)" in f.attrs["rig_log"]
    assert wait_for(lambda: _gone(rig_pid), 10)
    # SIGKILL: the runner cannot clean up; its rig goes safe by itself, logs it, and exits
    runner = start()
    rig_pid, log = _private_rig_of(runner.pid)
    assert wait_for(lambda: log.exists() and "first command" in log.read_text(), 120)
    time.sleep(0.5)
    import datetime as dt

    killed = dt.datetime.now(dt.timezone.utc)
    runner.send_signal(signal.SIGKILL)
    runner.wait(10)
    runner.stderr.close()
    assert wait_for(lambda: _gone(rig_pid), 10)
    text = log.read_text()
    safe_line = next(ln for ln in text[text.index("first command"):].splitlines() if "output -> safe" in ln)
    went_safe = dt.datetime.fromisoformat(safe_line.split()[0].replace("Z", "+00:00"))
    # safe within about its watchdog time of the kill (0.1 s; generous bound for a loaded machine)
    assert (went_safe - killed).total_seconds() < 1.0, safe_line
    # it saw the connection drop or its parent vanish first, whichever came first; either way it went safe
    after = text[text.index("first command"):]
    assert "client disconnected: output -> safe -0.05 V" in after or \
        "the runner that started this rig is gone: output -> safe -0.05 V" in after
    assert text.rstrip().endswith("rig stopped")
    import shutil

    shutil.rmtree(log.parent, ignore_errors=True)


# -- the served plant: reported in the handshake, stored by the run, checked by `rig check ADDRESS`

STIFF = "plant.params.k=20000"  # not the config's plant: the controller's model says k = 16010 N/m


def test_served_plant_is_stored_by_the_run_warned_and_checked_at_its_address(tmp_path):
    from hydrocli.backends.drivers.virtual import served_plant
    from hydrocli.config import load_config

    want = served_plant(load_config(OPEN_LOOP_SINE, [*DAQ, STIFF]))
    own = served_plant(load_config(OPEN_LOOP_SINE, DAQ))
    assert want["sha256"] != own["sha256"] and want["overrides"] == {"k": 20000.0}
    with rig_server(tmp_path, STIFF) as (address, log, proc):
        assert want["sha256"][:12] in log.read_text()  # the rig's log names the plant it listens with
        res = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), *DAQ, "duration=0.3", f"backend.address={address}",
                                       "--runs-dir", str(tmp_path / "runs")])
        assert res.exit_code == 0, res.output
        warnings = [ln for ln in res.output.splitlines() if ln.startswith("warning: the rig at")]
        assert len(warnings) == 1 and "k = 20000 N/m" in warnings[0] and own["sha256"][:12] in warnings[0]
        path = next((tmp_path / "runs").glob("*/run.h5"))
        again = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), *DAQ, "duration=0.1", f"backend.address={address}",
                                         "--runs-dir", str(tmp_path / "again")])
        assert again.exit_code == 0 and "warning: the rig at" not in again.output  # (said once per process)
        with h5py.File(path) as f:
            assert f.attrs["rig_plant"] == "thesis_rig"
            assert f.attrs["rig_plant_sha256"] == want["sha256"]
            assert json.loads(f.attrs["rig_plant_overrides"]) == {"k": 20000.0}
            assert f.attrs["rig_plant_is_config_plant"] == "no"
        shown = CliRunner().invoke(app, ["show", path.parent.name, "--runs-dir", str(tmp_path / "runs")])
        assert shown.exit_code == 0, shown.output
        assert re.search(rf"^rig_plant_sha256\s+{want['sha256']}$", shown.output, re.M)

        res = CliRunner().invoke(app, ["rig", "check", address, "--seconds", "0.2"])
        assert res.exit_code == 0, res.output
        lines = res.output.splitlines()
        assert lines[0].startswith(f"virtual rig at {address}: 200 samples")
        assert lines[1] == (f"served plant: detailed thesis_rig (k = 20000 N/m), sha256 {want['sha256']}, "
                            f"substeps {want['substeps']}, sensors 12/12/12 bits, noiseless")
        row = next(ln for ln in lines if ln.strip().startswith("load_pressure"))
        assert re.search(r"-?\d+\.\d{4} V .* bar ", row) and row.endswith("ok")  # volts and SI in display units
        d = json.loads(CliRunner().invoke(app, ["rig", "check", address, "--seconds", "0.1", "--json"]).stdout)
        assert d["plant"]["sha256"] == want["sha256"] and d["ok"]


def test_a_plant_warning_names_the_parameters_that_differ_most_first():
    from hydrocli.backends.drivers.virtual import plant_differences, served_plant
    from hydrocli.config import load_config

    rig = served_plant(load_config(FORCE_DAQ, ["plant.params={file: %s}" % (CONFIGS / "plants" / "plant_a.yaml")]))
    own = served_plant(load_config(FORCE_DAQ, []))
    names = [d.split(" = ")[0] for d in plant_differences(rig, own) if " = " in d]
    assert names[:2] == ["k", "m"] and {"Ch", "Cv", "Fk_pos"} <= set(names)  # (k 25 %, m 23 %, Ch 20 % of the larger)


def test_a_run_on_a_rig_of_its_own_plant_does_not_warn_but_other_sensors_do(tmp_path, shared_rig):
    res = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), *DAQ, "duration=0.2", f"backend.address={shared_rig[0]}",
                                   "--runs-dir", str(tmp_path / "runs")])
    assert res.exit_code == 0, res.output
    assert "warning: the rig at" not in res.output
    with h5py.File(next((tmp_path / "runs").glob("*/run.h5"))) as f:
        assert f.attrs["rig_plant_is_config_plant"] == "yes"
        assert json.loads(f.attrs["rig_sensors"])["position"] == {"bits": 12, "noise_V": 0.0}
    # the same plant with the config's sensors noisy: the served (noiseless) rig is not what it describes
    res = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), *DAQ, "duration=0.2", "sensors.enabled=true",
                                   "sensors.position.noise=0.002", f"backend.address={shared_rig[0]}",
                                   "--runs-dir", str(tmp_path / "runs2")])
    assert res.exit_code == 0, res.output
    warnings = [ln for ln in res.output.splitlines() if ln.startswith("warning: the rig at")]
    assert len(warnings) == 1 and "position noise 0 V (config: 0.002 V)" in warnings[0], warnings
    assert warnings[0].endswith("(to serve this config's own: hydroservo rig serve CONFIG)")


def test_rig_check_of_a_dead_address_is_one_line_exit_1(tmp_path):
    res = CliRunner().invoke(app, ["rig", "check", f"unix:{tmp_path}/nobody.sock"])
    assert res.exit_code == 1
    assert res.output.splitlines() == [f"error: rig check: cannot connect to the virtual rig at unix:{tmp_path}/"
                                       "nobody.sock: No such file or directory (start one with: hydroservo rig serve)"]


def test_a_run_that_cannot_reach_its_rig_says_why_without_a_verdict_warning_or_a_window_note(tmp_path):
    res = CliRunner().invoke(app, ["run", str(FORCE_DAQ), f"backend.address=unix:{tmp_path}/nobody.sock", "duration=3",
                                   "--runs-dir", str(tmp_path / "runs")])
    assert res.exit_code == 1
    assert "warning: not stable" not in res.output and "inconclusive" not in res.output
    assert res.output.splitlines()[-1].startswith("error: run failed: cannot connect to the virtual rig at unix:")


def test_serve_without_config_says_its_plant_first(tmp_path):
    sock = tmp_path / "rig.sock"
    proc = subprocess.Popen([sys.executable, "-m", "hydrocli", "rig", "serve", "--socket", str(sock)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV, cwd=ROOT)
    try:
        first = proc.stderr.readline().decode().strip()
        assert proc.stdout.readline().decode().strip() == f"unix:{sock}"
    finally:
        proc.terminate()
        proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()
    assert re.fullmatch(r"virtual rig: simulating the detailed thesis_rig \(no overrides\), sha256 [0-9a-f]{12}, "
                        r"substeps 10, sensors 12/12/12 bits, noiseless \(no CONFIG: the defaults\)", first), first


def test_a_second_serve_on_a_live_socket_is_refused_and_the_first_rig_keeps_it(tmp_path):
    """A second `rig serve` on a socket a live rig listens on is one line, exit 2, and leaves the
    socket to the first rig; a socket file that nobody listens on (a dead rig's) is taken over."""
    with rig_server(tmp_path) as (address, log, proc):
        sock = address[len("unix:"):]
        second = subprocess.run([sys.executable, "-m", "hydrocli", "rig", "serve", "--socket", sock],
                                capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=60)
        assert second.returncode == 2, second.stderr
        assert second.stderr.strip().splitlines()[-1] == (
            f"error: --socket {sock}: cannot listen: a rig already listens there (stop it, or give another --socket)")
        assert status(address)["output"] == pytest.approx(-0.05)   # the first rig still answers on it, safe
    stale = tmp_path / "stale.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(stale))
    dead.close()                                           # the file stays, nobody listens
    proc = subprocess.Popen([sys.executable, "-m", "hydrocli", "rig", "serve", "--socket", str(stale)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=ENV, cwd=ROOT)
    try:
        assert proc.stdout.readline().decode().strip() == f"unix:{stale}"
    finally:
        proc.terminate()
        proc.wait(10)
        proc.stdout.close()


def test_a_handshake_of_another_protocol_fails_with_one_line(tmp_path, shared_rig):
    # an older client (HELLO without this protocol) is refused, and the rig closes the connection
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    s.connect(shared_rig[0][len("unix:"):])
    s.sendall(REQ.pack(OP_HELLO, 0.0))
    status_, proto, *_ = REP.unpack(recv_exact(s, REP.size))
    assert status_ == BAD_VERSION and proto == PROTOCOL
    assert s.recv(1) == b""
    s.close()
    assert wait_for(lambda: "handshake refused: the client speaks wire protocol 0, this rig" in shared_rig[1].read_text())
    # an older rig (answers HELLO without echoing the protocol): this client refuses it in one line
    import threading

    path = tmp_path / "old.sock"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(path))
    listener.listen(1)

    def old_rig():
        c, _ = listener.accept()
        c.recv(REQ.size)
        c.sendall(REP.pack(OK, 1e-4, 0.1, -0.05, 0.0))
        c.recv(REQ.size)  # then the client's safe output, or its close
        c.close()

    th = threading.Thread(target=old_rig, daemon=True)
    th.start()
    res = CliRunner().invoke(app, ["rig", "check", f"unix:{path}", "--seconds", "0.1"])
    th.join(10)
    listener.close()
    assert res.exit_code == 1
    assert res.output.splitlines() == [f"error: rig check: the virtual rig at unix:{path} answered the handshake "
                                       f"without wire protocol {PROTOCOL} (an older hydroservo?): run the rig and "
                                       "the runner from the same hydroservo version"]


def test_serve_takes_a_parameter_file_and_says_so(tmp_path):
    fit = tmp_path / "fit.yaml"
    fit.write_text("plant:\n  params:\n    k: 18000.0\n    m: 30.0\n")
    sock = tmp_path / "rig.sock"
    proc = subprocess.Popen([sys.executable, "-m", "hydrocli", "rig", "serve", str(OPEN_LOOP_SINE), *DAQ,
                             "--params", str(fit), "plant.params.m=25", "--socket", str(sock)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV, cwd=ROOT)
    try:
        first = proc.stderr.readline().decode().strip()
        address = proc.stdout.readline().decode().strip()
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(10)
        s.connect(str(sock))
        _, plant = hello(s)
        s.close()
    finally:
        proc.terminate()
        proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()
    assert address == f"unix:{sock}"
    assert plant["overrides"] == {"k": 18000.0, "m": 25.0}  # the command line's override wins over the file
    assert "(k = 18000 N/m, m = 25 kg)" in first and plant["sha256"][:12] in first


FORCE_DAQ = CONFIGS / "rig_ch6_force_tracking_1hz_daq.yaml"
LOAD_CELL = "backend.channels.load_force={physical: Dev1/ai3, gain: 200.0, offset: 0.0}"


def test_the_shipped_force_preset_has_a_load_cell():
    from hydrocli.config import load_config

    lc = load_config(FORCE_DAQ, []).backend.channels.load_force
    assert (lc.physical, lc.gain, lc.offset) == ("Dev1/ai3", 200.0, 0.0)
    assert load_config(FORCE_DAQ, ["backend.channels.load_force=null"]).backend.channels.load_force is None


def test_a_load_cell_on_the_rig_reads_the_spring_force_and_is_scored(tmp_path):
    # a force run with a load cell logs it as measured, and the judge scores the load force from it;
    # noiseless sensors: the load cell and k*(position - x_s), both read at the same instant, differ
    # only by the two converters' half counts
    from hydrocli.config import load_config

    over = ["duration=1.5", "metrics.settle_time=0.5", "sensors.enabled=false", LOAD_CELL,
            "backend.timing.realtime.sched_fifo=false", "backend.timing.realtime.lock_memory=false"]
    res = CliRunner().invoke(app, ["run", str(FORCE_DAQ), *over, "--runs-dir", str(tmp_path / "runs"), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    m = out["metrics"]
    assert m["load_force_rms_error_pct"]["units"] == "%" and 0 < m["load_force_rms_error_pct"]["value"] < 100
    cfg = load_config(FORCE_DAQ, over)
    P = cfg.plant.parameters()
    with h5py.File(out["path"]) as f:
        sig = f["signals"]
        assert sig["load_force"].attrs["units"] == "N" and sig["load_force"].attrs["origin"] == "measured"
        assert "position_true" not in sig
        lf, x = sig["load_force"][:], sig["position"][:]
        assert json.loads(f.attrs["rig_sensors"])["load_force"] == {"bits": 12, "noise_V": 0.0}
    assert np.ptp(lf) > 100.0  # the 131 N sine moves the spring's force
    counts = lf / (200.0 * 20.0 / 4096)
    assert np.allclose(counts, np.round(counts), atol=1e-6)  # whole counts of the 12-bit converter
    bound = P.k * 0.0075 * 20.0 / 4096 / 2 + 200.0 * 20.0 / 4096 / 2
    err = np.abs(lf - P.k * (x - P.x_s))
    assert err.max() <= bound + 1e-6, (err.max(), bound)
    # rig check lists the load cell with the other inputs
    d = json.loads(CliRunner().invoke(app, ["rig", "check", str(FORCE_DAQ), *over[3:], "--seconds", "0.1",
                                            "--json"]).stdout)
    row = d["channels"][-1]
    assert (row["channel"], row["physical"], row["units"], row["verdict"]) == ("load_force", "Dev1/ai3", "N", "ok")
    assert 500.0 < row["mean"] < P.k * 0.1  # the spring compressed near the operating point (about 1 kN)


def test_rig_check_of_an_address_lists_the_served_load_cell_and_a_rig_without_one_has_three_inputs(tmp_path,
                                                                                                   shared_rig):
    """``rig check ADDRESS`` has no config to say which inputs the rig has: the served rig's
    handshake does (a load cell in its own calibration)."""
    with rig_server(tmp_path, "sensors.enabled=false", config=FORCE_DAQ) as (address, _, _):
        d = json.loads(CliRunner().invoke(app, ["rig", "check", address, "--seconds", "0.1", "--json"]).stdout)
    assert [r["channel"] for r in d["channels"]] == ["position", "load_pressure", "valve_position", "load_force"]
    row = d["channels"][-1]
    assert (row["units"], row["verdict"]) == ("N", "ok") and 0.0 < row["mean"] < 2000.0  # the spring's force
    d = json.loads(CliRunner().invoke(app, ["rig", "check", shared_rig[0], "--seconds", "0.1", "--json"]).stdout)
    assert [r["channel"] for r in d["channels"]] == ["position", "load_pressure", "valve_position"]


def test_rig_check_reports_the_sensors_noise_not_the_pistons_drift(tmp_path):
    """Under the safe output the piston drifts (millimetres in a second); the noise column is the
    sample-to-sample scatter, so it is the sensor's: 2 mV on 7.5 mm/V is 15 µm."""
    with rig_server(tmp_path, "sensors.enabled=true", "sensors.position.noise=0.002",
                    "sensors.position.bits=16", config=FORCE_DAQ) as (address, _, _):
        d = json.loads(CliRunner().invoke(app, ["rig", "check", address, "--seconds", "1", "--json"]).stdout)
    row = d["channels"][0]
    assert row["channel"] == "position" and 0.6 * 15e-6 < row["noise"] < 1.5 * 15e-6, row


def test_without_a_load_cell_a_force_run_has_no_load_force_and_a_rig_without_one_is_refused(tmp_path, shared_rig):
    res = CliRunner().invoke(app, ["run", str(FORCE_DAQ), "duration=0.3", "metrics.settle_time=0",
                                   "backend.channels.load_force=null",
                                   "backend.timing.realtime.sched_fifo=false", "backend.timing.realtime.lock_memory=false",
                                   f"backend.address={shared_rig[0]}", "--runs-dir", str(tmp_path / "runs"), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert "load_force_rms_error_pct" not in out["metrics"] and "rms_error_pct" in out["metrics"]
    with h5py.File(out["path"]) as f:
        assert "load_force" not in f["signals"]
    # the shared rig serves no load cell: a config that has one is refused at the handshake, one line
    res, out = run_cli(tmp_path, "duration=0.2", LOAD_CELL, f"backend.address={shared_rig[0]}")
    assert res.exit_code == 1, res.output
    assert "has no load cell, this config's backend.channels.load_force needs one" in out["reason"], out
