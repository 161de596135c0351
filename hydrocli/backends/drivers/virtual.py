"""``virtual`` driver: the client of a virtual rig, a simulated rig in its own process
(hydrocli.rig.virtual), spoken to as to a board.

The rig is ``backend.address`` (one started by ``hydroservo rig serve``) or, with no
address, a private one this driver starts on ``open`` as ``python -m hydrocli.rig.virtual``
(``RIG_MODULE``) and stops on ``close``.  It listens on a local Unix socket only, one client
at a time.

Wire format (little endian, fixed size): request ``<B7xd`` = (op, value), answer
``<B7x4d`` = (status, a, b, c, d), except READ's, ``<B7x5d`` (``READ_REP``):

    HELLO p-> (h s, watchdog s or 0, safe output V, p)        a new session: the plant is reset to
              then ``<I`` n and n bytes of JSON: the served  plant.initial, the output to safe;
              plant (``served_plant``)                       p is the wire protocol, ``PROTOCOL``
    READ   -> (V position, V load_pressure, V valve_position, V load cell, rig time s)
              the load cell's volts are NaN on a rig served without one (the handshake's
              ``channels`` has ``load_force`` when it has one; a client whose config has a
              load cell refuses a rig without one)
    WRITE v-> (V applied, 0, 0, 0)                            the valve command
    STATUS -> (V output, watchdog tripped 0/1, s since the last command or -1, rig time)

A HELLO whose protocol is not the rig's own is answered ``(BAD_VERSION, rig's protocol, 0, 0, 0)``
and the connection closed; a rig that answers without echoing ``PROTOCOL`` (an older one) is
refused by this client.  Both are one ``DriverError`` line naming the two protocols.

A connection refused, a closed connection or no answer within ``backend.io_timeout`` is a
``DriverError`` ("device lost"), which ends the run as failed.
"""

from __future__ import annotations

import hashlib
import json
import os
import select
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import hydrocli
from hydrocli.backends.drivers.base import SOFTWARE, DriverBase, DriverError
from hydrocli.core import units
from hydrocli.model.params import PARAM_SETS, PlantParams

REQ = struct.Struct("<B7xd")
REP = struct.Struct("<B7x4d")
#: READ's answer: the three channels, the load cell's volts (NaN: no load cell), rig time
READ_REP = struct.Struct("<B7x5d")
OP_HELLO, OP_READ, OP_WRITE, OP_STATUS = 1, 2, 3, 4
OK, BAD_OP, BAD_VERSION = 0, 1, 2
#: the wire protocol this client and the rig of the same version speak (sent in HELLO, echoed back)
PROTOCOL = 3
#: the handshake's JSON: its length prefix, and the most a rig may send [bytes]
HELLO_LEN = struct.Struct("<I")
HELLO_MAX = 1 << 16
#: the module a private rig process runs (``python -m``): the rig's server side
RIG_MODULE = "hydrocli.rig.virtual"


def served_plant(cfg) -> dict:
    """The plant a rig built from ``cfg`` simulates, as it reports it in the handshake.

    ``sha256`` is over the plant model, its valve and spring options and every resolved
    parameter of MODEL.md §2.4 in SI (the parameter set with ``plant.params`` applied), as
    sorted JSON: two configs that integrate the same equations with the same numbers have the
    same hash, whatever set name and overrides spelled them."""
    pl = cfg.plant
    values = pl.parameters().as_dict()
    doc = {"model": pl.model, "valve": pl.valve, "spring": pl.spring, "params": values}
    sha = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()
    b = cfg.backend
    chans = getattr(getattr(b, "channels", None), "measured", None)
    sensors = sensor_model(cfg.sensors)
    channels = {name: [c.gain, c.offset] for name, c in chans()} if chans else {}
    if "load_force" in channels:
        sensors["load_force"] = LOAD_CELL_SENSOR
    return {"param_set": pl.param_set, "model": pl.model, "valve": pl.valve, "spring": pl.spring,
            "overrides": {k: float(v) for k, v in sorted(pl.params.items())}, "sha256": sha,
            "substeps": cfg.substeps, "sensors": sensors, "channels": channels}


