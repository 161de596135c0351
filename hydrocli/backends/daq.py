"""``daq`` backend: the loop on a rig, in wall-clock time (config ``backend.type: daq``).

Per tick k (deadline d_k = t0 + k*T; tick 0 is the start-up tick, whose lateness is 0 by
definition, since the controller's first call may compile: t0 + T is T after it ends):

    sample(k)  lateness_k = now - d_k; read the three analog inputs [V] from the driver (and
               the load cell, ``backend.channels.load_force``, where configured) and
               convert them to SI with each channel's calibration SI = gain*V + offset
               (MODEL.md §2.5); check the position and pressure limits; log row k
    apply(u)   check the command limit; write u [V]; compute_k = now - start of sample(k)
               (controller + I/O)
    advance()  wait for d_{k+1}: the driver's sample clock (hardware-timed single point)
               or sleep-then-spin on the host clock (software-timed; hydrocli.backends.pacing)
    stop()     write the safe output (backend.safe_output, -0.05 V) first, then release the
               device and undo the real-time set-up; idempotent, never raises

A limit crossed, the device lost, or an overrun under ``timing.overrun.policy: stop``
raises ``BackendFault`` naming what and t_k; the engine then calls ``stop``.  The log
follows the signal contract: ``position``, ``load_pressure``, ``valve_position`` as
measured, ``load_force`` [N] as measured where the config has a load cell (the force
F_load = F_spring(x1) the metrics score, hydrocli.judge.tracking_metrics.load_force), plus
``tick_lateness`` and ``tick_compute`` [s].  ``run_attrs`` gives the
run's root attributes: the timing mode that ran, the real-time set-up achieved, the
overrun count, how the safe output was written, and the plant a virtual rig reported in its
handshake (``rig_plant``, ``rig_plant_sha256``; a one-line warning when it is not the config's,
once per process: a commissioning's runs on one rig say it once).
"""

from __future__ import annotations

import sys

import numpy as np

from hydrocli.backends import BackendFault, registry
from hydrocli.backends.drivers import HARDWARE, DriverError, make_driver
from hydrocli.backends.pacing import Pacer, clock, realtime
from hydrocli.model.layout import layout

SIGNALS = (
    ("position", "m", "x1 as measured: gain*V + offset of the position channel (MODEL.md §2.5)"),
    ("load_pressure", "Pa", "PL as measured: gain*V + offset of the pressure channel"),
    ("valve_position", "m", "xv as measured: gain*V + offset of the valve channel"),
    ("tick_lateness", "s", "start of tick k minus its deadline t0 + k*T (wall clock)"),
    ("tick_compute", "s", "wall time from the start of tick k to the command written (I/O + controller)"),
)
ROW = layout("DaqRow", (s[0] for s in SIGNALS))
#: the signals and row of a config with a load cell (backend.channels.load_force)
LOAD_FORCE = ("load_force", "N", "F_load as measured: gain*V + offset of the load-cell channel")
SIGNALS_LOAD_CELL = SIGNALS[:3] + (LOAD_FORCE,) + SIGNALS[3:]
ROW_LOAD_CELL = layout("DaqRowLoadCell", (s[0] for s in SIGNALS_LOAD_CELL))
_LIMITED = (("position", "m", 0), ("load_pressure", "Pa", 1))


#: the rig's plant warnings said so far in this process (``begin``)
_SAID: set[str] = set()


