"""Plant models (config ``plant.model``): ``reduced`` (eq. 2.3) and ``detailed`` (Fig. 2.4)."""

from hydrocli.model.plants import detailed, reduced
from hydrocli.model.plants.integrator import DETAILED, REDUCED

#: config plant.model -> the integrator's model code
MODELS = {"reduced": REDUCED, "detailed": DETAILED}


def pack(model: str, params, valve: str = "second_order", spring: str = "linear"):
    """Parameter vector for the model's kernels."""
    if model == "detailed":
        return detailed.pack(params, valve, spring)
    return reduced.pack(params)


__all__ = ["MODELS", "pack", "detailed", "reduced"]
