"""The daq backend above its driver, with scripted drivers (no process, no wall-clock waits to speak of):
calibration, safety limits at the right tick, the safe output on every way out, overruns, device loss,
the config section and its refusals, the timing metrics."""

from __future__ import annotations

import time

import numpy as np
import pytest

from conftest import CONFIGS, OPEN_LOOP_SINE, load
from hydrocli.backends.drivers import SOFTWARE, DriverError
from hydrocli.config import ConfigError
from hydrocli.run.engine import FAILED, INTERRUPTED, run_loop

RIG_PRESET = CONFIGS / "rig_ch6_force_tracking_1hz_daq.yaml"


class ScriptedDriver:
    """A board whose inputs follow a script: volts(k) for read k; records every write."""

    name = "scripted"

    def __init__(self, volts, fail_read_at=None, sleep_at=None, sleep=0.0):
        self.volts = volts
        self.reads = 0
        self.writes: list[float] = []
        self.closed = 0
        self.fail_read_at = fail_read_at
        self.sleep_at, self.sleep = sleep_at, sleep
        self.dead = False

    def open(self, T, mode):
        return SOFTWARE

    def read(self):
        k = self.reads
        self.reads += 1
        if self.fail_read_at is not None and k >= self.fail_read_at:
            self.dead = True
            raise DriverError("device lost: scripted")
        if self.sleep_at is not None and k == self.sleep_at:
            time.sleep(self.sleep)
        return np.asarray(self.volts(k), dtype=float)

    def write(self, v):
        if self.dead:
            raise DriverError("device lost: scripted")
        self.writes.append(float(v))

    def wait_for_next_sample_clock(self):
        raise DriverError("no clock")

    def safe(self, v):
        try:
            self.write(v)
        except DriverError:
            pass

    def close(self):
        self.closed += 1

    def info(self):
        return {"daq_device": "scripted"}


def _daq_cfg(*overrides):
    return load(OPEN_LOOP_SINE, "backend.type=daq", "metrics.settle_time=0", "rate=2000", *overrides)


def _run(cfg, driver, n=None):
    from hydrocli.run import runner

    ex = runner.build(cfg)
    ex.backend.driver = driver
    n = n or cfg.n_ticks
    return run_loop(ex.backend, ex.controller, ex.reference_at, n, cfg.T, cfg.command_limit,
                    ex.ref_unit), ex.backend


def test_calibration_gain_offset_to_si():
    cfg = _daq_cfg("duration=0.01", "backend.channels.position.offset=0.05",
                   "backend.channels.load_pressure.gain=-1.0e6")
    drv = ScriptedDriver(lambda k: (2.0, -1.5, 4.0))
    res, b = _run(cfg, drv)
    assert res.status == "complete"
    assert np.allclose(res.signal("position"), 0.0075 * 2.0 + 0.05)
    assert np.allclose(res.signal("load_pressure"), 1.5e6)
    assert np.allclose(res.signal("valve_position"), 1.27e-5 * 4.0)
    assert "velocity_true" not in res.names and "force" not in res.names  # a rig has no truths
    # open loop: the command written each tick is the 1 V sine, then the safe output at stop
    assert np.allclose(drv.writes[:-1], np.sin(2 * np.pi * np.arange(20) * cfg.T)) and drv.writes[-1] == -0.05
    # every tick logs its lateness (tick 0: 0 by definition) and its compute time
    lat, comp = res.signal("tick_lateness"), res.signal("tick_compute")
    assert lat[0] == 0.0 and np.all(np.isfinite(lat)) and np.all(comp > 0)


def test_position_limit_trips_at_the_tick_it_is_crossed():
    # position ramps 0.1 mm per tick (V = k/75 -> x = 1e-4 k m); limit 4.25 mm: first crossed at k = 43
    cfg = _daq_cfg("duration=0.05", "backend.safety.position=[-0.01, 0.00425]")
    drv = ScriptedDriver(lambda k: (max(k - 1, 0) / 75.0, 0.0, 0.0))  # read 0 is the controller's init
    res, b = _run(cfg, drv)
    assert res.status == FAILED
    assert res.ticks_done == 43
    assert res.reason == ("safety: position 0.0043 m above its limit 0.00425 m (backend.safety.position) "
                          "at t = 0.0215 s")
    assert np.all(res.signal("position") <= 0.00425)
    assert drv.writes[-1] == -0.05  # the safe output, written at stop
    assert b.run_attrs()["safe_output"] == "written (-0.05 V) at stop"


def test_pressure_and_command_limits_trip():
    cfg = _daq_cfg("duration=0.05", "backend.safety.load_pressure=[-2.0e6, 2.0e6]")
    res, _ = _run(cfg, ScriptedDriver(lambda k: (0.0, -1.5 if k > 11 else 0.0, 0.0)))
    assert res.status == FAILED and res.reason.startswith("safety: load_pressure 2.2848e+06 Pa above")
    assert res.ticks_done == 11
    # open loop: the command is the 1 V sine; a 0.5 V command limit trips where sin(2 pi t) > 0.5
    cfg = _daq_cfg("duration=0.2", "backend.safety.command=[-0.5, 0.5]")
    res, _ = _run(cfg, ScriptedDriver(lambda k: (0.0, 0.0, 0.0)))
    assert res.status == FAILED and "safety: command" in res.reason and "backend.safety.command" in res.reason
    k = res.ticks_done
    assert np.sin(2 * np.pi * k * cfg.T) > 0.5 >= np.sin(2 * np.pi * (k - 1) * cfg.T)


