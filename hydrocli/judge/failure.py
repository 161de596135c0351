"""A failed run's class from its reason: ``diverged`` when the loop diverged, else ``failed``.

One rule for the verdict (hydrocli.judge.verdict) and for a stored run that has no verdict
attribute (hydrocli.sweep.manifest.verdict_class).  Imports nothing: a sweep's tables use it
without numpy.
"""

from __future__ import annotations

#: how the reason of a failed run starts when the loop diverged: the plant's bounds and
#: non-finite state (hydrocli.backends.sim), a non-finite command (hydrocli.run.engine), a
#: rig's safety limit (hydrocli.backends.daq)
DIVERGENCE = ("diverged", "controller returned a non-finite command", "safety:")


def failure(reason: str) -> str:
    """The verdict of a failed run: ``diverged`` if its reason is a divergence, else ``failed``."""
    return "diverged" if reason.startswith(DIVERGENCE) else "failed"


__all__ = ["DIVERGENCE", "failure"]