#: the virtual rig's load cell: quantised like a channel of the sensors section's defaults (12 bits
#: over the channel's range) and noiseless (the sensors section has no load-cell entry)
LOAD_CELL_SENSOR = {"bits": 12, "noise_V": 0.0}


def sensor_model(sensors) -> dict:
    """The measured channels' bits and noise [V] as the rig applies them (MODEL.md §2.5: noise only
    with ``sensors.enabled``)."""
    return {name: {"bits": int(getattr(sensors, name).bits),
                   "noise_V": float(getattr(sensors, name).noise) if sensors.enabled else 0.0}
            for name in ("position", "load_pressure", "valve_position")}


def describe_sensors(model: dict) -> str:
    """``sensors 12/12/12 bits, noise 0.002/0.001/0 V`` (position/load_pressure/valve_position)."""
    chans = [model[k] for k in ("position", "load_pressure", "valve_position") if k in model]
    if not chans:
        return "sensors ?"
    bits = "/".join(str(c["bits"]) for c in chans)
    noise = "/".join(f"{c['noise_V']:g}" for c in chans)
    return f"sensors {bits} bits, " + ("noiseless" if not any(c["noise_V"] for c in chans) else f"noise {noise} V")


def describe_plant(plant: dict, full: bool = False) -> str:
    """One line of a served plant in display units: ``detailed thesis_rig (k = 20000 N/m),
    sha256 1a2b3c4d5e6f`` (``full``: the whole hash)."""
    over = ", ".join(f"{k} = {units.fmt(v, PlantParams.unit(k))}" for k, v in plant.get("overrides", {}).items())
    return (f"{plant.get('model', '?')} {plant.get('param_set', '?')}"
            f" ({over or 'no overrides'}), sha256 {str(plant.get('sha256', ''))[:None if full else 12]}")


#: the differences a plant warning names (the rest are counted; the run stores the served plant)
SHOWN_DIFFERENCES = 4


def plant_differences(served: dict, own: dict) -> list[str]:
    """What a served rig (its handshake, ``served_plant``) does otherwise than the config's own
    plant, one phrase each in display units (the parameters the most different first):
    ``k = 20000 N/m (config: 12007 N/m)``,
    ``position noise 0 V (config: 0.002 V)``, ``position channel 0.01 m/V + 0 m (config: ...)``."""
    out = []
    for key in ("model", "param_set", "valve", "spring"):
        if served.get(key) != own.get(key):
            out.append(f"{key} {served.get(key)} (config: {own.get(key)})")
    so, oo = served.get("overrides") or {}, own.get("overrides") or {}

    def value(x, side, k):
        if x is None:   # not overridden: the parameter set's own value
            base = PARAM_SETS.get(str(side.get("param_set")))
            x = getattr(base, k, None) if base is not None else None
        return None if x is None else float(x)

    params = []  # (the largest relative difference first: the ones that matter lead the warning)
    for k in sorted(set(so) | set(oo)):
        if so.get(k) != oo.get(k):
            a, b = value(so.get(k), served, k), value(oo.get(k), own, k)
            rel = abs(a - b) / max(abs(a), abs(b)) if a is not None and b is not None and max(abs(a), abs(b)) > 0 \
                else float("inf")
            shown = ["?" if x is None else units.fmt(x, PlantParams.unit(k)) for x in (a, b)]
            params.append((-rel, k, f"{k} = {shown[0]} (config: {shown[1]})"))
    out += [text for _, _, text in sorted(params)]
    if served.get("sha256") != own.get("sha256"):
        out.append(f"plant sha256 {str(served.get('sha256'))[:12]} (config: {str(own.get('sha256'))[:12]})")
    ss, os_ = served.get("sensors") or {}, own.get("sensors") or {}
    for ch in ("position", "load_pressure", "valve_position"):
        a, b = ss.get(ch) or {}, os_.get(ch) or {}
        if a.get("bits") != b.get("bits"):
            out.append(f"{ch} {a.get('bits')} bits (config: {b.get('bits')})")
        if a.get("noise_V") != b.get("noise_V"):
            out.append(f"{ch} noise {a.get('noise_V', 0):g} V (config: {b.get('noise_V', 0):g} V)")
    if served.get("substeps") != own.get("substeps"):
        out.append(f"substeps {served.get('substeps')} (config: {own.get('substeps')})")
    sc, oc = served.get("channels") or {}, own.get("channels") or {}
    for ch, unit in (("position", "m"), ("load_pressure", "Pa"), ("valve_position", "m"), ("load_force", "N")):
        if ch in sc and ch in oc and [float(x) for x in sc[ch]] != [float(x) for x in oc[ch]]:
            def cal(gain_offset, unit=unit):
                return f"{gain_offset[0]:g} {unit}/V + {gain_offset[1]:g} {unit}"
            out.append(f"{ch} channel {cal(sc[ch])} (config: {cal(oc[ch])}): its readings are not this config's")
    return out