def test_device_loss_ends_failed_with_rows_kept_and_stop_is_idempotent():
    cfg = _daq_cfg("duration=0.05")
    drv = ScriptedDriver(lambda k: (0.0, 0.0, 0.0), fail_read_at=21)
    res, b = _run(cfg, drv)
    assert res.status == FAILED and res.reason == "device lost: scripted at t = 0.0100 s"
    assert res.ticks_done == 20
    assert b.run_attrs()["safe_output"].startswith("not written (device lost: scripted)")
    b.stop()
    b.stop()
    assert drv.closed == 1


def test_interrupt_writes_the_safe_output(interrupt_at):
    interrupt_at(30)
    cfg = _daq_cfg("duration=0.05")
    drv = ScriptedDriver(lambda k: (0.0, 0.0, 0.0))
    res, _ = _run(cfg, drv)
    assert res.status == INTERRUPTED and res.ticks_done == 30
    assert drv.writes[-1] == -0.05 and len(drv.writes) == 31


def test_stall_is_an_overrun_and_the_stop_policy_acts():
    # a 50 ms stall of the read of tick 20 (read 21): tick 21 starts ~50 ms late
    cfg = _daq_cfg("duration=0.1", "backend.timing.overrun.threshold=0.02", "backend.timing.overrun.policy=stop")
    res, b = _run(cfg, ScriptedDriver(lambda k: (0.0, 0.0, 0.0), sleep_at=21, sleep=0.05))
    assert res.status == FAILED and res.reason.startswith("overrun: tick 21 started")
    assert "backend.timing.overrun.policy: stop" in res.reason and res.ticks_done == 21
    cfg = _daq_cfg("duration=0.1", "backend.timing.overrun.threshold=0.02")
    res, b = _run(cfg, ScriptedDriver(lambda k: (0.0, 0.0, 0.0), sleep_at=21, sleep=0.05))
    assert res.status == "complete" and b.overruns >= 1
    assert res.signal("tick_lateness")[21] > 0.04
    from hydrocli.backends.timing_metrics import timing

    m = timing(res.as_dict(), None, cfg)
    assert m["tick_overruns"][0] >= 1 and m["tick_lateness_max"][0] > 0.04


def test_open_failure_is_a_failed_run_at_t0():
    cfg = _daq_cfg("duration=0.05", "backend.address=unix:/nonexistent/rig.sock")
    from hydrocli.run import runner

    ex = runner.build(cfg)
    res = run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit)
    assert res.status == FAILED and res.ticks_done == 0
    assert res.reason.startswith("cannot connect to the virtual rig at unix:/nonexistent/rig.sock")
    assert ex.backend.run_attrs()["safe_output"] == "device never opened"


# ---------------------------------------------------------------- config


@pytest.mark.parametrize("overrides, where, says", [
    (["controller.velocity.estimator=true", "controller.velocity.median=false"], "controller.velocity.estimator",
     "a rig does not have"),
    (["backend.drivr=virtual"], "backend.drivr", "did you mean driver"),
    (["backend.type=dax"], "backend.type", "allowed: sim, daq"),
    (["backend.channels.position.gain=0"], "backend.channels.position.gain", "non-zero"),
    (["backend.channels.position.rnge=[0,1]"], "backend.channels.position.rnge", "did you mean range"),
    (["backend.safety.position=[0.1, 0.0]"], "backend.safety.position", "low < high"),
    (["backend.safety.velocity=[0, 1]"], "backend.safety.velocity", "unknown key"),
    (["backend.timing.mode=hardware"], "backend.timing.mode", "no sample clock"),
    (["backend.timing.overrun.policy=halt"], "backend.timing.overrun.policy", "allowed: warn or stop"),
    (["backend.address=tcp:10.0.0.1:5000"], "backend.address", "only local Unix sockets"),
    (["backend.driver=nidaqmx", "backend.address=unix:/tmp/x"], "backend.address", "for driver virtual"),
    (["backend.driver=nidaqmx", "backend.virtual.faults.latency=0.01"], "backend.virtual", "virtual only"),
    (["backend.safe_output=12"], "backend.safe_output", "outside the command channel's range"),
    (["backend.watchdog=0"], "backend.watchdog", "must be > 0"),
    (["backend.channels.load_force={physical: Dev1/ai3}"], "backend.channels.load_force.gain", "required"),
    (["backend.channels.load_force={physical: Dev1/ai3, gain: 200, bits: 16}"], "backend.channels.load_force.bits",
     "unknown key"),
    (["backend.channels.load_force={physical: Dev1/ai3, gain: 0}"], "backend.channels.load_force.gain", "non-zero"),
])
def test_daq_config_errors_name_the_key(overrides, where, says):
    base = CONFIGS / "rig_ch6_force_tracking_1hz.yaml"
    with pytest.raises(ConfigError) as ei:
        load(base, "backend.type=daq", *overrides)
    msg = str(ei.value)
    assert f"{where}:" in msg and says in msg, msg
    assert "\n" not in msg


