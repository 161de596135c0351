"""Controllers, registered by name (config ``controller.type``)."""

from hydrocli.model.controllers import backstepping, open_loop, position_p  # noqa: F401  (registration)
from hydrocli.model.controllers.base import REGISTRY, Controller

__all__ = ["REGISTRY", "Controller"]
