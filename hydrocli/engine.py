"""The fixed-rate loop (MODEL.md §3): the one place where time advances.

Tick k at t_k = k*T:
  1. sample the sensors at t_k, log the backend's row k  backend.sample(k)
  2.-4. estimators, reference r(t_k), command u_k       controller.step(k, y, r_k, r'_k)
        u_k is clipped to +/- command_limit [V]
  5. log row k                                          u_k (internals: in step)
  6. hold u_k while the plant goes to t_{k+1}           backend.apply(u_k); backend.advance()

The controller never reads a clock: model time comes from k.  The loop does not
know which backend it drives.  A fault (non-finite command, a backend fault)
ends the run as ``failed`` with a one-line reason; Ctrl-C ends it as
``interrupted``; both keep the rows logged so far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from hydrocli.backends import BackendFault

COMPLETE, FAILED, INTERRUPTED = "complete", "failed", "interrupted"


@dataclass
class LoopResult:
    names: list[str]
    units: list[str]
    descriptions: list[str]
    data: np.ndarray            # (ticks_done, n_signals)
    status: str
    reason: str = ""
    ticks_done: int = 0

    def signal(self, name: str) -> np.ndarray:
        return self.data[:, self.names.index(name)]

    def as_dict(self) -> dict[str, np.ndarray]:
        return {n: self.data[:, i] for i, n in enumerate(self.names)}


def run_loop(backend, controller, r: np.ndarray, r_dot: np.ndarray, T: float,
             command_limit: float, ref_unit: str,
             progress: Callable[[int], None] | None = None, progress_every: int = 500) -> LoopResult:
    """Run len(r) ticks of period T [s]; returns every logged signal."""
    n = int(r.shape[0])
    b_sig = tuple(backend.signals)
    c_sig = tuple(controller.signals)
    specs = ((("t", "s", "model time t_k = k*T"),) + b_sig
             + (("reference", ref_unit, "r(t_k)"), ("reference_rate", ref_unit + "/s", "r'(t_k)"),
                ("command", "V", "u_k: controller output, clipped, held over the period"))
             + c_sig)
    # each part logs into its own preallocated block, row k per tick (no allocation in the loop)
    b_log = backend.begin(n)
    c_log = controller.begin(n)
    u_log = np.full(n, np.nan)
    # the hot loop touches only locals and Python floats (numpy scalar indexing and
    # attribute lookups would cost more than the plant itself)
    sample, step, apply, advance = backend.sample, controller.step, backend.apply, backend.advance
    r_list, rd_list = r.tolist(), r_dot.tolist()
    lim = float(command_limit)
    status, reason, k = COMPLETE, "", 0
    try:
        controller.init(sample(0))
        for k in range(n):
            y = sample(k)
            u = step(k, y, r_list[k], rd_list[k])
            if not math.isfinite(u):
                u_log[k] = u
                status, reason = FAILED, f"controller returned a non-finite command at t = {k * T:.4f} s"
                k += 1
                break
            u = lim if u > lim else (-lim if u < -lim else u)
            u_log[k] = u
            apply(u)
            fault = advance()
            if fault is not None:
                status, reason = FAILED, f"{fault} at t = {(k + 1) * T:.4f} s"
                k += 1
                break
            if progress is not None and k % progress_every == 0:
                progress(k)
        else:
            k = n
    except KeyboardInterrupt:
        status, reason = INTERRUPTED, f"interrupted by the user at t = {k * T:.4f} s"
    except BackendFault as exc:
        # issue 6 (rig half), minimal: a fault raised inside tick k (a safety limit, the device lost,
        # an overrun stop) ends the run as failed, keeping rows 0..k-1 (the engine helper owns the rest)
        status, reason = FAILED, str(exc)
    finally:
        backend.stop()
    if progress is not None:
        try:
            progress(k)
        except KeyboardInterrupt:
            status, reason = INTERRUPTED, reason or f"interrupted by the user at t = {k * T:.4f} s"
    t = np.arange(k) * T
    L = np.column_stack([t, b_log[:k], r[:k], r_dot[:k], u_log[:k], c_log[:k]]) if k else \
        np.zeros((0, len(specs)))
    return LoopResult(
        names=[s[0] for s in specs], units=[s[1] for s in specs],
        descriptions=[s[2] for s in specs], data=L, status=status, reason=reason, ticks_done=k,
    )