class VirtualDriver(DriverBase):
    """Client of a rig process: ``backend.address``, or a private rig started on ``open``."""

    name = "virtual"
    hardware_timed = False

    def __init__(self, cfg):
        self.cfg = cfg
        self.b = cfg.backend
        self.sock: socket.socket | None = None
        self.proc: subprocess.Popen | None = None
        self.tmp: str | None = None
        self.address = self.b.address
        self.rig_log = ""
        self._buf = bytearray(READ_REP.size)
        self._view = memoryview(self._buf)
        self.load_cell = self.b.channels.load_force is not None
        self._volts = np.zeros(4 if self.load_cell else 3)
        #: the plant the rig reported in the handshake (``served_plant``), once open
        self.served: dict | None = None
        #: one line when the served plant is not the config's own (the controller's model)
        self.plant_warning: str | None = None

    def open(self, T: float, mode: str) -> str:
        if self.address is None:
            self.address = self._spawn()
        path = self.address[len("unix:"):]
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(self.b.io_timeout)
        try:
            s.connect(path)
        except OSError as exc:
            s.close()
            raise DriverError(f"cannot connect to the virtual rig at {self.address}: "
                              f"{exc.strerror or exc} (start one with: hydroservo rig serve)") from None
        self.sock = s
        try:
            self._handshake()
        except DriverError:
            s.close()
            self.sock = None
            raise
        return SOFTWARE

    def _handshake(self) -> None:
        status, a, _, _, proto = self._call(OP_HELLO, float(PROTOCOL))
        if status == BAD_VERSION:
            raise DriverError(f"the virtual rig at {self.address} speaks wire protocol {a:g}, this client "
                              f"{PROTOCOL}: run the rig and the runner from the same hydroservo version")
        if status != OK or proto != PROTOCOL:
            raise DriverError(f"the virtual rig at {self.address} answered the handshake without wire "
                              f"protocol {PROTOCOL} (an older hydroservo?): run the rig and the runner "
                              "from the same hydroservo version")
        n = HELLO_LEN.unpack(self._recv_exact(HELLO_LEN.size))[0]
        if n > HELLO_MAX:
            raise DriverError(f"the virtual rig at {self.address} sent a handshake of {n} bytes "
                              f"(at most {HELLO_MAX}): not a hydroservo rig of this version")
        try:
            self.served = json.loads(self._recv_exact(n).decode())
        except (UnicodeDecodeError, ValueError):
            raise DriverError(f"the virtual rig at {self.address} sent an unreadable handshake") from None
        own = json.loads(json.dumps(served_plant(self.cfg)))
        if self.load_cell and "load_force" not in (self.served.get("channels") or {}):
            raise DriverError(f"the virtual rig at {self.address} has no load cell, this config's "
                              "backend.channels.load_force needs one: serve a config with the channel "
                              "(hydroservo rig serve CONFIG)")
        differs = plant_differences(self.served, own)
        if differs:
            shown = "; ".join(differs[:SHOWN_DIFFERENCES]) + (
                f"; and {len(differs) - SHOWN_DIFFERENCES} more" if len(differs) > SHOWN_DIFFERENCES else "")
            self.plant_warning = (f"the rig at {self.address} is not this config's plant: {shown} "
                                  "(to serve this config's own: hydroservo rig serve CONFIG)")

    def _recv_exact(self, n: int) -> bytes:
        out = bytearray()
        try:
            while len(out) < n:
                chunk = self.sock.recv(n - len(out))
                if not chunk:
                    raise DriverError("device lost: the virtual rig closed the connection")
                out += chunk
        except socket.timeout:
            raise DriverError(f"device lost: no answer from the virtual rig within {self.b.io_timeout:g} s "
                              "(backend.io_timeout)") from None
        except OSError as exc:
            raise DriverError(f"device lost: {exc.strerror or exc}") from None
        return bytes(out)

    def _spawn(self) -> str:
        self.tmp = tempfile.mkdtemp(prefix="hsrig-")
        cfg_file = Path(self.tmp) / "config.yaml"
        cfg_file.write_text(self.cfg.resolved_yaml())
        env = dict(os.environ)
        pkg_root = str(Path(hydrocli.__file__).resolve().parents[1])
        env["PYTHONPATH"] = pkg_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", RIG_MODULE, "--config", str(cfg_file),
             "--socket", str(Path(self.tmp) / "rig.sock"), "--log", str(Path(self.tmp) / "rig.log"),
             "--parent", str(os.getpid()), "--quiet"]
            + (["--fifo", str(rt.priority)] if (rt := self.b.timing.realtime).sched_fifo else []),
            stdout=subprocess.PIPE, stderr=open(Path(self.tmp) / "rig.err", "wb"), stdin=subprocess.DEVNULL,
            env=env, start_new_session=True)  # a Ctrl-C at the terminal is the runner's to handle: it
        # writes the safe output and then stops this rig (which also exits if the runner vanishes)
        deadline = time.monotonic() + 120.0
        line = b""
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.proc.stdout], [], [], 0.2)
            if r:
                line = self.proc.stdout.readline()
                break
            if self.proc.poll() is not None:
                break
        if not line.startswith(b"unix:"):
            self.close()
            raise DriverError("the private virtual rig did not start")
        return line.decode().strip()

    def _call(self, op: int, value: float, rep: struct.Struct = REP):
        s = self.sock
        if s is None:
            raise DriverError("device lost: the connection to the virtual rig is closed")
        try:
            s.sendall(REQ.pack(op, value))
            n = 0
            while n < rep.size:
                m = s.recv_into(self._view[n:rep.size])
                if m == 0:
                    raise DriverError("device lost: the virtual rig closed the connection")
                n += m
        except socket.timeout:
            raise DriverError(f"device lost: no answer from the virtual rig within {self.b.io_timeout:g} s "
                              "(backend.io_timeout)") from None
        except DriverError:
            raise
        except OSError as exc:
            raise DriverError(f"device lost: {exc.strerror or exc}") from None
        return rep.unpack_from(self._buf)

    def read(self) -> np.ndarray:
        _, a, b, c, d, _ = self._call(OP_READ, 0.0, READ_REP)
        v = self._volts
        v[0], v[1], v[2] = a, b, c
        if self.load_cell:
            v[3] = d
        return v

    def write(self, volts: float) -> None:
        self._call(OP_WRITE, volts)

    def status(self) -> dict:
        _, u, tripped, since, t = self._call(OP_STATUS, 0.0)
        return {"output": u, "watchdog_tripped": bool(tripped), "since_command": since, "rig_time": t}

    def wait_for_next_sample_clock(self) -> bool:
        raise DriverError("the virtual rig has no sample clock")

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            finally:
                self.sock = None
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
            if self.proc.stdout is not None:
                self.proc.stdout.close()
            self.proc = None
        if self.tmp is not None:
            try:
                self.rig_log = (Path(self.tmp) / "rig.log").read_text()
            except OSError:
                pass
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None

    def info(self) -> dict:
        out = {"daq_device": f"virtual rig at {self.address}" if self.b.address else "private virtual rig"}
        if self.rig_log:
            out["rig_log"] = self.rig_log
        if self.served is not None:
            sp = self.served
            out.update({"rig_plant": str(sp.get("param_set", "")), "rig_plant_sha256": str(sp.get("sha256", "")),
                        "rig_plant_model": str(sp.get("model", "")),
                        "rig_plant_overrides": json.dumps(sp.get("overrides", {}), sort_keys=True),
                        "rig_substeps": str(sp.get("substeps", "")),
                        "rig_sensors": json.dumps(sp.get("sensors", {}), sort_keys=True),
                        "rig_plant_is_config_plant": "no" if self.plant_warning else "yes"})
        return out
