"""Predicted stability of an experiment and a predicted stability map over a grid.

``analyze(cfg)`` linearises the loop (hydrocli.analysis.linearize) and reports the
continuous-time modes and the sampled loop's spectral radius.  ``stability_map(cfg, grid)``
does it for every cell of a grid of overrides (gains, loop rate, ...) and returns one
verdict per cell, so a measured sweep map can be laid over it cell by cell
(``agreement``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hydrocli.analysis.linearize import (AnalysisError, continuous_eigenvalues, linearise, modes,
                                         operating_point)
from hydrocli.config import ConfigError, ExperimentConfig, validate_dict
from hydrocli.model.controllers.backstepping import controller_model
from hydrocli.config import load_config


def with_overrides(cfg: ExperimentConfig, values: dict[str, object]) -> ExperimentConfig:
    """``cfg`` with dotted-path values set (``controller.gains.k3``, ``rate``), re-validated."""
    raw = cfg.resolved()
    for path, value in values.items():
        node = raw
        keys = path.split(".")
        for key in keys[:-1]:
            if not isinstance(node.get(key), dict):
                raise AnalysisError(f"--sweep {path}: no such key in the config ({key!r})")
            node = node[key]
        if keys[-1] not in node and keys[0] != "plant":
            raise AnalysisError(f"--sweep {path}: no such key in the config ({keys[-1]!r}; allowed: "
                                f"{', '.join(sorted(node))})")
        node[keys[-1]] = value
    try:
        return validate_dict(raw, "<sweep cell>", check_files=False)
    except ConfigError as exc:
        raise AnalysisError(str(exc)) from None


@dataclass
class Prediction:
    spectral_radius: float
    stable: bool
    operating_point: dict[str, float]
    modes: list[tuple[float, float, complex]]   # continuous time: (wn, zeta, lambda)
    notes: list[str]
    T: float
    #: the SI unit of each operating-point value (the linearisation's state units)
    operating_units: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"T_s": self.T, "spectral_radius": self.spectral_radius,
                "stable": self.stable, "operating_point": self.operating_point,
                "operating_point_units": self.operating_units,
                "continuous_modes": [{"wn_rad_s": w, "zeta": z, "re": l.real, "im": l.imag}
                                     for w, z, l in self.modes],
                "linearised_with": self.notes}


def analyze(cfg: ExperimentConfig, continuous: bool = True) -> Prediction:
    s0 = operating_point(cfg)
    lin = linearise(cfg, s_guess=s0)
    if lin.residual > 1e-6:
        name, step, unit = lin.drift
        raise AnalysisError(f"no operating point found under the constant reference {lin.r0:g}: {name} runs away "
                            f"({step:+.3g} {unit} per tick at the nearest point found, {lin.T * 1e3:g} ms ticks; "
                            f"fixed-point residual {lin.residual:.3g}); the loop may have none")
    ms = modes(continuous_eigenvalues(cfg, s_guess=s0)) if continuous else []
    op = {n: float(v) for n, v in zip(lin.names, lin.s0) if n in ("x1", "x2", "PL", "x3", "xv", "x4", "u_rl")}
    if getattr(cfg.controller, "adaptation", None) is not None and "gamma_hat_u" in lin.names:
        # the estimate at which the loop stops adapting under the constant reference
        op["gamma_hat"] = float(lin.s0[lin.names.index("gamma_hat_u")])
        ad = cfg.controller.adaptation
        g = controller_model(cfg.controller, cfg.plant.parameters()).gamma
        for what, bound in (("gamma_min", ad.gamma_min * g), ("gamma_max", ad.gamma_max * g)):
            if abs(op["gamma_hat"] - bound) <= 1e-6 * bound:
                lin.notes.append(f"gamma_hat on its projection bound {what} = {bound:.4g} at the operating point: "
                                 "under the constant reference the adaptation drives it there (the tracking "
                                 "error does not vanish with the controller's model), and the projection holds it")
    rho = lin.spectral_radius
    unit = dict(zip(lin.names, lin.units))
    ops_units = {n: unit.get("gamma_hat_u" if n == "gamma_hat" else n, "") for n in op}
    return Prediction(rho, rho < 1.0, op, ms, lin.notes, lin.T, ops_units)


@dataclass
class MapCell:
    values: dict[str, float]
    spectral_radius: float
    verdict: str         # "stable" | "unstable" | "no operating point"


def _predict_cell(c: ExperimentConfig, good) -> tuple[float, str, object]:
    """(spectral radius, verdict, operating point) of one cell; ``good`` is the last operating
    point found, a start for a cell whose loop cannot relax."""
    lin = None
    for start in ("relax", "neighbour"):
        try:
            if start == "relax":
                lin = linearise(c, s_guess=operating_point(c))
            elif good is not None:
                lin = linearise(c, s_guess=good)
        except AnalysisError:
            lin = None
        if lin is not None and lin.residual <= 1e-6:
            break
    if lin is None or lin.residual > 1e-6:
        return float("nan"), "no operating point", good
    rho = lin.spectral_radius
    return rho, "stable" if rho < 1.0 else "unstable", lin.s0


def stability_map(cfg: ExperimentConfig, grid: dict[str, list[float]]) -> list[MapCell]:
    """The predicted verdict of every cell of the grid (outer product of the axes, in order)."""
    keys = list(grid)
    combos = [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]
    return predict_cells([(values, with_overrides(cfg, values)) for values in combos])


def predict_cells(cells: list[tuple[dict, ExperimentConfig]]) -> list[MapCell]:
    """The predicted verdict of each (values, config) cell, e.g. the points of a stored sweep."""
    out = []
    good = None
    for values, c in cells:
        rho, verdict, good = _predict_cell(c, good)
        out.append(MapCell(dict(values), rho, verdict))
    return out


#: a sweep point's class (hydrocli.sweep.manifest.verdict_class) as a stable/unstable verdict:
#: a loop that limit-cycles, saturates, hits a limit or diverges is not stable; a failed,
#: missing or interrupted point says nothing about stability
MEASURED_UNSTABLE = ("unstable", "limit_cycle", "saturated", "hit_limit", "diverged")


def measured_verdict(point_class: str) -> str | None:
    if point_class == "stable":
        return "stable"
    return "unstable" if point_class in MEASURED_UNSTABLE else None


def agreement(predicted: list[MapCell], measured: dict[tuple, str]) -> tuple[int, int]:
    """(cells that agree, cells compared) of a predicted map and a measured one given as
    {tuple of the cell's values in grid order: "stable" | "unstable"}."""
    hit = n = 0
    for cell in predicted:
        key = tuple(cell.values.values())
        if key in measured and cell.verdict in ("stable", "unstable"):
            n += 1
            hit += measured[key] == cell.verdict
    return hit, n


@dataclass
class SweepPrediction:
    """The linearised prediction of every point of a stored sweep, against its runs."""

    cells: dict[str, MapCell]                 # by the point's short key (the table's ``point``)
    compared: list[tuple[dict, str, MapCell]]  # (row, measured verdict, prediction) of comparable cells

    @property
    def agree(self) -> int:
        return sum(m == c.verdict for _, m, c in self.compared)

    @property
    def disagreements(self) -> list[tuple[dict, str, MapCell]]:
        return [(r, m, c) for r, m, c in self.compared if m != c.verdict]


def predict_sweep(doc: dict, rows: list[dict]) -> SweepPrediction:
    """Linearise every point of a stored sweep (``doc``: its sweep.json; each point's own
    overrides on its base config) and compare with the table ``rows`` (their ``verdict``
    class, ``measured_verdict``).  AnalysisError (one line) if a point's config cannot load."""

    cells = []
    for p in doc.get("points", []):
        try:
            cfg = load_config(Path(doc["config"]), list(p["overrides"]))
        except (ConfigError, OSError, KeyError) as exc:
            raise AnalysisError(f"sweep {doc.get('name', '?')}: point {p.get('key', '?')[:12]}: "
                                f"its config does not load ({exc})".splitlines()[0]) from None
        cells.append((p, cfg))
    predicted = predict_cells([(p["params"], cfg) for p, cfg in cells])
    by_key = {p["key"][:12]: c for (p, _), c in zip(cells, predicted)}
    compared = []
    for r in rows:
        c = by_key.get(r.get("point"))
        m = measured_verdict(str(r.get("verdict", "")))
        if c is not None and m is not None and c.verdict in ("stable", "unstable"):
            compared.append((r, m, c))
    return SweepPrediction(by_key, compared)


__all__ = ["analyze", "Prediction", "stability_map", "predict_cells", "measured_verdict", "predict_sweep", "SweepPrediction", "MapCell", "agreement", "with_overrides"]
