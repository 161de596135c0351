"""hydroservo: a fixed-rate experiment runner for electro-hydraulic servo control.

The model, parameters and discretisation follow ``shared/spec/MODEL.md`` (after
R. Liu, *Nonlinear Control of Electro-Hydraulic Servosystems*, UIUC 1998).
"""

__version__ = "0.1.0"


def _numba_cache() -> None:
    """Key numba's cache of each kernel module by its source and the sources it imports, so an
    edit recompiles only what it can change and a stale kernel is impossible (hydrocli.kernels)."""
    from hydrocli.kernels import setup_cache

    setup_cache(__version__)


_numba_cache()
