"""Sensor model (MODEL.md §2.5): calibration, 12-bit quantisation, seeded noise per channel.

A channel maps volts to SI with ``value = gain*V + offset``.  Measuring a true
value x:

    V   = (x - offset)/gain + n_k,        n_k ~ N(0, noise^2) [V], seeded
    V_q = lsb*clip(round(V/lsb), -2^(bits-1), 2^(bits-1) - 1),   lsb = 2*v_range/2^bits
    y   = gain*V_q + offset

The thesis rig used an RTI-815 (12 bits on +/-10 V: 4.88 mV, i.e. 37 um of
position and 7.4 kPa of pressure per count).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hydrocli.core.jit import njit

#: Measured channels, in the order of the measurement vector y.  ``velocity`` is
#: not a sensor: the sim backend fills it with the plant's true velocity (for
#: ``controller.velocity.estimator: true``); a rig backend fills NaN.
CHANNELS = ("position", "load_pressure", "valve_position", "velocity")
UNITS = {"position": "m", "load_pressure": "Pa", "valve_position": "m", "velocity": "m/s"}
N_MEASURED = 3


@dataclass(frozen=True)
class Channel:
    """One analog input: SI = gain [SI/V] * volts + offset [SI]."""

    gain: float
    offset: float = 0.0
    noise: float = 0.0  # V, standard deviation
    bits: int = 12
    v_range: float = 10.0  # V, bipolar

    @property
    def lsb(self) -> float:
        return 2.0 * self.v_range / 2 ** self.bits

    @property
    def span(self) -> tuple[float, float]:
        """(lowest, highest) SI value the channel can read before its converter clips."""
        a = self.gain * (-2 ** (self.bits - 1)) * self.lsb + self.offset
        b = self.gain * (2 ** (self.bits - 1) - 1) * self.lsb + self.offset
        return (min(a, b), max(a, b))


#: Thesis calibrations (MODEL.md §2.5, C code c1, c3; valve: K = stroke/10 V).
DEFAULT_CHANNELS = {
    "position": Channel(gain=0.0075),
    "load_pressure": Channel(gain=-1.5232e6),
    "valve_position": Channel(gain=1.27e-5),
}


def row(ch: Channel, enabled: bool) -> tuple[float, float, float, float, float]:
    """One channel's calibration row [gain, offset, lsb, code_min, code_max]; gain 0 = ideal."""
    half = 2 ** (ch.bits - 1)
    return (ch.gain if enabled else 0.0, ch.offset, ch.lsb, -half, half - 1)


def pack(channels: dict[str, Channel], enabled: bool) -> np.ndarray:
    """(3, 5) array of ``row`` per measured channel."""
    out = np.zeros((N_MEASURED, 5))
    for i, name in enumerate(CHANNELS[:N_MEASURED]):
        out[i] = row(channels[name], enabled)
    return out


class NoiseStream:
    """The sensor noise [V] of a run, drawn block by block: one independent stream per channel
    from ``numpy.random.default_rng([seed, channel index])``, so consecutive blocks of any size
    concatenate, bit for bit, to the table ``noise_table`` draws at once (the memory a run needs
    does not grow with its duration)."""

    def __init__(self, channels: dict[str, Channel], enabled: bool, seed: int):
        self.sd = [channels[name].noise if enabled else 0.0 for name in CHANNELS[:N_MEASURED]]
        self.rngs = [np.random.default_rng([seed, i]) if sd > 0 else None for i, sd in enumerate(self.sd)]
        self.next = 0  # first tick of the next block drawn

    def fill(self, out: np.ndarray, k0: int) -> None:
        """Write the noise of ticks k0 .. k0+len(out)-1 into out (shape (m, 3)); blocks go forward
        only (ticks skipped are drawn and dropped)."""
        if k0 < self.next:
            raise IndexError(f"noise for tick {k0} was drawn already (the stream is at tick {self.next})")
        m = out.shape[0]
        for i, (sd, rng) in enumerate(zip(self.sd, self.rngs)):
            if rng is None:
                out[:, i] = 0.0
                continue
            if k0 > self.next:
                rng.normal(0.0, sd, k0 - self.next)
            out[:, i] = rng.normal(0.0, sd, m)
        self.next = k0 + m


def noise_table(channels: dict[str, Channel], enabled: bool, n_ticks: int, seed: int) -> np.ndarray:
    """Pre-drawn Gaussian noise [V], shape (n_ticks, 3): the first n_ticks of ``NoiseStream``.

    The same seed gives the same noise, bit for bit, and channels do not share a stream.
    """
    out = np.zeros((n_ticks, N_MEASURED))
    NoiseStream(channels, enabled, seed).fill(out, 0)
    return out


@njit(cache=True)
def measure(x_true, cal, noise, i):
    """Measured SI value of channel i for true value x_true (see module docstring)."""
    gain = cal[i, 0]
    if gain == 0.0:
        return x_true
    offset = cal[i, 1]
    lsb = cal[i, 2]
    v = (x_true - offset) / gain + noise[i]
    code = np.floor(v / lsb + 0.5)
    if code < cal[i, 3]:
        code = cal[i, 3]
    elif code > cal[i, 4]:
        code = cal[i, 4]
    return gain * (code * lsb) + offset
