"""Drivers: the board under the ``daq`` backend (config ``backend.driver``).

A driver moves volts, nothing else; the daq backend owns calibration, pacing and safety.

    open(T, mode)      -> str   open the device for a loop of period T [s]; ``mode`` is
                                 backend.timing.mode (auto | hardware | software); returns the
                                 timing mode achieved: HARDWARE or SOFTWARE
    read()             -> (n,) volts of position, load_pressure, valve_position (AI), then
                                 the load cell's where backend.channels.load_force is set
                                 (n = 3 or 4: ``backend.channels.measured()``)
    write(volts)                 the valve command (AO)
    wait_for_next_sample_clock() -> bool   hardware mode only: block until the next sample
                                 clock tick; True if the loop was already late for it
    safe(volts)                  write the safe output; never raises (best effort)
    close()                      release the device; idempotent, never raises
    info()             -> dict   root attributes for the run (device, watchdog, ...)

Any call may raise ``DriverError`` (the device is gone, a timeout): the backend turns it
into a BackendFault that ends the run as failed.
"""

from __future__ import annotations

from hydrocli.backends.drivers.base import HARDWARE, SOFTWARE, Driver, DriverBase, DriverError
from hydrocli.backends.drivers.nidaqmx import NidaqmxDriver  # (imports the nidaqmx package only when opened)
from hydrocli.backends.drivers.virtual import VirtualDriver


def make_driver(cfg):
    """The driver named by ``cfg.backend.driver`` for an experiment config (not opened yet)."""
    b = cfg.backend
    if b.driver == "virtual":
        return VirtualDriver(cfg)
    return NidaqmxDriver(b)


__all__ = ["HARDWARE", "SOFTWARE", "Driver", "DriverBase", "DriverError", "NidaqmxDriver", "VirtualDriver", "make_driver"]
