"""Commissioning a rig from data (``hydroservo commission``): excite the plant within the
rig's limits, identify its model, map the stability of the sampled loop over the settings,
choose them with a stated margin, prove them on the rig, record it all in one folder.

    pipeline   the six stages and the commissioning's folder (``commission``)
    configs    the commissioned config and its model twin in simulation
    search     the linearised map, the coarse sweep, the margin and the choice
    report     report.md and its figures
"""

from hydrocli.commission.pipeline import FOLDER, STAGES, Options, commission
from hydrocli.commission.search import CommissionError, Grid

__all__ = ["commission", "Options", "Grid", "CommissionError", "FOLDER", "STAGES"]
