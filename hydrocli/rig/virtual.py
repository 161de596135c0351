"""The virtual rig: a simulated rig in its own process, spoken to as to a board.

The rig process (``Rig``, started by ``hydroservo rig serve`` or privately by the virtual
driver, hydrocli.backends.drivers.virtual, as ``python -m hydrocli.rig.virtual``) integrates
the detailed (or reduced) plant of hydrocli.model.plants in wall-clock time with the RK4
integrator (hydrocli.model.plants.integrator, step h = T/substeps of the config), from the
plant's initial state (hydrocli.model.plants.initial), holding the last command written, and
answers reads through the sensor model of MODEL.md §2.5 (hydrocli.model.sensors.measure:
calibration from ``backend.channels``, bits and noise from ``sensors``, noise only with
``sensors.enabled``), returned as volts.  With a load cell (``backend.channels.load_force``)
a read also returns its volts: the plant's spring force F_spring(x1) (the plant kernel
``outputs``: k*(x1 - x_s), k*max(x1 - x_s, 0) with ``spring: contact``, k*x1 in the reduced
model) through the channel's gain and offset, quantised to 12 bits over the channel's range and
noiseless (``LOAD_CELL_SENSOR``: the sensors section has no load-cell entry).  It listens on a local Unix socket only, one client
at a time, and speaks the driver's wire format (hydrocli.backends.drivers.virtual: REQ, REP).
Its handshake tells every client the plant it simulates: the parameter set's name, the
overrides and a sha256 of the resolved parameters (``served_plant``), with its substeps and
channel calibration; a client of another wire protocol is refused with one log line.

The rig has its own watchdog: no WRITE for ``backend.watchdog`` seconds, or the client
gone, and it writes ``backend.safe_output`` by itself; both are logged (each log line:
UTC time, rig time, what happened).  Fault injection for tests (``backend.virtual.faults``,
times from the session's first command): ``latency`` added to every answer, one ``stall`` of
the runner's I/O, a sensor ``stuck`` at its rail, ``disappear_at`` (the process exits
at once, as a device unplugged).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import errno
import faulthandler
import json
import os
import select
import signal
import socket
import sys
import time
from pathlib import Path

import numpy as np

from hydrocli.backends.drivers.virtual import (BAD_OP, BAD_VERSION, HELLO_LEN, OK, OP_HELLO, OP_READ, OP_STATUS,
                                               OP_WRITE, PROTOCOL, READ_REP, REP, REQ, LOAD_CELL_SENSOR,
                                               describe_plant, served_plant)
# the daq section through the config package (hydrocli.backends.daq_config imported first would
# meet hydrocli.config half-made: the config imports it, and it imports hydrocli.core.schema)
from hydrocli.config import DaqBackendConfig, from_yaml_text
from hydrocli.model import sensors
from hydrocli.model.plants import PLANTS, integrator, pack
from hydrocli.model.plants.initial import initial_state

clock = time.perf_counter


def rig_backend_config(cfg):
    """The daq section the rig takes its channels, watchdog and faults from (defaults for a config
    without one)."""
    return cfg.backend if isinstance(cfg.backend, DaqBackendConfig) else DaqBackendConfig(type="daq")


class Rig:
    """The simulated rig: plant state, held command, sensor model, watchdog, faults."""

    def __init__(self, cfg, log_path: str | None = None, quiet: bool = False):
        self._integrator, self._measure = integrator.for_plant(PLANTS[cfg.plant.model]), sensors.measure
        P = cfg.plant.parameters()
        self.p, self.f = pack(cfg.plant.model, P, cfg.plant.valve, cfg.plant.spring)
        self.x0 = initial_state(cfg, P)
        self.x = self.x0.copy()
        self.work = np.zeros((5, integrator.N_STATE))
        self.h = cfg.T / cfg.substeps
        b = rig_backend_config(cfg)
        chans = {}
        for name, ai in zip(("position", "load_pressure", "valve_position"), b.channels.inputs()):
            s = getattr(cfg.sensors, name)
            chans[name] = sensors.Channel(gain=ai.gain, offset=ai.offset, bits=s.bits,
                                          noise=s.noise if cfg.sensors.enabled else 0.0,
                                          v_range=max(abs(ai.range[0]), abs(ai.range[1])))
        self.channels = chans
        self.cal = sensors.pack(chans, True)
        lc = b.channels.load_force
        self.load_cell = None
        if lc is not None:  # one row of sensors.pack's layout
            c = sensors.Channel(gain=lc.gain, offset=lc.offset, bits=LOAD_CELL_SENSOR["bits"],
                                noise=LOAD_CELL_SENSOR["noise_V"], v_range=max(abs(lc.range[0]), abs(lc.range[1])))
            self.load_cell = np.array([sensors.row(c, True)])
            self._outputs = PLANTS[cfg.plant.model].outputs
            self._out = np.zeros(4)
            self._no_noise = np.zeros(1)
        self.sd = np.array([c.noise for c in chans.values()])
        self.rng = np.random.default_rng(cfg.seed)
        self.noise = np.zeros(3)
        self.out_range = b.channels.command.range
        self.safe_v = float(b.safe_output)
        self.u = self.safe_v  # powered up at the safe output
        self.watchdog = b.watchdog
        self.faults = b.virtual.faults
        self.t_plant = 0.0
        self.t_wall = clock()
        self.session = None
        self.last_cmd = None
        self.tripped = False
        self.stall_done = False
        self.stopping = False
        self.quiet = quiet
        #: what every client is told in the handshake (hydrocli.backends.drivers.virtual.served_plant)
        self.plant_info = served_plant(cfg)
        self.plant_info["channels"] = {name: [ai.gain, ai.offset] for name, ai in b.channels.measured()}
        plant_json = json.dumps(self.plant_info, sort_keys=True).encode()
        self.hello_tail = HELLO_LEN.pack(len(plant_json)) + plant_json
        self.refused = False
        self.log_file = open(log_path, "a", buffering=1) if log_path else None

    # -- the plant in wall-clock time
    def integrate(self, now: float) -> None:
        n = int((now - self.t_wall) / self.h)
        if n > 0:
            self._integrator.advance(self.x, self.u, self.p, self.f, n * self.h, n, self.work)
            self.t_wall += n * self.h
            self.t_plant += n * self.h

    def warm_up(self) -> None:
        """Compile (or load from the cache) the plant and sensor kernels before anyone connects."""
        x = self.x.copy()
        self._integrator.advance(x, self.u, self.p, self.f, self.h, 1, self.work)
        self.volts(0.0)
        self.load_cell_volts()
        self.t_wall = clock()

    def load_cell_volts(self) -> float:
        """The load cell's volts: the spring force at the plant's state, measured (NaN: none)."""
        if self.load_cell is None:
            return float("nan")
        self._outputs(self.x, self.p, self.f, self._out)
        si = self._measure(self._out[3], self.load_cell, self._no_noise, 0)
        return (si - self.load_cell[0, 1]) / self.load_cell[0, 0]

    def volts(self, t_session: float) -> tuple[float, float, float]:
        self.noise[:] = self.rng.standard_normal(3) * self.sd
        true = (self.x[0], self.x[2], self._integrator.spool(self.x, self.p, self.f))
        out = []
        for i in range(3):
            si = self._measure(true[i], self.cal, self.noise, i)
            out.append((si - self.cal[i, 1]) / self.cal[i, 0])
        st = self.faults.stuck
        if st is not None and t_session >= st.at:
            i = ("position", "load_pressure", "valve_position").index(st.channel)
            code = self.cal[i, 4] if st.rail == "high" else self.cal[i, 3]
            out[i] = code * self.cal[i, 2]
        return out[0], out[1], out[2]

    def log(self, msg: str) -> None:
        stamp = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")
        line = f"{stamp} rig[{os.getpid()}] t={self.t_plant:.4f}s {msg}"
        if self.log_file is not None:
            self.log_file.write(line + "\n")
        if not self.quiet:
            print(line, file=sys.stderr, flush=True)

    def go_safe(self, why: str) -> None:
        self.u = self.safe_v
        self.log(f"{why}: output -> safe {self.safe_v:g} V")

    def check_watchdog(self, now: float) -> None:
        if self.watchdog is None or self.last_cmd is None or self.tripped:
            return
        idle = now - self.last_cmd
        if idle > self.watchdog:
            self.tripped = True
            self.go_safe(f"watchdog: no command for {idle:.3f} s (limit {self.watchdog:g} s)")

    # -- one request
    def handle(self, op: int, value: float, now: float) -> bytes:
        if op == OP_HELLO:  # a new session starts from the plant's initial state (a re-homed rig)
            if value != PROTOCOL:
                self.refused = True
                self.log(f"handshake refused: the client speaks wire protocol {value:g}, this rig {PROTOCOL} "
                         "(run both from the same hydroservo version)")
                return REP.pack(BAD_VERSION, float(PROTOCOL), 0.0, 0.0, 0.0)
            self.session = None
            self.stall_done = False
            self.x[:] = self.x0
            self.u = self.safe_v
            return REP.pack(OK, self.h, self.watchdog or 0.0, self.safe_v, float(PROTOCOL)) + self.hello_tail
        if op == OP_STATUS:
            since = now - self.last_cmd if self.last_cmd is not None else -1.0
            return REP.pack(OK, self.u, float(self.tripped), since, self.t_plant)
        if op == OP_WRITE and self.session is None:
            self.session = now  # fault times count from the first command
            self.log(f"first command {value:g} V: the session's clock starts")
        ts = now - self.session if self.session is not None else -1.0
        f = self.faults
        if f.disappear_at is not None and ts >= f.disappear_at:
            self.log(f"fault: the device disappears at {ts:.3f} s")
            if self.log_file is not None:
                self.log_file.flush()
            os._exit(3)
        delay = f.latency
        if f.stall is not None and not self.stall_done and ts >= f.stall.at:
            self.stall_done = True
            delay += f.stall.duration
            self.log(f"fault: stalling the runner's I/O for {f.stall.duration:g} s at {ts:.3f} s")
        if delay > 0:
            time.sleep(delay)
        if op == OP_READ:
            a, b, c = self.volts(ts)
            return READ_REP.pack(OK, a, b, c, self.load_cell_volts(), self.t_plant)
        if op == OP_WRITE:
            lo, hi = self.out_range
            prev, self.u = self.u, min(max(value, lo), hi)
            self.last_cmd = clock()
            if self.u == self.safe_v and prev != self.safe_v:
                self.log(f"command: output -> safe {self.safe_v:g} V (from the runner)")
            if self.tripped:
                self.tripped = False
                self.log("watchdog: commands again")
            return REP.pack(OK, self.u, 0.0, 0.0, 0.0)
        return REP.pack(BAD_OP, 0.0, 0.0, 0.0, 0.0)

    def serve(self, listener: socket.socket, parent: int | None = None) -> None:
        """Serve clients one at a time until ``stopping`` (SIGTERM/SIGINT) or the parent is gone."""
        listener.setblocking(False)
        client: socket.socket | None = None
        buf = bytearray(REQ.size)
        view = memoryview(buf)
        self.t_wall = clock()
        while not self.stopping:
            try:
                ready, _, _ = select.select([client if client is not None else listener], [], [],
                                            0.001 if client is not None else 0.005)
            except InterruptedError:
                continue
            now = clock()
            self.integrate(now)
            if parent is not None and os.getppid() != parent:
                self.go_safe("the runner that started this rig is gone")
                break
            if client is None:
                if ready:
                    try:
                        client, _ = listener.accept()
                    except BlockingIOError:
                        continue
                    client.setblocking(True)
                    self.session, self.last_cmd, self.tripped = None, None, False
                    self.log("client connected")
                continue
            self.check_watchdog(now)
            if not ready:
                continue
            n = 0
            try:
                while n < REQ.size:
                    m = client.recv_into(view[n:])
                    if m == 0:
                        break
                    n += m
            except OSError:
                n = 0
            if n < REQ.size:
                client.close()
                client = None
                self.go_safe("client disconnected")
                continue
            op, value = REQ.unpack(buf)
            try:
                client.sendall(self.handle(op, value, now))
            except OSError:
                self.refused = True
            if self.refused:
                self.refused = False
                client.close()
                client = None
                self.go_safe("client disconnected")
        if client is not None:
            client.close()
        if self.u != self.safe_v:
            self.go_safe("rig stopping")
        self.log("rig stopped")


def _claim(path: Path) -> None:
    """Make ``path`` free for a new rig's socket: a socket file nobody listens on (a rig that
    died) is removed; one a live rig answers on raises OSError(EADDRINUSE), so a second
    ``rig serve`` never cuts the first one off its clients."""
    if not path.exists() and not path.is_symlink():
        return
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(1.0)
    try:
        probe.connect(str(path))
    except (ConnectionRefusedError, FileNotFoundError):
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        return
    except OSError:  # not a socket, or no permission: binding tells what it is
        return
    finally:
        probe.close()
    raise OSError(errno.EADDRINUSE, "a rig already listens there (stop it, or give another --socket)")


def serve(cfg, socket_path: str, log_path: str | None = None, parent: int | None = None,
          quiet: bool = False, ready=None, fifo: int | None = None) -> None:
    """Run a rig on ``socket_path`` until SIGTERM/SIGINT; ``ready(address)`` once it listens.
    ``fifo``: run the rig under SCHED_FIFO at this priority (as a board's firmware would not
    be starved by other processes); refused quietly where the OS does not allow it."""
    path = Path(socket_path)
    _claim(path)
    rig = Rig(cfg, log_path, quiet=quiet)
    rig.warm_up()
    if fifo is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
            rig.log(f"SCHED_FIFO priority {fifo}")
        except (OSError, AttributeError) as exc:
            rig.log(f"SCHED_FIFO refused: {getattr(exc, 'strerror', None) or exc}")
    _claim(path)   # again: another rig may have taken it while this one warmed up
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(path))
    listener.listen(1)
    ours = path.stat().st_ino

    def _stop(signum, frame):
        rig.stopping = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    address = f"unix:{path}"
    rig.log(f"listening on {address} (plant {describe_plant(rig.plant_info)}, step {rig.h:g} s, watchdog "
            f"{rig.watchdog if rig.watchdog is not None else 'off'} s, output safe {rig.safe_v:g} V)")
    if ready is not None:
        ready(address)
    try:
        rig.serve(listener, parent)
    finally:
        listener.close()
        try:
            if path.stat().st_ino == ours:   # a socket file another rig made since is left alone
                path.unlink()
        except OSError:
            pass


def main(argv=None) -> None:
    """Entry of a private rig process (the backend starts it; ``hydroservo rig serve`` is the CLI)."""
    ap = argparse.ArgumentParser(prog="python -m hydrocli.rig.virtual")
    ap.add_argument("--config", required=True)
    ap.add_argument("--socket", required=True)
    ap.add_argument("--log")
    ap.add_argument("--parent", type=int)
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--fifo", type=int)
    a = ap.parse_args(argv)
    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 PID` dumps the rig's stacks to its stderr
    cfg = from_yaml_text(Path(a.config).read_text(), a.config)

    def ready(address: str) -> None:
        print(address, flush=True)

    serve(cfg, a.socket, a.log, parent=a.parent, quiet=a.quiet, ready=ready, fifo=a.fifo)


if __name__ == "__main__":
    main()
