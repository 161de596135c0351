"""Predicted stability of an experiment and a predicted stability map over a grid.

``analyze(cfg)`` linearises the loop (hydrocli.analysis.linearize) and reports the
continuous-time modes and the sampled loop's spectral radius.  ``stability_map(cfg, grid)``
does it for every cell of a grid of overrides (gains, loop rate, ...) and returns one
verdict per cell, so a measured sweep map can be laid over it cell by cell
(``agreement``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from hydrocli.analysis.linearize import (AnalysisError, continuous_eigenvalues, linearise, modes,
                                         operating_point)
from hydrocli.config import ConfigError, ExperimentConfig, validate_dict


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

    def as_dict(self) -> dict:
        return {"T_s": self.T, "spectral_radius": self.spectral_radius,
                "stable": self.stable, "operating_point": self.operating_point,
                "continuous_modes": [{"wn_rad_s": w, "zeta": z, "re": l.real, "im": l.imag}
                                     for w, z, l in self.modes],
                "linearised_with": self.notes}


def analyze(cfg: ExperimentConfig, continuous: bool = True) -> Prediction:
    s0 = operating_point(cfg)
    lin = linearise(cfg, s_guess=s0)
    if lin.residual > 1e-6:
        raise AnalysisError(f"no operating point found under the constant reference {lin.r0:g} "
                            f"(fixed-point residual {lin.residual:.3g}); the loop may have none")
    ms = modes(continuous_eigenvalues(cfg, s_guess=s0)) if continuous else []
    op = {n: float(v) for n, v in zip(lin.names, lin.s0) if n in ("x1", "x2", "PL", "x3", "xv", "x4", "u_rl")}
    rho = lin.spectral_radius
    return Prediction(rho, rho < 1.0, op, ms, lin.notes, lin.T)


@dataclass
class MapCell:
    values: dict[str, float]
    spectral_radius: float
    verdict: str         # "stable" | "unstable" | "no operating point"


def stability_map(cfg: ExperimentConfig, grid: dict[str, list[float]]) -> list[MapCell]:
    """The predicted verdict of every cell of the grid (outer product of the axes, in order)."""
    keys = list(grid)
    cells = []
    good = None   # the last operating point found: a start for cells whose loop cannot relax
    for combo in itertools.product(*(grid[k] for k in keys)):
        values = dict(zip(keys, combo))
        c = with_overrides(cfg, values)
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
            cells.append(MapCell(values, float("nan"), "no operating point"))
            continue
        good = lin.s0
        rho = lin.spectral_radius
        cells.append(MapCell(values, rho, "stable" if rho < 1.0 else "unstable"))
    return cells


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


def parse_sweep(text: str) -> tuple[str, list[float]]:
    """``controller.gains.k3=100,200,500`` or ``rate=500:5000:10`` (start:stop:count, log-spaced
    when both ends are positive and span more than a decade, else linear)."""
    if "=" not in text:
        raise AnalysisError(f"--sweep {text!r}: expected KEY=V1,V2,... or KEY=START:STOP:COUNT")
    key, _, spec = text.partition("=")
    try:
        if ":" in spec:
            a, b, n = spec.split(":")
            a, b, n = float(a), float(b), int(n)
            if n < 2:
                raise ValueError
            if a > 0 and b > 0 and max(a, b) / min(a, b) > 10:
                vals = np.geomspace(a, b, n)
            else:
                vals = np.linspace(a, b, n)
            return key.strip(), [float(v) for v in vals]
        vals = [float(v) for v in spec.split(",") if v.strip()]
        if not vals:
            raise ValueError
        return key.strip(), vals
    except ValueError:
        raise AnalysisError(f"--sweep {text!r}: expected KEY=V1,V2,... or KEY=START:STOP:COUNT "
                            "(COUNT >= 2)") from None


__all__ = ["analyze", "Prediction", "stability_map", "MapCell", "agreement", "with_overrides", "parse_sweep"]
