"""The ``backend`` section of a rig run (``backend.type: daq``), validated in full.

    backend:
      type: daq
      driver: virtual            # virtual (a simulated rig process) | nidaqmx (NI boards, extra `daq`)
      address: null              # virtual: unix:PATH of a `hydroservo rig serve`; null: a private rig
      channels:                  # MODEL.md §2.5: SI = gain * volts + offset
        position:       {physical: Dev1/ai0, range: [-10, 10], gain: 0.0075, offset: 0.0}
        load_pressure:  {physical: Dev1/ai1, range: [-10, 10], gain: -1.5232e6, offset: 0.0}
        valve_position: {physical: Dev1/ai2, range: [-10, 10], gain: 1.27e-5, offset: 0.0}
        command:        {physical: Dev1/ao0, range: [-10, 10]}
        load_force:     {physical: Dev1/ai3, range: [-10, 10], gain: 200.0, offset: 0.0}   # optional:
                                 # a load cell between the rod and the spring [N/V, N]; absent by default
      safety:                    # a measured value or command outside [lo, hi] stops the run at that tick
        position: [-0.07, 0.07]  # m
        load_pressure: null      # Pa (null: not checked)
        command: null            # V
      safe_output: -0.05         # V, written on every way out (MODEL.md §2.5)
      watchdog: 0.1              # s without a command -> the device writes safe_output by itself
      io_timeout: 0.5            # s a read or write may take before the device counts as lost
      timing:
        mode: auto               # auto | hardware (hardware-timed single point) | software
        spin: 2.0e-4             # s: sleep until this long before a deadline, then spin
        overrun: {threshold: null, policy: warn}   # a tick later than threshold [s] (null: one period)
        realtime: {sched_fifo: false, priority: 50, lock_memory: false, cpu: null, gc_off: true}
      virtual:                   # driver virtual only: fault injection (times from the first command)
        faults: {latency: 0.0, stall: null, stuck: null, disappear_at: null}
"""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import Field, field_validator, model_validator

from hydrocli.core.schema import Strict, fill_defaults, nonzero_gain
from hydrocli.model.sensors import DEFAULT_CHANNELS

#: the measured channels, in the order of the measurement vector y (hydrocli.model.signals.MEASURED)
AI_CHANNELS = ("position", "load_pressure", "valve_position")
#: SI unit of each measured channel
AI_UNITS = {"position": "m", "load_pressure": "Pa", "valve_position": "m", "load_force": "N"}
#: the optional load-cell input (F_load = F_spring(x1), MODEL.md §5), read after the three when configured
LOAD_CELL = "load_force"
_DEFAULT_PHYSICAL = {"position": "Dev1/ai0", "load_pressure": "Dev1/ai1", "valve_position": "Dev1/ai2",
                     "command": "Dev1/ao0"}
#: MODEL.md §2.5: the safe-stop output of the thesis rig [V]
SAFE_OUTPUT = -0.05


def _check_range(v, what: str = "range"):
    if v is not None and not v[0] < v[1]:
        raise ValueError(f"expected [low, high] with low < high, got [{v[0]:g}, {v[1]:g}]")
    return v


class AnalogInput(Strict):
    """One analog input: SI = gain [SI/V] * volts + offset [SI] (MODEL.md §2.5)."""

    physical: str = Field(min_length=1, description="physical channel, e.g. Dev1/ai0 (virtual: any name)")
    range: tuple[float, float] = Field((-10.0, 10.0), description="input range [V] the converter is set to")
    gain: float = Field(description="SI per volt")
    offset: float = Field(0.0, description="SI value at 0 V")

    _range = field_validator("range")(classmethod(lambda cls, v: _check_range(v)))

    _nonzero = field_validator("gain")(classmethod(lambda cls, v: nonzero_gain(v)))

    def to_si(self, volts: float) -> float:
        return self.gain * volts + self.offset

    @property
    def span(self) -> tuple[float, float]:
        """(lowest, highest) SI value the channel can read."""
        a, b = self.to_si(self.range[0]), self.to_si(self.range[1])
        return (min(a, b), max(a, b))


class AnalogOutput(Strict):
    physical: str = Field("Dev1/ao0", min_length=1, description="physical channel of the valve command")
    range: tuple[float, float] = Field((-10.0, 10.0), description="output range [V]")

    _range = field_validator("range")(classmethod(lambda cls, v: _check_range(v)))


def _ai(name: str):
    return Field(default_factory=lambda: AnalogInput(physical=_DEFAULT_PHYSICAL[name],
                                                     gain=DEFAULT_CHANNELS[name].gain))


class Channels(Strict):
    @model_validator(mode="before")
    @classmethod
    def _defaults(cls, v):
        return fill_defaults(v, {name: {"physical": _DEFAULT_PHYSICAL[name], "gain": DEFAULT_CHANNELS[name].gain}
                                 for name in AI_CHANNELS})

    position: AnalogInput = _ai("position")
    load_pressure: AnalogInput = _ai("load_pressure")
    valve_position: AnalogInput = _ai("valve_position")
    command: AnalogOutput = Field(default_factory=AnalogOutput)
    load_force: Optional[AnalogInput] = Field(
        None, description="optional load cell between the rod and the spring: gain [N/V], offset [N]; "
        "logged as the measured signal load_force (null: no load cell)")

    def inputs(self) -> tuple[AnalogInput, AnalogInput, AnalogInput]:
        """The three measured channels of the measurement vector y."""
        return (self.position, self.load_pressure, self.valve_position)

    def measured(self) -> tuple[tuple[str, AnalogInput], ...]:
        """(name, channel) of every analog input read per tick, in the order a driver reads them:
        the three of ``inputs``, then the load cell when configured."""
        out = tuple(zip(AI_CHANNELS, self.inputs()))
        return out + (((LOAD_CELL, self.load_force),) if self.load_force is not None else ())


