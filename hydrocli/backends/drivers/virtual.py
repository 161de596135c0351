"""``virtual`` driver: the client of a virtual rig, a simulated rig in its own process
(hydrocli.rig.virtual), spoken to as to a board.

The rig is ``backend.address`` (one started by ``hydroservo rig serve``) or, with no
address, a private one this driver starts on ``open`` as ``python -m hydrocli.rig.virtual``
(``RIG_MODULE``) and stops on ``close``.  It listens on a local Unix socket only, one client
at a time.

Wire format (little endian, fixed size): request ``<B7xd`` = (op, value), answer
``<B7x4d`` = (status, a, b, c, d):

    HELLO  -> (h s, watchdog s or 0, safe output V, 0)        a new session: the plant is reset to
                                                              plant.initial, the output to safe
    READ   -> (V position, V load_pressure, V valve_position, rig time s)
    WRITE v-> (V applied, 0, 0, 0)                            the valve command
    STATUS -> (V output, watchdog tripped 0/1, s since the last command or -1, rig time)

A connection refused, a closed connection or no answer within ``backend.io_timeout`` is a
``DriverError`` ("device lost"), which ends the run as failed.
"""

from __future__ import annotations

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

REQ = struct.Struct("<B7xd")
REP = struct.Struct("<B7x4d")
OP_HELLO, OP_READ, OP_WRITE, OP_STATUS = 1, 2, 3, 4
OK, BAD_OP = 0, 1
#: the module a private rig process runs (``python -m``): the rig's server side
RIG_MODULE = "hydrocli.rig.virtual"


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
        self._buf = bytearray(REP.size)
        self._view = memoryview(self._buf)
        self._volts = np.zeros(3)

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
        self._call(OP_HELLO, 0.0)
        return SOFTWARE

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

    def _call(self, op: int, value: float):
        s = self.sock
        if s is None:
            raise DriverError("device lost: the connection to the virtual rig is closed")
        try:
            s.sendall(REQ.pack(op, value))
            n = 0
            while n < REP.size:
                m = s.recv_into(self._view[n:])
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
        return REP.unpack(self._buf)

    def read(self) -> np.ndarray:
        _, a, b, c, _ = self._call(OP_READ, 0.0)
        v = self._volts
        v[0], v[1], v[2] = a, b, c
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
        return out
