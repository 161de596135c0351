"""Per-tick cost on the virtual rig: compute time (I/O + controller) and lateness; prints its figures.

    python benchmarks/bench_rig.py [--config configs/rig_ch6_force_tracking_1hz_daq.yaml] [--duration 5]
                                   [--repeats 2] [--fifo/--no-fifo]

Runs the config's daq backend (driver virtual, a private rig process) through the real
engine loop and reports, over all ticks of each run:

* ``tick_compute`` p50 / p99 / max: from the start of tick k to its command written:
  read of the three inputs over the socket, controller step, write of the command;
* ``tick_lateness`` p50 / p99 / max and the overrun count;
* the two round trips alone (read + write on the socket), without the controller.

No assertion: this 2-core VM is shared and noisy; the figures go in the README.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def pct(v: np.ndarray) -> str:
    v = v[np.isfinite(v)]
    p50, p99 = np.percentile(v, [50, 99])
    return f"p50 {p50 * 1e6:8.1f} us   p99 {p99 * 1e6:8.1f} us   max {v.max() * 1e3:8.2f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "rig_ch6_force_tracking_1hz_daq.yaml"))
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--fifo", action=argparse.BooleanOptionalAction, default=None,
                    help="override backend.timing.realtime.sched_fifo (and lock_memory)")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from hydrocli.backends.drivers.virtual import VirtualDriver
    from hydrocli.config import load_config
    from hydrocli.run.engine import run_loop
    from hydrocli.run.runner import build

    ov = [f"duration={args.duration}"]
    if args.fifo is not None:
        ov += [f"backend.timing.realtime.sched_fifo={str(args.fifo).lower()}",
               f"backend.timing.realtime.lock_memory={str(args.fifo).lower()}"]
    cfg = load_config(args.config, ov)
    if cfg.backend.type != "daq":
        sys.exit(f"error: {args.config}: backend.type must be daq")
    print(f"{cfg.name}: {cfg.duration:g} s at {cfg.rate:g} Hz, controller {cfg.controller.type}, "
          f"sched_fifo {cfg.backend.timing.realtime.sched_fifo}")
    for rep in range(args.repeats):
        ex = build(cfg)
        res = run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit)
        a = ex.backend.run_attrs()
        comp, late = res.signal("tick_compute")[1:], res.signal("tick_lateness")[1:]  # tick 0: start-up
        print(f"run {rep + 1}: {res.status}, {res.ticks_done} ticks, {a['overruns']} overruns "
              f"(> {a['overrun_threshold_s'] * 1e3:g} ms), rt_sched_fifo: {a['rt_sched_fifo']}")
        print(f"  tick_compute   {pct(comp)}")
        print(f"  tick_lateness  {pct(late)}")
    drv = VirtualDriver(cfg)
    drv.open(cfg.T, "software")
    n = 5000
    rt = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        drv.read()
        drv.write(cfg.backend.safe_output)
        rt[i] = time.perf_counter() - t0
    drv.close()
    print(f"I/O alone (read 3 AI + write 1 AO over the socket), {n} times:  {pct(rt)}")


if __name__ == "__main__":
    main()
