"""The nidaqmx driver against a stand-in of the nidaqmx API that records every call (no NI software
needed): channel creation with ranges, hardware-timed single point on a shared sample clock with
DAQmxWaitForNextSampleClock through ctypes, the software-timed fall-back, the hardware watchdog with
the safe output as expiration state, and the safe output on every way out."""

from __future__ import annotations

import collections
import sys
import types

import numpy as np
import pytest

from conftest import OPEN_LOOP_SINE, load
from hydrocli.backends.drivers import HARDWARE, SOFTWARE, DriverError
from hydrocli.run.engine import FAILED, INTERRUPTED, run_loop


class FakeDaqError(Exception):
    pass


class StandIn:
    """The parts of nidaqmx the driver uses; ``calls`` is every call in order."""

    def __init__(self, hwtsp=True, watchdog=True, read_fails_after=None, volts=(1.0, -0.5, 0.25)):
        self.calls: list[tuple] = []
        self.hwtsp, self.watchdog = hwtsp, watchdog
        self.read_fails_after = read_fails_after
        self.volts = list(volts)
        self.reads = 0
        self.modules = self._build()

    def _build(self):
        stand_in = self
        calls = self.calls

        class Chans:
            def __init__(self, task):
                self.task = task

            def add_ai_voltage_chan(self, physical, name_to_assign_to_channel="", terminal_config=None,
                                    min_val=-5.0, max_val=5.0):
                calls.append(("add_ai_voltage_chan", self.task.name, physical, min_val, max_val))

            def add_ao_voltage_chan(self, physical, name_to_assign_to_channel="", min_val=-10.0, max_val=10.0):
                calls.append(("add_ao_voltage_chan", self.task.name, physical, min_val, max_val))

        class Timing:
            def __init__(self, task):
                self.task = task

            def cfg_samp_clk_timing(self, rate, source="", active_edge=None, sample_mode=None, samps_per_chan=1000):
                calls.append(("cfg_samp_clk_timing", self.task.name, rate, source, sample_mode))
                if not stand_in.hwtsp:
                    raise FakeDaqError("-200077: requested value is not supported (HW_TIMED_SINGLE_POINT)")

        class Task:
            n = 0

            def __init__(self, new_task_name=""):
                Task.n += 1
                self.name = new_task_name
                self._handle = 1000 + Task.n
                self.ai_channels = Chans(self)
                self.ao_channels = Chans(self)
                self.timing = Timing(self)
                calls.append(("Task", new_task_name))

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self.close()

            def write(self, value):
                calls.append(("write", self.name, value))

            def read(self):
                stand_in.reads += 1
                if stand_in.read_fails_after is not None and stand_in.reads > stand_in.read_fails_after:
                    raise FakeDaqError("-201003: device cannot be accessed (removed)")
                return list(stand_in.volts)

            def start(self):
                calls.append(("start", self.name))

            def stop(self):
                calls.append(("stop", self.name))

            def close(self):
                calls.append(("close", self.name))

        class WatchdogTask:
            def __init__(self, device_name, task_name="", timeout=10):
                calls.append(("WatchdogTask", device_name, timeout))
                if not stand_in.watchdog:
                    raise FakeDaqError("-200452: the device does not support a watchdog timer")

            def cfg_watchdog_ao_expir_states(self, states):
                calls.append(("cfg_watchdog_ao_expir_states", [tuple(s) for s in states]))

            def start(self):
                calls.append(("watchdog.start",))

            def reset_timer(self):
                calls.append(("watchdog.reset_timer",))

            def stop(self):
                calls.append(("watchdog.stop",))

            def close(self):
                calls.append(("watchdog.close",))

        class WaitForNextSampleClock:
            argtypes = None

            def __call__(self, handle, timeout, is_late):
                calls.append(("DAQmxWaitForNextSampleClock", handle, timeout.value))
                is_late._obj.value = 0
                return 0

        nd = types.ModuleType("nidaqmx")
        nd.Task = Task
        constants = types.ModuleType("nidaqmx.constants")
        constants.AcquisitionType = types.SimpleNamespace(HW_TIMED_SINGLE_POINT="HW_TIMED_SINGLE_POINT")
        constants.WatchdogAOExpirState = types.SimpleNamespace(VOLTAGE="VOLTAGE")
        system = types.ModuleType("nidaqmx.system")
        system.WatchdogTask = WatchdogTask
        typs = types.ModuleType("nidaqmx.types")
        typs.AOExpirationState = collections.namedtuple(
            "AOExpirationState", ["physical_channel", "expiration_state", "output_type"])
        lib = types.ModuleType("nidaqmx._lib")
        lib.lib_importer = types.SimpleNamespace(
            windll=types.SimpleNamespace(DAQmxWaitForNextSampleClock=WaitForNextSampleClock()),
            task_handle=object)
        nd.constants, nd.system, nd.types, nd._lib = constants, system, typs, lib
        return {"nidaqmx": nd, "nidaqmx.constants": constants, "nidaqmx.system": system,
                "nidaqmx.types": typs, "nidaqmx._lib": lib}

    def names(self, *what):
        return [c for c in self.calls if c[0] in what]

    def last_ao_write(self):
        return [c for c in self.calls if c[0] == "write"][-1]


