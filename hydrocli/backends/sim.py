"""``sim`` backend: the plant integrated in model time (MODEL.md §3), sensors per §2.5.

``sample`` measures the state at t_k through the sensor model (or ideally when
sensors are off) and records row k of the backend's log; ``advance`` integrates to
t_k+1 with RK4 in N substeps under the held command (or, with ``substeps: auto``, in
substeps refined where the plant's right-hand side is discontinuous, hydrocli.model.plants.adaptive,
which adds the signal ``substeps_used``).  The log follows the signal contract (hydrocli.model.signals): the measured channels under their MODEL.md names, then
the sim-only truths (``*_true``, friction, force, flow, command_applied).

The kernels are generic over the plant (hydrocli.core.kernels.variant): a backend calls its
plant's variant (``for_plant``), whose ``sample_tick`` calls ``plant.spool``, ``plant.outputs``
and ``plant.command_applied`` and whose ``advance_tick`` the plant's integrator.  Each takes
the backend's arrays as one NamedTuple (``SampleArgs``, ``AdvanceArgs``, ``AutoArgs``), the
fixed signature of its role in the engine's tick.
"""

from __future__ import annotations

import sys
from typing import NamedTuple

import numpy as np

from hydrocli.backends import registry
from hydrocli.core.kernels import Kernel, generic, variant
from hydrocli.model import sensors
from hydrocli.model.layout import layout
from hydrocli.model.plants import N_STATE, PLANTS, adaptive, integrator, pack
from hydrocli.model.plants.initial import initial_state
from hydrocli.model.sensors import NoiseStream, measure

#: a sim run is declared diverged when |x1| or |PL| exceeds this multiple of x_max or Ps
DIVERGENCE_FACTOR = 10.0
#: the log block of a simulated run, the ticks per hand-over to its file: four chunks of the run
#: file (hydrocli.storage.store.CHUNK), so a 10-s run at 1 kHz is one append; a crash keeps every
#: whole block handed over (the engine also hands over once a second of wall time)
HAND_OVER = 4 * 4096
#: ticks of sensor noise drawn at a time when ``begin`` was not called (standalone use)
NOISE_BLOCK = 4096

SIGNALS = (
    # the measured channels (hydrocli.model.signals.MEASURED): what a rig would read, in SI
    ("position", "m", "x1 as measured by the LVDT channel (ideal when sensors are off)"),
    ("load_pressure", "Pa", "PL = P1 - P2 as measured by the pressure channel (ideal when sensors are off)"),
    ("valve_position", "m", "xv as measured by the valve channel (ideal when sensors are off)"),
    # sim-only extras (hydrocli.model.signals.TRUTH): the plant's true states and internals
    ("position_true", "m", "x1: true piston position (sim only)"),
    ("velocity_true", "m/s", "x2: true piston velocity (sim only)"),
    ("load_pressure_true", "Pa", "x3: true load pressure PL = P1 - P2 (sim only)"),
    ("valve_position_true", "m", "x4: true spool displacement xv, clipped to the spool stroke (sim only)"),
    ("command_applied", "V", "u_a at t_k: detailed, after rate limiter and saturation; "
                             "reduced, the command held over the previous period (sim only)"),
    ("friction", "N", "Ff: friction force on the piston (sim only)"),
    ("force", "N", "F = PL*A - Ff: actuator output force (sim only)"),
    ("flow", "m^3/s", "Q: load flow through the valve (sim only)"),
)
#: column of each signal in the backend's log row (names, not positions); with substeps: auto the
#: row has one more column, substeps_used (hydrocli.model.plants.adaptive.SIGNAL), after these
ROW = layout("SimRow", (s[0] for s in SIGNALS))
_USED = len(SIGNALS)


#: what the kernels here are generic over (hydrocli.core.kernels.variant binds it per plant)
GENERIC = ("plant",)
#: the plant module of a variant (None here: the backend calls its plant's variant, ``for_plant``)
plant = None


class SampleArgs(NamedTuple):
    """``sample_tick``'s arrays: the plant state x, its parameters p and flags f, the sensors'
    calibration cal, the noise block and the tick nk0 it starts at, the outputs' scratch aux,
    the measurement y and the backend's log block."""

    x: np.ndarray
    p: np.ndarray
    f: np.ndarray
    cal: np.ndarray
    noise: np.ndarray
    nk0: int
    aux: np.ndarray
    y: np.ndarray
    log: np.ndarray


