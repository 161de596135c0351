"""What every driver is and shares: the ``Driver`` protocol (hydrocli.backends.drivers), its
error and the timing modes it reports."""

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