@pytest.fixture
def standin(monkeypatch):
    def make(**kw):
        s = StandIn(**kw)
        for name, mod in s.modules.items():
            monkeypatch.setitem(sys.modules, name, mod)
        return s

    return make


def _cfg(*overrides):
    return load(OPEN_LOOP_SINE, "backend.type=daq", "backend.driver=nidaqmx", "duration=0.02",
                "metrics.settle_time=0", "backend.channels.load_pressure.range=[-5, 5]", *overrides)


def _run(cfg):
    from hydrocli.run import runner

    ex = runner.build(cfg)
    res = run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit)
    return res, ex.backend


def test_hardware_timed_single_point_channels_clock_watchdog_and_safe_exit(standin):
    s = standin()
    res, b = _run(_cfg())
    assert res.status == "complete" and res.ticks_done == 20
    # channels with their ranges
    assert s.names("add_ai_voltage_chan") == [
        ("add_ai_voltage_chan", "hydroservo_ai", "Dev1/ai0", -10.0, 10.0),
        ("add_ai_voltage_chan", "hydroservo_ai", "Dev1/ai1", -5.0, 5.0),
        ("add_ai_voltage_chan", "hydroservo_ai", "Dev1/ai2", -10.0, 10.0)]
    assert s.names("add_ao_voltage_chan")[0] == ("add_ao_voltage_chan", "hydroservo_ao", "Dev1/ao0", -10.0, 10.0)
    # the valve starts at the safe output, written before any timing or start
    first_write = s.calls.index(("write", "hydroservo_ao", -0.05))
    assert first_write < s.calls.index(("start", "hydroservo_ao"))
    assert first_write < [i for i, c in enumerate(s.calls) if c[0] == "cfg_samp_clk_timing"][0]
    # one sample clock: AI at the loop rate, AO slaved to AI's clock, hardware-timed single point
    assert s.names("cfg_samp_clk_timing") == [
        ("cfg_samp_clk_timing", "hydroservo_ai", 1000.0, "", "HW_TIMED_SINGLE_POINT"),
        ("cfg_samp_clk_timing", "hydroservo_ao", 1000.0, "/Dev1/ai/SampleClock", "HW_TIMED_SINGLE_POINT")]
    assert b.run_attrs()["timing_mode"] == HARDWARE
    # DAQmxWaitForNextSampleClock on the AI task's handle, once per tick (+1 at close for the safe output)
    waits = s.names("DAQmxWaitForNextSampleClock")
    ai_handle = 1001
    assert len(waits) == 21 and all(w[1] == ai_handle for w in waits)
    # the watchdog: Dev1, backend.watchdog, safe output as the AO expiration state, fed on every write
    assert s.names("WatchdogTask") == [("WatchdogTask", "Dev1", 0.1)]
    assert s.names("cfg_watchdog_ao_expir_states") == [
        ("cfg_watchdog_ao_expir_states", [("Dev1/ao0", -0.05, "VOLTAGE")])]
    writes = [c for c in s.calls if c[0] == "write"]
    assert len(s.names("watchdog.reset_timer")) == len(writes) - 2  # all but the open and untimed close writes
    # the commands: the open-loop 1 V sine
    cmds = [c[2] for c in writes if c[1] == "hydroservo_ao"][1:21]
    assert np.allclose(cmds, np.sin(2 * np.pi * np.arange(20) * 1e-3))
    # the way out: safe on the timed task, one clock edge, stop, close, safe again untimed, watchdog last
    assert s.calls[-15:] == [
        ("write", "hydroservo_ao", -0.05), ("watchdog.reset_timer",),  # backend.stop: safe output first
        ("write", "hydroservo_ao", -0.05), ("watchdog.reset_timer",),  # driver.close: safe on the timed task,
        ("DAQmxWaitForNextSampleClock", ai_handle, 0.5),               # one clock edge to reach the pin
        ("stop", "hydroservo_ai"), ("stop", "hydroservo_ao"), ("close", "hydroservo_ai"), ("close", "hydroservo_ao"),
        ("Task", "hydroservo_safe"), ("add_ao_voltage_chan", "hydroservo_safe", "Dev1/ao0", -10.0, 10.0),
        ("write", "hydroservo_safe", -0.05), ("close", "hydroservo_safe"),  # again, untimed
        ("watchdog.stop",), ("watchdog.close",)]                            # the watchdog last
    assert b.run_attrs()["nidaqmx_watchdog"].startswith("armed: 0.1 s, expiration state -0.05 V on Dev1/ao0")
    # the measured channels: volts through the calibration
    assert np.allclose(res.signal("position"), 0.0075 * 1.0)
    assert np.allclose(res.signal("load_pressure"), -1.5232e6 * -0.5)