class AdvanceArgs(NamedTuple):
    """``advance_tick``'s: the plant's x, p, f, the period T [s], the substeps N, the integrator's
    scratch and the divergence bounds (|x1| m, |PL| Pa)."""

    x: np.ndarray
    p: np.ndarray
    f: np.ndarray
    T: float
    N: int
    work: np.ndarray
    bounds: np.ndarray


class AutoArgs(NamedTuple):
    """``advance_auto_tick``'s: as ``AdvanceArgs`` with the settings of substeps: auto (ap), two
    state scratch rows and the log block (for substeps_used) instead of N."""

    x: np.ndarray
    p: np.ndarray
    f: np.ndarray
    T: float
    ap: np.ndarray
    work: np.ndarray
    scratch: np.ndarray
    bounds: np.ndarray
    log: np.ndarray


def for_plant(plant_module):
    """This module's kernels compiled for the plant module (``sample_tick``, ``advance_tick``,
    ``advance_auto_tick``)."""
    return variant(sys.modules[__name__], plant=plant_module)


@generic(cache=True, inline="always")
def sample_tick(k, a):
    """Measure the state at t_k into a.y (with row k - a.nk0 of the noise block) and record row
    k mod len(log) of the log; returns y.  ``SimBackend.sample`` and the engine's compiled tick
    (hydrocli.run.engine.ticks) both call it."""
    x, p, f, cal, y, aux = a.x, a.p, a.f, a.cal, a.y, a.aux
    j = k - a.nk0
    if j < 0 or j >= a.noise.shape[0]:
        raise IndexError("sim: a tick outside the sensor-noise block")
    nk = a.noise[j]
    y[0] = measure(x[0], cal, nk, 0)
    y[1] = measure(x[2], cal, nk, 1)
    y[2] = measure(plant.spool(x, p, f), cal, nk, 2)
    y[3] = x[1]
    log = a.log
    row = log[k % log.shape[0]]
    plant.outputs(x, p, f, aux)
    row[ROW.position] = y[0]
    row[ROW.load_pressure] = y[1]
    row[ROW.valve_position] = y[2]
    row[ROW.position_true] = x[0]
    row[ROW.velocity_true] = x[1]
    row[ROW.load_pressure_true] = x[2]
    row[ROW.valve_position_true] = plant.spool(x, p, f)
    row[ROW.command_applied] = plant.command_applied(x, p, f)
    row[ROW.friction] = aux[0]
    row[ROW.force] = aux[1]
    row[ROW.flow] = aux[2]
    return y


@generic(cache=True, inline="always")
def advance_tick(k, u, a):
    """Integrate one period under the held command u [V] (``apply(u); advance()``); 0 ok, 1
    non-finite state, 2 beyond the divergence bounds (``SimBackend.fault_text``)."""
    x = a.x
    if not integrator.advance(x, u, a.p, a.f, a.T, a.N, a.work):
        return 1
    if abs(x[0]) > a.bounds[0] or abs(x[2]) > a.bounds[1]:
        return 2
    return 0


@generic(cache=True, inline="always")
def advance_auto_tick(k, u, a):
    """``advance_tick`` with substeps: auto (hydrocli.model.plants.adaptive); logs the substeps used in row k."""
    x = a.x
    used = adaptive.advance(x, u, a.p, a.f, a.T, a.ap, a.work, a.scratch[0], a.scratch[1])
    log = a.log
    log[k % log.shape[0], _USED] = abs(used)
    if used < 0:
        return 1
    if abs(x[0]) > a.bounds[0] or abs(x[2]) > a.bounds[1]:
        return 2
    return 0


