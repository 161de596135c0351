"""``sim`` backend: the plant integrated in model time (MODEL.md §3), sensors per §2.5.

``sample`` measures the state at t_k through the sensor model (or ideally when
sensors are off) and records row k of the backend's log; ``advance`` integrates to
t_k+1 with RK4 in N substeps under the held command (or, with ``substeps: auto``, in
substeps refined where the plant's right-hand side is discontinuous, hydrocli.model.plants.adaptive,
which adds the signal ``substeps_used``).  The log follows the signal contract (hydrocli.model.signals): the measured channels under their MODEL.md names, then
the sim-only truths (``*_true``, friction, force, flow, command_applied).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hydrocli.backends import registry
from hydrocli.model import sensors
from hydrocli.core.kernels import Kernel
from hydrocli.model.layout import layout
from hydrocli.model.plants import MODELS, adaptive, integrator, pack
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


@njit(cache=True, inline="always")
def sample_tick(k, model, x, p, cal, noise, nk0, u_sat, aux, y, log):
    """Measure the state at t_k into y (with row k - nk0 of the noise block, which starts at tick
    nk0) and record row k mod len(log) of the log; returns y.  ``SimBackend.sample`` and the
    engine's compiled tick (hydrocli.run.engine.ticks) both call it."""
    j = k - nk0
    if j < 0 or j >= noise.shape[0]:
        raise IndexError("sim: a tick outside the sensor-noise block")
    nk = noise[j]
    y[0] = measure(x[0], cal, nk, 0)
    y[1] = measure(x[2], cal, nk, 1)
    y[2] = measure(integrator.spool(model, x, p), cal, nk, 2)
    y[3] = x[1]
    row = log[k % log.shape[0]]
    integrator.outputs(model, x, p, aux)
    if model == integrator.DETAILED:  # the rate limiter's state, saturated, is what the valve sees at t_k
        u_applied = min(max(x[5], -u_sat), u_sat)
    else:  # reduced: the command held over the previous period
        u_applied = x[5]
    row[ROW.position] = y[0]
    row[ROW.load_pressure] = y[1]
    row[ROW.valve_position] = y[2]
    row[ROW.position_true] = x[0]
    row[ROW.velocity_true] = x[1]
    row[ROW.load_pressure_true] = x[2]
    row[ROW.valve_position_true] = integrator.spool(model, x, p)
    row[ROW.command_applied] = u_applied
    row[ROW.friction] = aux[0]
    row[ROW.force] = aux[1]
    row[ROW.flow] = aux[2]
    return y


@njit(cache=True, inline="always")
def advance_tick(k, u, model, x, p, T, N, work, bounds):
    """Integrate one period under the held command u [V] (``apply(u); advance()``); 0 ok, 1
    non-finite state, 2 beyond the divergence bounds (``SimBackend.fault_text``)."""
    if not integrator.advance(model, x, u, p, T, N, work):
        return 1
    if abs(x[0]) > bounds[0] or abs(x[2]) > bounds[1]:
        return 2
    return 0


@njit(cache=True, inline="always")
def advance_auto_tick(k, u, model, x, p, T, ap, work, scratch, bounds, log):
    """``advance_tick`` with substeps: auto (hydrocli.model.plants.adaptive); logs the substeps used in row k."""
    used = adaptive.advance(model, x, u, p, T, ap, work, scratch[0], scratch[1])
    log[k % log.shape[0], _USED] = abs(used)
    if used < 0:
        return 1
    if abs(x[0]) > bounds[0] or abs(x[2]) > bounds[1]:
        return 2
    return 0


