"""From a validated config to a stored run: the loop engine, the run pipeline, its process life cycle and provenance."""