class SimBackend:
    signals = SIGNALS
    kind = "sim"

    @property
    def kernels(self):
        """The kernels of this backend's plant (``for_plant``), made when first used."""
        if self._kernels is None:
            self._kernels = for_plant(self.plant)
        return self._kernels

    def __init__(self, plant, p: np.ndarray, f: np.ndarray, x0: np.ndarray, T: float, substeps: int,
                 cal: np.ndarray, noise: NoiseStream | np.ndarray, bounds: tuple[float, float],
                 auto: np.ndarray | None = None):
        """``plant``: the plant module (hydrocli.model.plants.PLANTS), ``p`` and ``f`` its
        parameters and flags (its ``pack``).  ``noise``: the sensor noise, a ``NoiseStream``
        drawn one block of ticks at a time (the block is as long as the log block of ``begin``),
        or a pre-drawn (n, 3) table.  ``bounds`` = (|x1| m, |PL| Pa) beyond which the run is
        declared diverged (the reduced model has no stroke or pressure clamp of its own).
        ``auto``: the settings vector of substeps: auto (hydrocli.model.plants.adaptive.settings),
        or None for fixed N."""
        self.plant = plant
        self._kernels = None  # (made at first use: building a run to validate it compiles nothing)
        self.p = p
        self.f = f
        self.x = np.array(x0, dtype=np.float64)
        self.T = float(T)
        self.N = int(substeps)
        self.cal = cal
        self.noise = noise
        self._nblock = np.zeros((NOISE_BLOCK, 3))
        self._nk0, self._nend = 0, -1  # the noise block holds ticks _nk0 .. _nend - 1 (none yet)
        self.u = 0.0
        self.y = np.zeros(4)
        self.aux = np.zeros(4)
        self.work = np.zeros((5, N_STATE))
        self.bounds = np.array(bounds, dtype=np.float64)
        self._loop = None
        self.auto, self._k = auto, 0
        if auto is not None:
            self.signals = SIGNALS + (adaptive.SIGNAL,)
            self.scratch = np.zeros((2, N_STATE))
        self.log = np.full((1, len(self.signals)), np.nan)
        self._sargs = self._aargs = None

    def close_loop(self, loop) -> None:
        """Continuous controller timing (MODEL.md §5): from now on ``advance`` integrates the plant
        together with the controller's continuous dynamics (``loop.advance``, e.g.
        hydrocli.model.controllers.continuous.ClosedLoop), which evaluate the law at every RK4 stage;
        the command given to ``apply`` is then the one logged at t_k, not a held input."""
        if self.auto is not None:
            raise ValueError("substeps: auto is for sampled timing; continuous timing integrates the "
                             "closed loop with a fixed N")
        loop.bind(self.plant, self.x, self.p, self.f, self.T, self.N, self.bounds)
        self._loop = loop

    def begin(self, n_ticks: int) -> np.ndarray:
        self.log = np.full((n_ticks, len(self.signals)), np.nan)
        if isinstance(self.noise, NoiseStream):
            self._nblock = np.zeros((n_ticks, 3))
            self._nk0, self._nend = 0, -1
        self._sargs = self._aargs = None
        return self.log

    def _noise_for(self, k: int) -> None:
        """Make the noise block hold tick k (blocks go forward, as the ticks do)."""
        self._sargs = None
        if isinstance(self.noise, np.ndarray):  # a pre-drawn table: its block is the whole table
            if not 0 <= k < self.noise.shape[0]:
                raise IndexError(f"tick {k} outside the run's {self.noise.shape[0]} ticks")
            self._nblock, self._nk0, self._nend = self.noise, 0, self.noise.shape[0]
            return
        if k < self._nk0:
            raise IndexError(f"tick {k}: the noise of ticks before {self._nk0} was drawn already")
        k0 = k - k % self._nblock.shape[0]
        self.noise.fill(self._nblock, k0)
        self._nk0, self._nend = k0, k0 + self._nblock.shape[0]

    def _sample_args(self, k: int) -> SampleArgs:
        """``sample_tick``'s arguments for tick k (its noise block drawn)."""
        if not self._nk0 <= k < self._nend:
            self._noise_for(k)
        if self._sargs is None:
            self._sargs = SampleArgs(x=self.x, p=self.p, f=self.f, cal=self.cal, noise=self._nblock, nk0=self._nk0,
                                     aux=self.aux, y=self.y, log=self.log)
        return self._sargs

    def _advance_args(self) -> AdvanceArgs | AutoArgs:
        """``advance_tick``'s (or ``advance_auto_tick``'s) arguments (again after ``begin``)."""
        a = self._aargs
        if a is None:
            if self.auto is None:
                a = AdvanceArgs(x=self.x, p=self.p, f=self.f, T=self.T, N=self.N, work=self.work, bounds=self.bounds)
            else:
                a = AutoArgs(x=self.x, p=self.p, f=self.f, T=self.T, ap=self.auto, work=self.work,
                             scratch=self.scratch, bounds=self.bounds, log=self.log)
            self._aargs = a
        return a

    def sample(self, k: int) -> np.ndarray:
        self.kernels.sample_tick(k, self._sample_args(k))
        self._k = k
        return self.y

    def apply(self, u: float) -> None:
        self.u = u

    def advance(self) -> str | None:
        if self._loop is not None:
            code = self._loop.advance(self._k)
        elif self.auto is None:
            code = self.kernels.advance_tick(self._k, self.u, self._advance_args())
        else:
            code = self.kernels.advance_auto_tick(self._k, self.u, self._advance_args())
        return None if code == 0 else self.fault_text(code)

    def fault_text(self, code: int) -> str:
        """The fault an advance code (1 non-finite, 2 beyond the bounds, 3 a tick outside the closed
        loop's reference table) stands for."""
        if code == 3:
            return "a tick outside the closed loop's reference table"
        if code == 1:
            return "diverged: the plant state became non-finite"
        return (f"diverged: |x1| = {abs(self.x[0]):.3g} m or |PL| = {abs(self.x[2]):.3g} Pa beyond "
                f"{self.bounds[0]:.3g} m / {self.bounds[1]:.3g} Pa")

    def tick_kernels(self):
        """The backend's pieces of the engine's compiled tick: (sample, advance), each a
        hydrocli.core.kernels.Kernel over this backend's arrays (the same kernels ``sample`` and
        ``advance`` call), or None where ``sample``, ``apply`` or ``advance`` is not this class's own
        (a subclass or a test replaced it: the interpreter runs the tick over them)."""
        cls = type(self)
        if (cls.sample, cls.apply, cls.advance) != _AS_DEFINED:
            return None
        ns = self.kernels.__name__
        if self._loop is not None:  # continuous timing: the closed loop's own kernel
            advance = self._loop.tick_kernel()
        elif self.auto is None:
            advance = Kernel(ns, "advance_tick", lambda k0: self._advance_args())
        else:
            advance = Kernel(ns, "advance_auto_tick", lambda k0: self._advance_args())
        # the arguments for the log block from k0 on: its sensor noise is drawn (a stream's
        # block is the log block; a pre-drawn table, standalone use only, must cover the run)
        return Kernel(ns, "sample_tick", self._sample_args), advance

    def stop(self) -> None:
        self.u = 0.0


