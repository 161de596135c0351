"""``nidaqmx`` driver: NI boards through the nidaqmx Python API (extra ``daq``).

Two tasks: analog in (position, load pressure, valve position, and the load cell where
``backend.channels.load_force`` is set: ``add_ai_voltage_chan`` with each channel's range, in
that order, read together each tick) and analog out (the valve command, ``add_ao_voltage_chan``).

Timing (``backend.timing.mode``):

* hardware-timed single point (``hardware``, or ``auto`` where the device accepts it): both
  tasks on one sample clock at the loop rate (AI's ``/DevN/ai/SampleClock`` drives AO),
  ``AcquisitionType.HW_TIMED_SINGLE_POINT``.  The loop waits for each clock edge with
  ``DAQmxWaitForNextSampleClock``, which the Python API does not expose (it is listed under
  "Real-time" in its generator's ignored functions): it is called through ctypes on the
  DAQmx C library that nidaqmx itself loads (``nidaqmx._lib.lib_importer.windll``) with
  the task's handle (``Task._handle``).  USB boards refuse HWTSP; PCIe/PXIe accept it.
* software-timed on demand (``software``, or ``auto`` where HWTSP is refused): untimed
  reads and writes, paced by the backend (hydrocli.backends.pacing).

The NI hardware watchdog (``nidaqmx.system.WatchdogTask``), where the device has one, is
armed with the safe output as the command channel's expiration state and a timeout of
``backend.watchdog``; every write resets its timer.  Every way out writes the safe output:
``open`` writes it first; ``close`` writes it on the timed task, lets one clock edge pass so
it reaches the pin, closes the tasks and writes it again on an untimed task.

Nothing here was run on NI hardware: it is tested against a stand-in of the nidaqmx API
that records every call (tests/test_rig_nidaqmx.py).
"""

from __future__ import annotations

import ctypes

import numpy as np

from hydrocli.backends.drivers.base import HARDWARE, SOFTWARE, DriverBase, DriverError


def _device(physical: str) -> str:
    """'Dev1/ai0' -> 'Dev1' (also '/Dev1/ai0')."""
    return physical.strip("/").split("/")[0]