def test_a_load_cell_is_one_more_ai_channel_read_with_the_others(standin):
    s = standin(volts=(1.0, -0.5, 0.25, 2.5))
    res, b = _run(_cfg("backend.channels.load_force={physical: Dev1/ai3, range: [-5, 5], gain: 200.0, offset: -4.0}"))
    assert res.status == "complete" and res.ticks_done == 20
    assert s.names("add_ai_voltage_chan")[-1] == ("add_ai_voltage_chan", "hydroservo_ai", "Dev1/ai3", -5.0, 5.0)
    assert len(s.names("add_ai_voltage_chan")) == 4
    assert np.allclose(res.signal("load_force"), 200.0 * 2.5 - 4.0)
    assert np.allclose(res.signal("position"), 0.0075 * 1.0)


def test_a_device_without_hwtsp_or_watchdog_runs_software_timed(standin):
    s = standin(hwtsp=False, watchdog=False)
    res, b = _run(_cfg())
    assert res.status == "complete"
    a = b.run_attrs()
    assert a["timing_mode"] == SOFTWARE
    assert a["nidaqmx_watchdog"].startswith("unavailable on Dev1: -200452")
    assert not s.names("DAQmxWaitForNextSampleClock")
    # the refused timed tasks were closed and untimed ones made
    assert [c[1] for c in s.names("Task")][:4] == ["hydroservo_ai", "hydroservo_ao", "hydroservo_ai", "hydroservo_ao"]
    assert s.last_ao_write() == ("write", "hydroservo_safe", -0.05)


def test_hardware_mode_refused_is_one_line_and_leaves_the_output_safe(standin):
    s = standin(hwtsp=False)
    res, b = _run(_cfg("backend.timing.mode=hardware"))
    assert res.status == FAILED and res.ticks_done == 0
    assert res.reason.startswith("hardware-timed single point refused by Dev1: -200077")
    assert s.last_ao_write() == ("write", "hydroservo_safe", -0.05)


@pytest.mark.parametrize("way_out", ["device lost", "safety limit", "interrupt", "overrun"])
def test_safe_output_on_every_way_out(standin, way_out, interrupt_at):
    extra = []
    s = standin(read_fails_after=11 if way_out == "device lost" else None)
    if way_out == "safety limit":
        extra = ["backend.safety.position=[-0.001, 0.001]"]  # 1 V on the position channel reads 7.5 mm
    if way_out == "interrupt":
        interrupt_at(5)
    if way_out == "overrun":
        extra = ["backend.timing.mode=software", "backend.timing.overrun.policy=stop",
                 "backend.timing.overrun.threshold=0.02"]
        s.volts = [0.0, 0.0, 0.0]
        import time

        real_read = s.modules["nidaqmx"].Task.read

        def slow(self):  # a 50 ms read at tick 3 makes tick 4 late
            v = real_read(self)
            if s.reads == 5:
                time.sleep(0.05)
            return v

        s.modules["nidaqmx"].Task.read = slow
    res, b = _run(_cfg(*extra))
    expect = {"device lost": (FAILED, "device lost: analog read failed: -201003"),
              "safety limit": (FAILED, "safety: position 0.0075 m above its limit 0.001 m"),
              "interrupt": (INTERRUPTED, "interrupted by the user"),
              "overrun": (FAILED, "overrun: tick ")}[way_out]
    assert res.status == expect[0] and res.reason.startswith(expect[1]), res.reason
    assert s.last_ao_write() == ("write", "hydroservo_safe", -0.05)
    assert ("close", "hydroservo_ai") in s.calls and ("close", "hydroservo_ao") in s.calls


def test_missing_nidaqmx_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    from hydrocli.backends.drivers.nidaqmx import NidaqmxDriver

    drv = NidaqmxDriver(_cfg().backend)
    with pytest.raises(DriverError, match=r"pip install 'hydroservo\[daq\]'"):
        drv.open(1e-3, "auto")
    drv.close()  # nothing opened: still fine