class SimBackend:
    signals = SIGNALS
    kind = "sim"

    def __init__(self, model: int, p: np.ndarray, x0: np.ndarray, T: float, substeps: int,
                 cal: np.ndarray, noise: NoiseStream | np.ndarray, u_sat: float, bounds: tuple[float, float],
                 auto: np.ndarray | None = None):
        """``noise``: the sensor noise, a ``NoiseStream`` drawn one block of ticks at a time
        (the block is as long as the log block of ``begin``), or a pre-drawn (n, 3) table.
        ``bounds`` = (|x1| m, |PL| Pa) beyond which the run is declared diverged (the
        reduced model has no stroke or pressure clamp of its own).  ``auto``: the settings
        vector of substeps: auto (hydrocli.model.plants.adaptive.settings), or None for fixed N."""
        self.model = model
        self.p = p
        self.x = np.array(x0, dtype=np.float64)
        self.T = float(T)
        self.N = int(substeps)
        self.cal = cal
        self.noise = noise
        self._nblock = np.zeros((NOISE_BLOCK, 3))
        self._nk0, self._nend = 0, -1  # the noise block holds ticks _nk0 .. _nend - 1 (none yet)
        self.u_sat = float(u_sat)
        self.u = 0.0
        self.y = np.zeros(4)
        self.aux = np.zeros(4)
        self.work = np.zeros((5, integrator.N_STATE))
        self.bounds = np.array(bounds, dtype=np.float64)
        self._loop = None
        self.auto, self._k = auto, 0
        if auto is not None:
            self.signals = SIGNALS + (adaptive.SIGNAL,)
            self.scratch = np.zeros((2, integrator.N_STATE))
        self.log = np.full((1, len(self.signals)), np.nan)

    def close_loop(self, loop) -> None:
        """Continuous controller timing (MODEL.md §5): from now on ``advance`` integrates the plant
        together with the controller's continuous dynamics (``loop.advance``, e.g.
        hydrocli.model.controllers.continuous.ClosedLoop), which evaluate the law at every RK4 stage;
        the command given to ``apply`` is then the one logged at t_k, not a held input."""
        if self.auto is not None:
            raise ValueError("substeps: auto is for sampled timing; continuous timing integrates the "
                             "closed loop with a fixed N")
        loop.bind(self.model, self.x, self.p, self.T, self.N, self.bounds)
        self._loop = loop

    def begin(self, n_ticks: int) -> np.ndarray:
        self.log = np.full((n_ticks, len(self.signals)), np.nan)
        if isinstance(self.noise, NoiseStream):
            self._nblock = np.zeros((n_ticks, 3))
            self._nk0, self._nend = 0, -1
        return self.log

    def _noise_for(self, k: int) -> None:
        """Make the noise block hold tick k (blocks go forward, as the ticks do)."""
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

    def sample(self, k: int) -> np.ndarray:
        if not self._nk0 <= k < self._nend:
            self._noise_for(k)
        sample_tick(k, self.model, self.x, self.p, self.cal, self._nblock, self._nk0, self.u_sat, self.aux, self.y,
                    self.log)
        self._k = k
        return self.y

    def apply(self, u: float) -> None:
        self.u = u

    def advance(self) -> str | None:
        if self._loop is not None:
            code = self._loop.advance(self._k)
        elif self.auto is None:
            code = advance_tick(self._k, self.u, self.model, self.x, self.p, self.T, self.N, self.work, self.bounds)
        else:
            code = advance_auto_tick(self._k, self.u, self.model, self.x, self.p, self.T, self.auto, self.work,
                                     self.scratch, self.bounds, self.log)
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

        def sample_args(k0: int) -> tuple:
            """The arguments for the log block from k0 on: its sensor noise is drawn (a stream's
            block is the log block; a pre-drawn table, standalone use only, must cover the run)."""
            if not self._nk0 <= k0 < self._nend:
                self._noise_for(k0)
            return (self.model, self.x, self.p, self.cal, self._nblock, self._nk0, self.u_sat, self.aux, self.y,
                    self.log)

        if self._loop is not None:  # continuous timing: the closed loop's own kernel
            advance = self._loop.tick_kernel()
        elif self.auto is None:
            advance = Kernel(__name__, "advance_tick", lambda k0: (self.model, self.x, self.p, self.T, self.N,
                                                                   self.work, self.bounds))
        else:
            advance = Kernel(__name__, "advance_auto_tick", lambda k0: (
                self.model, self.x, self.p, self.T, self.auto, self.work, self.scratch, self.bounds, self.log))
        return Kernel(__name__, "sample_tick", sample_args), advance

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
    return SimBackend(
        MODELS[cfg.plant.model], pack(cfg.plant.model, P, cfg.plant.valve, cfg.plant.spring),
        initial_state(cfg, P), cfg.T, sa.base if sa else cfg.substeps, sensors.pack(chans, enabled),
        NoiseStream(chans, enabled, cfg.seed), P.u_sat,
        bounds=(DIVERGENCE_FACTOR * P.x_max, DIVERGENCE_FACTOR * P.Ps),
        auto=adaptive.settings(sa.base, sa.max, sa.tol, P) if sa else None)


#: a simulation's run file is made again from its config, so it is not fsynced; its loop thread holds
#: the GIL, so a writer thread would overlap nothing: the loop appends each hand-over itself
TRAITS = registry.Traits(kind=registry.SIMULATED, durable=False, lazy=True, block=HAND_OVER,
                         sink=registry.SINK_INLINE)
registry.register("sim", from_config, TRAITS)
