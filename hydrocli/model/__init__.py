"""The model's parts: parameters, plants, controllers, estimators, sensors, references, and their compiled-kernel contract."""
