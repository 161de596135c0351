"""Stages 3 and 4 of a commissioning: the stability map of the identified loop over the
settings, the coarse sweep that predicts its tracking error, and the choice with its margin.

The grid (``Grid``) is the pressure-error gain k3 and the valve-error gain k4 of the
backstepping law (MODEL.md §5) for each velocity estimator (the thesis's LPD with its 3-tap
median, or the Kalman velocity observer).  Every cell is

* linearised (``hydrocli.analysis.stability.predict_cells``: the sampled loop's spectral
  radius about its operating point, on the model twin, the identified plant), and
* run in simulation by a sweep (``hydrocli.sweep``, on the model twin with the rig's sensor
  model), which gives the verdict and the predicted errors against F_est and against the
  load force.  The sweep keeps each point's row and a preview of its signals
  (``MAP_KEEP``); a point that is not stable keeps its whole run file, and every point's run
  can be made again bit for bit (``hydroservo sweep regenerate``).

The choice (``choose``) is the cell with the least predicted load-force RMS error among those
the linearisation and the sweep both call stable, that also passes the margin (``margin``):
the sampled loop stays stable (spectral radius below 1)

* with the plant's m, k, Ch and Cv each ``PARAM_ERROR`` (20 %) above and below the identified
  values, the controller keeping the identified model (alpha = A/Ch, gamma = Cv/Ch move with
  them), and
* with k3 and with k4 each multiplied by ``GAIN_MARGIN`` (a gain margin of 2).

A bound on the spectral radius itself (0.95, say) cannot be the margin of this loop: the
adaptation of gamma_hat is a mode at |mu| = 1 - O(1e-4) under a constant reference, and the
10 Hz Butterworth filter of the pressure has its poles at |mu| = 0.97 at 1 kHz, whatever the
gains; neither is moved by them.  A perturbed plant whose operating point leaves the stroke
(no operating point for the reference's offset) is reported and not counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from hydrocli.analysis.linearize import AnalysisError, linearise, operating_point
from hydrocli.analysis.stability import with_overrides
from hydrocli.config import ConfigError, ExperimentConfig
from hydrocli.sweep import spec as sweep_spec
from hydrocli.sweep.executors import LocalPool
from hydrocli.sweep.run import run_sweep

K3, K4 = "controller.gains.k3", "controller.gains.k4"
ESTIMATOR, MEDIAN = "controller.velocity.estimator", "controller.velocity.median"
MODEL_M = "controller.model.m"
#: the controller model's mass in the ``load`` option [kg]: F_est = k*(x1 - x_s) + m*a_hat is then
#: the load force k*(x1 - x_s) to within 1e-6 kg * a_hat (m enters nothing else of the law with the LPD)
LOAD_MASS = 1.0e-6
#: the options the grid tries: (velocity estimator, median, force estimate without m*a_hat)
#:   lpd       the thesis's LPD with its 3-tap median, F_est = k*(x1 - x_s) + m*a_hat (thesis ch. 6)
#:   observer  the Kalman velocity observer (designed from the controller's model, m included)
#:   load      the LPD with its median, F_est = k*(x1 - x_s): the law tracks the load force itself
ESTIMATORS = {"lpd": ("lpd", True, False), "observer": ("observer", False, False), "load": ("lpd", True, True)}
#: relative error of each plant parameter the chosen loop must tolerate
PARAM_ERROR = 0.20
#: the plant parameters perturbed for the margin (alpha = A/Ch, beta = Ctp/Ch, gamma = Cv/Ch)
PERTURBED = ("m", "k", "Ch", "Cv")
#: factor on each gain the chosen loop must tolerate
GAIN_MARGIN = 2.0
#: what the choice minimises (from the coarse sweep) and what breaks a tie
OBJECTIVE = "load_force_rms_error_pct"
FALLBACK_OBJECTIVE = "rms_error_pct"
OPTION = "option"
#: what the coarse sweep keeps of each point (hydrocli.sweep.policy): its row and a preview of
#: every signal; a point that is not stable keeps its whole run file, and any point's run is
#: made again, bit for bit, by ``hydroservo sweep regenerate <name>_map POINT``
MAP_KEEP = "preview"


class CommissionError(ValueError):
    """A commissioning that cannot go on: one line for the user (exit code 2); the runs so far stay."""


@dataclass(frozen=True)
class Grid:
    k3: tuple[float, ...] = (2000.0, 3500.0, 5000.0, 7500.0, 10000.0)
    k4: tuple[float, ...] = (1000.0, 2000.0, 4000.0)
    estimators: tuple[str, ...] = ("lpd", "observer", "load")

    def cells(self) -> list[dict]:
        return [{OPTION: e, K3: float(a), K4: float(b)} for e in self.estimators for a in self.k3 for b in self.k4]


def option_values(option: str, m: float) -> tuple:
    """(estimator, median, controller model m) of an option; ``m`` the identified mass."""
    est, median, load = ESTIMATORS[option]
    return est, median, LOAD_MASS if load else float(m)


def settings_of(cell: dict, m: float) -> dict:
    """The config keys a cell sets; ``m`` the identified mass (the controller model's)."""
    est, median, mm = option_values(cell[OPTION], m)
    return {ESTIMATOR: est, MEDIAN: median, MODEL_M: mm, K3: float(cell[K3]), K4: float(cell[K4])}


def uses_mass(option: str) -> bool:
    """True for an option whose law uses the identified m (F_est's m*a_hat, the observer's model)."""
    return not ESTIMATORS[option][2]


def option_of(settings: dict) -> str:
    """The option a cell's settings (or a sweep row) stand for."""
    load = float(settings[MODEL_M]) <= 10 * LOAD_MASS
    for name, (est, _, ld) in ESTIMATORS.items():
        if est == settings[ESTIMATOR] and ld == load:
            return name
    raise KeyError(f"no option for {settings}")


def cell_key(cell: dict) -> tuple:
    return (cell[OPTION], float(cell[K3]), float(cell[K4]))


@dataclass
class Cell:
    settings: dict
    spectral_radius: float = float("nan")
    predicted: str = ""            # linearised: stable | unstable | no operating point
    verdict: str = ""              # the sweep's class: stable, limit_cycle, ...
    metrics: dict = field(default_factory=dict)   # the sweep point's metrics {name: value}
    run_id: str = ""               # the point's run file, when it keeps one (not stable, or regenerated)
    point: str = ""                # the sweep table's point (``hydroservo sweep regenerate``)
    kept: str = ""                 # what the point keeps on disk: run, preview or none

    @property
    def option(self) -> str:
        return option_of(self.settings)

    @property
    def cell(self) -> dict:
        return {OPTION: self.option, K3: self.settings[K3], K4: self.settings[K4]}

    def objective(self) -> float:
        v = self.metrics.get(OBJECTIVE, self.metrics.get(FALLBACK_OBJECTIVE))
        return float("inf") if v is None else float(v)

    def as_dict(self) -> dict:
        return {"option": self.option, "estimator": self.settings[ESTIMATOR], "k3": self.settings[K3], "k4": self.settings[K4],
                "spectral_radius": self.spectral_radius, "predicted": self.predicted, "verdict": self.verdict,
                "point": self.point, "kept": self.kept, "run_id": self.run_id, **{k: self.metrics.get(k) for k in (FALLBACK_OBJECTIVE, OBJECTIVE)}}


def _linearise(cfg: ExperimentConfig, guess=None) -> tuple[float, str, object]:
    """(spectral radius, verdict, operating point) of one config: Newton's method from ``guess``
    (a neighbouring cell's operating point: milliseconds), else from the relaxed loop (seconds;
    ``hydrocli.analysis.linearize.operating_point``).  A loop with no operating point within
    the stroke is ``no operating point``."""
    for start in ("guess", "relax"):
        if start == "guess" and guess is None:
            continue
        try:
            lin = linearise(cfg, s_guess=guess if start == "guess" else operating_point(cfg))
        except AnalysisError:
            continue
        if lin.residual <= 1e-6:
            rho = float(lin.spectral_radius)
            return rho, "stable" if rho < 1.0 else "unstable", lin.s0
    return float("nan"), "no operating point", guess


def linear_map(twin: ExperimentConfig, grid: Grid) -> list[Cell]:
    """The linearised verdict and spectral radius of every cell on the model twin, each from
    the operating point of the cell before it."""
    m = identified_mass(twin)
    out, guess = [], None
    for cell in grid.cells():
        s = settings_of(cell, m)
        try:
            cfg = with_overrides(twin, s)
        except AnalysisError as exc:
            raise CommissionError(f"stability map: cell {cell_key(cell)}: {exc}") from None
        rho, verdict, guess = _linearise(cfg, guess)
        out.append(Cell(s, rho, verdict))
    return out


def identified_mass(twin: ExperimentConfig) -> float:
    """The controller model's mass of the model twin (the identified m)."""
    return float(twin.controller.model.m)


def coarse_sweep(twin_file: Path, grid: Grid, root: Path, name: str, m: float, workers: int | None = None,
                 on_progress=None) -> tuple[dict[tuple, dict], Path]:
    """Run the grid on the model twin (``twin_file``, identified mass ``m``) as the sweep ``name``
    under ``root``; {cell key: its table row}, and the sweep's folder."""
    axes = (sweep_spec.Axis((ESTIMATOR, MEDIAN, MODEL_M), tuple(option_values(e, m) for e in grid.estimators)),
            sweep_spec.Axis((K3,), tuple((float(v),) for v in grid.k3)),
            sweep_spec.Axis((K4,), tuple((float(v),) for v in grid.k4)))
    spec = sweep_spec.SweepSpec(name=name, config=Path(twin_file), axes=axes, source=str(twin_file))
    try:
        res = run_sweep(spec, root, LocalPool(workers), on_progress=on_progress, keep=MAP_KEEP)
    except ConfigError as exc:
        raise CommissionError(f"coarse sweep: {exc}") from None
    if res.interrupted:
        raise KeyboardInterrupt
    out = {}
    for r in res.table.rows:
        out[(option_of(r), float(r[K3]), float(r[K4]))] = r
    return out, res.path


def merge(cells: list[Cell], rows: dict[tuple, dict]) -> list[Cell]:
    """The sweep's verdict, metrics and run id on each linearised cell."""
    for c in cells:
        r = rows.get(cell_key(c.cell))
        if r is None:
            c.verdict = "missing"
            continue
        c.verdict = str(r.get("verdict", ""))
        c.run_id = str(r.get("run_id", "") or "")
        c.point = str(r.get("point", "") or "")
        c.kept = str(r.get("kept", "") or "")
        c.metrics = {k: v for k, v in r.items() if isinstance(v, float)}
    return cells


@dataclass
class Check:
    what: str
    spectral_radius: float
    result: str          # stable | unstable | no operating point

    def as_dict(self) -> dict:
        return {"check": self.what, "spectral_radius": self.spectral_radius, "result": self.result}


def margin(twin: ExperimentConfig, settings: dict) -> list[Check]:
    """The margin checks of one setting (module doc), each with its spectral radius."""
    base = with_overrides(twin, settings)
    _, _, s0 = _linearise(base)
    P = base.plant.parameters()
    checks = []
    for name in PERTURBED:
        for sign in (-1.0, 1.0):
            f = 1.0 + sign * PARAM_ERROR
            what = f"plant {name} {'+' if sign > 0 else '-'}{100 * PARAM_ERROR:.0f} %"
            try:
                c = with_overrides(base, {f"plant.params.{name}": float(getattr(P, name) * f)})
            except AnalysisError:
                checks.append(Check(what, float("nan"), "no operating point"))
                continue
            checks.append(Check(what, *_linearise(c, s0)[:2]))
    for key, label in ((K3, "k3"), (K4, "k4")):
        c = with_overrides(base, {key: float(settings[key]) * GAIN_MARGIN})
        checks.append(Check(f"{label} x{GAIN_MARGIN:g}", *_linearise(c, s0)[:2]))
    return checks


def passes(checks: list[Check]) -> bool:
    """No check unstable, and at least the gain checks linearised."""
    return not any(c.result == "unstable" for c in checks) and any(c.result == "stable" for c in checks)


@dataclass
class Choice:
    cell: Cell
    checks: list[Check]
    rejected: list[tuple[Cell, list[Check]]]

    def margin_doc(self, T: float | None = None) -> dict:
        """The margin as commission.json records it; ``T`` [s], the loop's period, gives the
        slowest mode's time constant T/(-ln rho) of the worst stable check."""
        rhos = [c.spectral_radius for c in self.checks if c.result == "stable"]
        worst = max(rhos) if rhos else None
        tau = (T / -math.log(worst)) if (T and worst is not None and 0.0 < worst < 1.0) else None
        return {"rule": (f"sampled spectral radius < 1 with the plant's {', '.join(PERTURBED)} each "
                         f"+-{100 * PARAM_ERROR:.0f} % from the identified model and with k3 or k4 x{GAIN_MARGIN:g}"),
                "param_error": PARAM_ERROR, "gain_margin": GAIN_MARGIN,
                "spectral_radius": self.cell.spectral_radius,
                "worst_spectral_radius": worst,
                "slowest_time_constant_s": tau,
                "checks_stable": len(rhos),
                "not_checked": [f"{c.what}: {c.result}" for c in self.checks if c.result not in ("stable", "unstable")],
                "checks": [c.as_dict() for c in self.checks]}


def candidates(cells: list[Cell]) -> list[Cell]:
    """Cells stable both linearised and in the sweep, least predicted error first."""
    ok = [c for c in cells if c.predicted == "stable" and c.verdict == "stable"]
    return sorted(ok, key=lambda c: (c.objective(), c.metrics.get(FALLBACK_OBJECTIVE, float("inf"))))


def choices(twin: ExperimentConfig, cells: list[Cell], tries: int = 6):
    """The candidates that pass the margin (module doc), best first, as they are checked (the
    next is asked for only when the rig's proof of the one before was not stable);
    CommissionError if none of the first ``tries`` does."""
    cands = candidates(cells)
    if not cands:
        raise CommissionError("choose: no cell of the grid is stable both in the linearised map and in the "
                              "coarse sweep on the identified model; widen the grid (--k3, --k4)")
    rejected, found = [], False
    for c in cands[:tries]:
        checks = margin(twin, c.settings)
        if passes(checks):
            found = True
            yield Choice(c, checks, list(rejected))
        else:
            rejected.append((c, checks))
    if not found:
        worst = "; ".join(f"{c.option} k3 {c.settings[K3]:g} k4 {c.settings[K4]:g}: "
                          + ", ".join(k.what for k in ch if k.result == "unstable") for c, ch in rejected)
        raise CommissionError(f"choose: none of the {len(rejected)} best cells keeps the margin ({worst})")


def choose(twin: ExperimentConfig, cells: list[Cell], tries: int = 6) -> Choice:
    """The best candidate that passes the margin (``choices``' first)."""
    return next(choices(twin, cells, tries))


__all__ = ["CommissionError", "Grid", "Cell", "Check", "Choice", "linear_map", "coarse_sweep", "merge", "margin",
           "passes", "choose", "choices", "candidates", "settings_of", "option_of", "uses_mass", "option_values", "identified_mass", "ESTIMATORS",
           "LOAD_MASS", "OPTION", "K3", "K4", "ESTIMATOR", "MEDIAN", "MODEL_M",
           "PARAM_ERROR", "GAIN_MARGIN", "OBJECTIVE"]
