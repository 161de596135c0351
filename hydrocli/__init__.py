"""hydroservo: a fixed-rate experiment runner for electro-hydraulic servo control.

The model, parameters and discretisation follow ``shared/spec/MODEL.md`` (after
R. Liu, *Nonlinear Control of Electro-Hydraulic Servosystems*, UIUC 1998).
"""

__version__ = "0.1.0"

import os as _os

# one BLAS thread: the package's linear algebra is small (a 10 000 x 12 least-squares fit in the
# verdict), where OpenBLAS's thread pool costs 60 ms instead of 1 ms on this 2-core machine, and
# a sweep's workers already fill the cores (only when numpy is not imported yet; a user's own
# setting wins)
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


# key numba's cache of each kernel module by its source and the sources it imports, so an edit
# recompiles only what it can change and a stale kernel is impossible (hydrocli.core.kernels;
# importing it imports nothing of numba)
from hydrocli.core.kernels import setup_cache as _setup_cache  # noqa: E402

_setup_cache(__version__)
