"""Plant models (config ``plant.model``): ``reduced`` (eq. 2.3) and ``detailed`` (Fig. 2.4).

Each is a module with the same kernels (hydrocli.model.plants.integrator.KERNELS) over its own
parameter layout ``P`` and flag layout ``F``; ``PLANTS`` maps the config name to the module.
"""

from hydrocli.model.plants import detailed, reduced
from hydrocli.model.plants.integrator import PLANTS


def pack(model: str, params, valve: str = "second_order", spring: str = "linear"):
    """(parameter vector, option flags) for the kernels of the plant named ``model``."""
    return PLANTS[model].pack(params, valve, spring)


__all__ = ["PLANTS", "pack", "detailed", "reduced"]