class NidaqmxDriver(DriverBase):
    name = "nidaqmx"

    def __init__(self, bcfg):
        self.b = bcfg
        self.nd = None
        self.ai = None
        self.ao = None
        self.wd = None
        self.hardware = False
        self.watchdog_state = "off (backend.watchdog: null)" if bcfg.watchdog is None else "not armed"
        self._wait = None
        self._timeout = 1.0
        self._buf = np.zeros(len(bcfg.channels.measured()))
        self.device = _device(bcfg.channels.position.physical)

    # -- set-up
    def _api(self):
        try:
            import nidaqmx
            import nidaqmx.constants  # noqa: F401
            import nidaqmx.system  # noqa: F401
            import nidaqmx.types  # noqa: F401
        except ImportError:
            raise DriverError("driver nidaqmx needs the nidaqmx package and NI-DAQmx: "
                              "pip install 'hydroservo[daq]'") from None
        return nidaqmx

    def _tasks(self, nd, T: float, hardware: bool):
        ch = self.b.channels
        ai = nd.Task("hydroservo_ai")
        ao = nd.Task("hydroservo_ao")
        self.ai, self.ao = ai, ao
        for _, c in ch.measured():
            ai.ai_channels.add_ai_voltage_chan(c.physical, min_val=c.range[0], max_val=c.range[1])
        ao.ao_channels.add_ao_voltage_chan(ch.command.physical, min_val=ch.command.range[0],
                                           max_val=ch.command.range[1])
        ao.write(self.b.safe_output)  # untimed, before anything else: the valve starts safe
        if hardware:
            hwtsp = nd.constants.AcquisitionType.HW_TIMED_SINGLE_POINT
            ai.timing.cfg_samp_clk_timing(1.0 / T, sample_mode=hwtsp)
            ao.timing.cfg_samp_clk_timing(1.0 / T, source=f"/{self.device}/ai/SampleClock", sample_mode=hwtsp)

    def _close_tasks(self) -> None:
        for t in (self.ai, self.ao):
            if t is not None:
                try:
                    t.close()
                except Exception:  # noqa: BLE001
                    pass
        self.ai = self.ao = None

    def _wait_function(self):
        """DAQmxWaitForNextSampleClock(TaskHandle, float64 timeout, bool32 *isLate) through ctypes."""
        from nidaqmx._lib import lib_importer

        f = lib_importer.windll.DAQmxWaitForNextSampleClock
        f.argtypes = [lib_importer.task_handle, ctypes.c_double, ctypes.POINTER(ctypes.c_uint32)]
        handle = self.ai._handle
        late = ctypes.c_uint32(0)
        timeout = ctypes.c_double(self._timeout)

        def wait() -> bool:
            err = f(handle, timeout, ctypes.byref(late))
            if err < 0:
                raise DriverError(f"DAQmxWaitForNextSampleClock failed (DAQmx error {err})")
            return bool(late.value)

        return wait

    def _arm_watchdog(self, nd) -> None:
        if self.b.watchdog is None:
            return
        try:
            wd = nd.system.WatchdogTask(self.device, timeout=self.b.watchdog)
            wd.cfg_watchdog_ao_expir_states([nd.types.AOExpirationState(
                physical_channel=self.b.channels.command.physical, expiration_state=self.b.safe_output,
                output_type=nd.constants.WatchdogAOExpirState.VOLTAGE)])
            wd.start()
        except Exception as exc:  # noqa: BLE001 - a device without a watchdog timer
            self.watchdog_state = f"unavailable on {self.device}: {exc}"
            return
        self.wd = wd
        self.watchdog_state = (f"armed: {self.b.watchdog:g} s, expiration state {self.b.safe_output:g} V on "
                               f"{self.b.channels.command.physical}")

    def open(self, T: float, mode: str) -> str:
        nd = self._api()
        self.nd = nd
        self._timeout = max(10 * T, self.b.io_timeout)
        try:
            self.hardware = False
            if mode in ("auto", "hardware"):
                try:
                    self._tasks(nd, T, hardware=True)
                    self._wait = self._wait_function()
                    self.hardware = True
                except Exception as exc:  # noqa: BLE001 - the device refuses HWTSP (e.g. USB)
                    self._close_tasks()
                    if mode == "hardware":
                        raise DriverError(f"hardware-timed single point refused by {self.device}: {exc} "
                                          "(backend.timing.mode: auto or software runs it software-timed)")
            if not self.hardware:
                self._tasks(nd, T, hardware=False)
            self._arm_watchdog(nd)
            self.ao.start()
            self.ai.start()
        except DriverError:
            self.close()
            raise
        except Exception as exc:  # noqa: BLE001
            self.close()
            raise DriverError(f"cannot open {self.device}: {exc}") from None
        return HARDWARE if self.hardware else SOFTWARE

    # -- per tick
    def read(self) -> np.ndarray:
        try:
            v = self.ai.read()
        except Exception as exc:  # noqa: BLE001
            raise DriverError(f"device lost: analog read failed: {exc}") from None
        self._buf[:] = v
        return self._buf

    def write(self, volts: float) -> None:
        try:
            self.ao.write(float(volts))
            if self.wd is not None:
                self.wd.reset_timer()
        except Exception as exc:  # noqa: BLE001
            raise DriverError(f"device lost: analog write failed: {exc}") from None

    def wait_for_next_sample_clock(self) -> bool:
        return self._wait()

    def close(self) -> None:
        """Safe output on the timed task, one clock edge for it to reach the pin, tasks closed, safe
        output again on an untimed task, watchdog closed last.  Idempotent, never raises."""
        nd = self.nd
        if self.ao is not None:
            self.safe(self.b.safe_output)
            if self.hardware and self._wait is not None:
                try:
                    self._wait()
                except Exception:  # noqa: BLE001
                    pass
            for t in (self.ai, self.ao):
                try:
                    t.stop()
                except Exception:  # noqa: BLE001
                    pass
        self._close_tasks()
        if nd is not None:
            try:
                with nd.Task("hydroservo_safe") as t:
                    t.ao_channels.add_ao_voltage_chan(self.b.channels.command.physical,
                                                      min_val=self.b.channels.command.range[0],
                                                      max_val=self.b.channels.command.range[1])
                    t.write(self.b.safe_output)
            except Exception:  # noqa: BLE001
                pass
        if self.wd is not None:
            try:
                self.wd.stop()
                self.wd.close()
            except Exception:  # noqa: BLE001
                pass
            self.wd = None
        self._wait = None
        self.nd = None

    def info(self) -> dict:
        return {"daq_device": self.device, "nidaqmx_watchdog": self.watchdog_state}