class DaqBackend:
    signals = SIGNALS
    kind = "daq"

    def __init__(self, bcfg, T: float, driver):
        self.b = bcfg
        self.T = float(T)
        self.driver = driver
        ch = bcfg.channels.inputs()
        self.gain = [c.gain for c in ch]
        self.offset = [c.offset for c in ch]
        lc = bcfg.channels.load_force
        #: the load cell's calibration (gain N/V, offset N), or None: no load cell
        self.load_cell = (lc.gain, lc.offset) if lc is not None else None
        if lc is not None:
            self.signals = SIGNALS_LOAD_CELL
        self.row = ROW_LOAD_CELL if lc is not None else ROW
        lim = bcfg.safety
        self.limits = [(name, unit, i, getattr(lim, name)) for name, unit, i in _LIMITED
                       if getattr(lim, name) is not None]
        self.u_limits = lim.command
        thr = bcfg.timing.overrun.threshold
        self.threshold = float(thr) if thr is not None else self.T
        self.stop_on_overrun = bcfg.timing.overrun.policy == "stop"
        self.pacer = Pacer(self.T, bcfg.timing.spin)
        self.y = np.full(4, np.nan)  # [x1, PL, xv, v_true]: no true velocity on a rig
        self.log = np.full((1, len(self.signals)), np.nan)
        self.mode = ""
        self.hardware = False
        self.overruns = 0
        self.hw_late = 0
        self.k = 0
        self.t_start = 0.0
        self.opened = False
        self.open_error: str | None = None
        self.stopped = False
        self.safe_written = "not yet"
        self.rt: dict[str, str] = {}
        self._undo_rt = None

    # -- protocol
    def begin(self, n_ticks: int) -> np.ndarray:
        """Allocate the log, open the device, apply the real-time set-up.  A device that cannot
        be opened is reported by the first ``sample`` (BackendFault at t = 0)."""
        self.log = np.full((n_ticks, len(self.signals)), np.nan)
        try:
            self.mode = self.driver.open(self.T, self.b.timing.mode)
            self.hardware = self.mode == HARDWARE
            self.opened = True
        except DriverError as exc:
            self.open_error = str(exc)
            return self.log
        warning = getattr(self.driver, "plant_warning", None)
        if warning and warning not in _SAID:  # legitimate on a real rig (the model is an estimate): said, not refused
            _SAID.add(warning)  # (once per process: a commissioning's many runs on one rig say it once)
            print(f"warning: {warning}", file=sys.stderr)
        self.rt, self._undo_rt = realtime(self.b.timing.realtime)
        return self.log

    def sample(self, k: int) -> np.ndarray:
        now = clock()
        if self.open_error is not None:
            raise BackendFault(self.open_error)
        # tick 0 is the start-up tick (the controller's first call may compile): its lateness is 0
        # and the clock starts when it ends, so tick 1 is due T after the first command is written
        late = now - self.pacer.t0 - k * self.T if k else 0.0
        self.t_start, self.k = now, k
        try:
            v = self.driver.read()
        except DriverError as exc:
            raise BackendFault(f"{exc} at t = {k * self.T:.4f} s") from None
        y, g, o = self.y, self.gain, self.offset
        y[0] = g[0] * v[0] + o[0]
        y[1] = g[1] * v[1] + o[1]
        y[2] = g[2] * v[2] + o[2]
        row, R = self.log[k % self.log.shape[0]], self.row
        row[R.position] = y[0]
        row[R.load_pressure] = y[1]
        row[R.valve_position] = y[2]
        row[R.tick_lateness] = late
        if self.load_cell is not None:
            row[R.load_force] = self.load_cell[0] * v[3] + self.load_cell[1]
        for name, unit, i, (lo, hi) in self.limits:
            if not lo <= y[i] <= hi:
                side = f"below its limit {lo:g}" if y[i] < lo else f"above its limit {hi:g}"
                raise BackendFault(f"safety: {name} {y[i]:.6g} {unit} {side} {unit} (backend.safety.{name}) "
                                   f"at t = {k * self.T:.4f} s")
        if late > self.threshold:
            self.overruns += 1
            if self.stop_on_overrun:
                raise BackendFault(f"overrun: tick {k} started {late * 1e3:.1f} ms late (threshold "
                                   f"{self.threshold * 1e3:g} ms, backend.timing.overrun.policy: stop) "
                                   f"at t = {k * self.T:.4f} s")
        return y

    def apply(self, u: float) -> None:
        k = self.k
        if self.u_limits is not None and not self.u_limits[0] <= u <= self.u_limits[1]:
            lo, hi = self.u_limits
            side = f"below its limit {lo:g}" if u < lo else f"above its limit {hi:g}"
            raise BackendFault(f"safety: command {u:.6g} V {side} V (backend.safety.command) "
                               f"at t = {k * self.T:.4f} s")
        try:
            self.driver.write(u)
        except DriverError as exc:
            raise BackendFault(f"{exc} at t = {k * self.T:.4f} s") from None
        self.log[k % self.log.shape[0], self.row.tick_compute] = clock() - self.t_start

    def advance(self) -> str | None:
        if self.hardware:
            try:
                if self.driver.wait_for_next_sample_clock():
                    self.hw_late += 1
            except DriverError as exc:
                raise BackendFault(f"{exc} at t = {(self.k + 1) * self.T:.4f} s") from None
            if self.k == 0:  # the board's clock edge of tick 1 is d_1
                self.pacer.t0 = clock() - self.T
        else:
            if self.k == 0:  # d_1 = (end of tick 0) + T
                self.pacer.start()
            self.pacer.wait(self.k + 1)
        return None

    def stop(self) -> None:
        """Safe output first, then close; every way out calls this (idempotent, never raises)."""
        if self.stopped:
            return
        self.stopped = True
        if self.opened:
            try:
                self.driver.write(self.b.safe_output)
                self.safe_written = f"written ({self.b.safe_output:g} V) at stop"
            except Exception as exc:  # noqa: BLE001 - a dead device must not hide the run's own reason
                self.safe_written = (f"not written ({exc}); the device's watchdog holds its safe output"
                                     if self.b.watchdog is not None else f"not written ({exc})")
        else:
            self.safe_written = "device never opened"
        try:
            self.driver.close()
        except Exception:  # noqa: BLE001
            pass
        if self._undo_rt is not None:
            self._undo_rt()
            self._undo_rt = None
        if self.overruns and not self.stop_on_overrun:
            print(f"warning: {self.overruns} tick(s) started more than {self.threshold * 1e3:g} ms late "
                  "(backend.timing.overrun.policy: warn)", file=sys.stderr)

    # -- for the run file
    def run_attrs(self) -> dict:
        out = {
            "daq_driver": self.b.driver,
            "timing_mode": self.mode or "none (device not opened)",
            "overrun_threshold_s": self.threshold,
            "overrun_policy": self.b.timing.overrun.policy,
            "overruns": self.overruns,
            **({"sample_clock_late_ticks": self.hw_late} if self.hardware else {}),
            "safe_output": self.safe_written,
        }
        out.update(self.rt or {"rt_sched_fifo": "not applied", "rt_lock_memory": "not applied",
                               "rt_cpu_affinity": "not applied", "rt_gc_off": "not applied"})
        try:
            out.update(self.driver.info())
        except Exception:  # noqa: BLE001
            pass
        return out


def from_config(cfg, P) -> DaqBackend:
    """The daq backend of an experiment config: its ``backend`` section's driver, not opened
    yet (``begin`` opens it).  The plant parameters P are the model's, not the rig's: unused."""
    return DaqBackend(cfg.backend, cfg.T, make_driver(cfg))


#: a rig's rows cannot be made again: its run file exists (status ``running``) from the start and
#: is fsynced at every hand-over, once a log block or a second; a writer thread keeps h5py off the
#: real-time loop thread (ECOSYSTEM.md)
TRAITS = registry.Traits(kind=registry.HARDWARE, durable=True, lazy=False, block=4096, sink=registry.SINK_THREAD)
registry.register("daq", from_config, TRAITS)