def test_continuous_timing_is_refused_on_a_rig():
    with pytest.raises(ConfigError, match="controller.timing: continuous is a simulation-only idealisation"):
        load(RIG_PRESET, "controller.timing=continuous", "sensors.enabled=false", "controller.velocity.median=false")


def test_partial_channel_keeps_its_defaults_and_the_preset_validates():
    cfg = _daq_cfg("backend.channels.position.offset=0.05")
    ch = cfg.backend.channels.position
    assert (ch.physical, ch.gain, ch.offset, ch.range) == ("Dev1/ai0", 0.0075, 0.05, (-10.0, 10.0))
    assert ch.span == pytest.approx((-0.025, 0.125))
    rig = load(RIG_PRESET)
    assert (rig.backend.type, rig.backend.driver, rig.rate, rig.duration) == ("daq", "virtual", 1000.0, 10.0)
    assert rig.backend.safe_output == -0.05
    # everything but the backend is the sim preset's
    sim = load(CONFIGS / "rig_ch6_force_tracking_1hz.yaml")
    assert rig.controller == sim.controller and rig.reference == sim.reference and rig.plant == sim.plant


def test_rig_cli_bad_input_is_one_line_exit_2(tmp_path):
    from typer.testing import CliRunner

    from hydrocli.cli import app

    cli = CliRunner()
    for args, says in ((["rig", "serve", "backend.watchdg=1"], "backend.watchdg: unknown key 'watchdg'; did you "
                        "mean watchdog?"),
                       (["rig", "serve", "--socket", str(tmp_path / "no" / "rig.sock")], "no such folder"),
                       (["rig", "check", str(OPEN_LOOP_SINE), "backend.type=daq", "backend.timing.mode=hardware"],
                        "backend.timing.mode: the virtual rig has no sample clock")):
        res = cli.invoke(app, args)
        assert res.exit_code == 2, res.output
        err = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
        assert len(err) == 1 and says in err[0] and "Traceback" not in res.output


LOAD_CELL = "backend.channels.load_force={physical: Dev1/ai3, range: [-5, 5], gain: 200.0, offset: 10.0}"


def test_load_cell_is_absent_by_default_and_logged_as_measured_when_configured():
    from hydrocli.backends import daq

    plain = _daq_cfg()
    assert plain.backend.channels.load_force is None
    assert [n for n, _ in plain.backend.channels.measured()] == ["position", "load_pressure", "valve_position"]
    res, b = _run(plain, ScriptedDriver(lambda k: (1.0, -0.5, 0.25)), n=5)
    assert res.status == "complete" and "load_force" not in res.names and b.signals == daq.SIGNALS

    cfg = _daq_cfg(LOAD_CELL)
    lc = cfg.backend.channels.load_force
    assert (lc.physical, lc.range, lc.gain, lc.offset) == ("Dev1/ai3", (-5.0, 5.0), 200.0, 10.0)
    assert [n for n, _ in cfg.backend.channels.measured()][-1] == "load_force"
    res, b = _run(cfg, ScriptedDriver(lambda k: (1.0, -0.5, 0.25, 0.03)), n=5)
    assert res.status == "complete"
    assert ("load_force", "N") in [(s[0], s[1]) for s in b.signals]
    assert np.allclose(res.signal("load_force"), 200.0 * 0.03 + 10.0)
    assert np.allclose(res.signal("position"), 0.0075 * 1.0)  # the other channels as without it
    from hydrocli.model.signals import origin
    assert origin("load_force") == "measured"


@pytest.mark.parametrize("overrides", [[], ["plant.spring=contact", "plant.params.x_s=0.02"], ["plant.model=reduced"]])
def test_virtual_rig_load_cell_reads_the_plants_spring_force(overrides):
    # the rig's load cell is the plant's spring force (the plant kernel), the force the judge scores
    # (tracking_metrics.load_force), through the channel's calibration and a 12-bit converter
    from hydrocli.judge.tracking_metrics import load_force
    from hydrocli.rig.virtual import Rig

    cfg = _daq_cfg(LOAD_CELL, *overrides)
    rig = Rig(cfg, quiet=True)
    lsb = 200.0 * 10.0 / 4096
    for x1 in (0.0, 0.01, 0.03, 0.05):
        rig.x[0] = x1
        got = 200.0 * rig.load_cell_volts() + 10.0
        want = float(load_force({"position_true": np.array([x1])}, cfg)[0])
        assert abs(got - want) <= lsb / 2 + 1e-9, (x1, got, want)
    rig.x[0] = 0.01
    if "plant.spring=contact" in overrides:  # below the contact the spring carries nothing
        assert abs(200.0 * rig.load_cell_volts() + 10.0) <= lsb / 2
    assert np.isnan(Rig(_daq_cfg(*overrides), quiet=True).load_cell_volts())  # no load cell: no reading
