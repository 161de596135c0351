"""Plant models (config ``plant.model``): ``reduced`` (eq. 2.3) and ``detailed`` (Fig. 2.4)."""

from hydrocli.plants import detailed, reduced

MODELS = {"reduced": 0, "detailed": 1}


def pack(model: str, params, valve: str = "second_order", spring: str = "linear"):
    """Parameter vector for the model's kernels."""
    if model == "detailed":
        return detailed.pack(params, valve, spring)
    return reduced.pack(params)


__all__ = ["MODELS", "pack", "detailed", "reduced"]