Limits = Optional[tuple[float, float]]


class Safety(Strict):
    """Limits [lo, hi] that stop the run (safe output first) at the tick they are crossed."""

    position: Limits = Field(None, description="measured x1 [m]")
    load_pressure: Limits = Field(None, description="measured PL [Pa]")
    command: Limits = Field(None, description="controller command u_k [V]")

    _ranges = field_validator("position", "load_pressure", "command")(
        classmethod(lambda cls, v: _check_range(v)))


class Overrun(Strict):
    threshold: Optional[float] = Field(None, gt=0, description="a tick starting later than this [s] is an "
                                       "overrun (null: one period)")
    policy: Literal["warn", "stop"] = Field("warn", description="warn: count and report; stop: end the run "
                                            "(failed) at the first overrun")


class Realtime(Strict):
    """Best effort; what was achieved is recorded in the run (root attributes rt_*)."""

    sched_fifo: bool = Field(False, description="SCHED_FIFO for the loop's thread (needs CAP_SYS_NICE)")
    priority: int = Field(50, ge=1, le=99)
    lock_memory: bool = Field(False, description="mlockall(MCL_CURRENT | MCL_FUTURE)")
    cpu: Optional[int] = Field(None, ge=0, description="pin the loop to this CPU")
    gc_off: bool = Field(True, description="gc.freeze() and gc.disable() while the loop runs")


class Timing(Strict):
    mode: Literal["auto", "hardware", "software"] = Field(
        "auto", description="hardware: hardware-timed single point on a shared sample clock; software: "
        "on-demand I/O paced by the host clock; auto: hardware where the driver and device can")
    spin: float = Field(2.0e-4, ge=0, description="sleep until this long before each deadline, then spin [s]")
    overrun: Overrun = Field(default_factory=Overrun)
    realtime: Realtime = Field(default_factory=Realtime)


class Stall(Strict):
    at: float = Field(ge=0, description="s after the first command")
    duration: float = Field(gt=0, description="s the rig holds back its answer, once")


class Stuck(Strict):
    channel: Literal[AI_CHANNELS]  # type: ignore[valid-type]
    at: float = Field(ge=0, description="s after the first command")
    rail: Literal["high", "low"] = "high"


class Faults(Strict):
    latency: float = Field(0.0, ge=0, description="added to every answer [s]")
    stall: Optional[Stall] = None
    stuck: Optional[Stuck] = None
    disappear_at: Optional[float] = Field(None, ge=0, description="the rig process vanishes at this time [s]")


class Virtual(Strict):
    faults: Faults = Field(default_factory=Faults)


class DaqBackendConfig(Strict):
    type: Literal["daq"]
    driver: Literal["virtual", "nidaqmx"] = "virtual"
    address: Optional[str] = Field(None, description="virtual: unix:PATH printed by `hydroservo rig serve`; "
                                   "null: the backend starts a private rig")
    channels: Channels = Field(default_factory=Channels)
    safety: Safety = Field(default_factory=Safety)
    safe_output: float = Field(SAFE_OUTPUT, description="V, written on every way out (MODEL.md §2.5)")
    watchdog: Optional[float] = Field(0.1, gt=0, description="s without a command before the device writes "
                                      "safe_output by itself (null: no watchdog)")
    io_timeout: float = Field(0.5, gt=0, description="s a read or write may take before the device is lost")
    timing: Timing = Field(default_factory=Timing)
    virtual: Virtual = Field(default_factory=Virtual)

    @field_validator("address")
    @classmethod
    def _unix(cls, v):
        if v is not None and not (v.startswith("unix:") and len(v) > 5):
            raise ValueError(f"got {v!r}; expected unix:PATH as printed by `hydroservo rig serve` "
                             "(only local Unix sockets)")
        return v

    @model_validator(mode="after")
    def _driver_options(self):
        lo, hi = self.channels.command.range
        if not lo <= self.safe_output <= hi:
            raise _Keyed(("backend", "safe_output"), f"{self.safe_output:g} V is outside the command "
                         f"channel's range [{lo:g}, {hi:g}] V")
        if self.driver == "nidaqmx":
            if self.address is not None:
                raise _Keyed(("backend", "address"), "is for driver virtual; nidaqmx names its devices in "
                             "channels.*.physical (e.g. Dev1/ai0)")
            if self.virtual != Virtual():
                raise _Keyed(("backend", "virtual"), "fault injection is for driver virtual only")
        if self.driver == "virtual" and self.timing.mode == "hardware":
            raise _Keyed(("backend", "timing", "mode"), "the virtual rig has no sample clock: it is "
                         "software-timed (allowed with driver virtual: auto, software)")
        return self


class _Keyed(ValueError):
    """A check that knows its key path (read by hydrocli.config like its own _KeyedError)."""

    def __init__(self, loc: tuple, msg: str):
        super().__init__(msg)
        self.loc = loc
        self.msg = msg
