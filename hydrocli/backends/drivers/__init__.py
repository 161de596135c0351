"""Drivers: the board under the ``daq`` backend (config ``backend.driver``).

A driver moves volts, nothing else; the daq backend owns calibration, pacing and safety.

    open(T, mode)      -> str   open the device for a loop of period T [s]; ``mode`` is
                                 backend.timing.mode (auto | hardware | software); returns the
                                 timing mode achieved: HARDWARE or SOFTWARE
    read()             -> (3,) volts of position, load_pressure, valve_position (AI)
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

from typing import Protocol

import numpy as np

HARDWARE = "hardware-timed single point"
SOFTWARE = "software-timed on demand"


class DriverError(RuntimeError):
    """The device failed: one line for the run's reason."""


class Driver(Protocol):
    name: str

    def open(self, T: float, mode: str) -> str: ...

    def read(self) -> np.ndarray: ...

    def write(self, volts: float) -> None: ...

    def wait_for_next_sample_clock(self) -> bool: ...

    def safe(self, volts: float) -> None: ...

    def close(self) -> None: ...

    def info(self) -> dict: ...


class DriverBase:
    """What every driver shares: ``safe`` is a best-effort ``write``."""

    def safe(self, volts: float) -> None:
        try:
            self.write(volts)
        except DriverError:
            pass


def make_driver(cfg):
    """The driver named by ``cfg.backend.driver`` for an experiment config (not opened yet)."""
    b = cfg.backend
    if b.driver == "virtual":
        from hydrocli.backends.drivers.virtual import VirtualDriver

        return VirtualDriver(cfg)
    from hydrocli.backends.drivers.nidaqmx import NidaqmxDriver

    return NidaqmxDriver(b)