#: the methods ``tick_kernels`` compiles (as the class defines them)
_AS_DEFINED = (SimBackend.sample, SimBackend.apply, SimBackend.advance)


def from_config(cfg, P) -> SimBackend:
    """The sim backend of an experiment config on the plant parameters P: the plant of
    ``plant.model`` from ``plant.initial`` (hydrocli.model.plants.initial), the sensor model
    of ``sensors`` seeded by ``seed``, ``substeps`` (or ``substeps_auto``)."""
    chans = cfg.sensors.channels()
    enabled = cfg.sensors.enabled
    sa = cfg.substeps_auto  # substeps: auto (None for a fixed N)
    p, f = pack(cfg.plant.model, P, cfg.plant.valve, cfg.plant.spring)
    return SimBackend(
        PLANTS[cfg.plant.model], p, f, initial_state(cfg, P), cfg.T, sa.base if sa else cfg.substeps,
        sensors.pack(chans, enabled), NoiseStream(chans, enabled, cfg.seed),
        bounds=(DIVERGENCE_FACTOR * P.x_max, DIVERGENCE_FACTOR * P.Ps),
        auto=adaptive.settings(sa.base, sa.max, sa.tol, P) if sa else None)


#: a simulation's run file is made again from its config, so it is not fsynced; its loop thread holds
#: the GIL, so a writer thread would overlap nothing: the loop appends each hand-over itself
TRAITS = registry.Traits(kind=registry.SIMULATED, durable=False, lazy=True, block=HAND_OVER,
                         sink=registry.SINK_INLINE)
registry.register("sim", from_config, TRAITS)
