"""Cost of continuous controller timing against the sampled loop; prints its figures.

    python benchmarks/bench_timing.py [--repeats 5]

Both runs use the same config (default ``configs/sim_ch6_force_tracking_1hz.yaml``: detailed
plant, 1 kHz, 10 RK4 substeps, adaptive backstepping), once with ``controller.timing:
continuous`` (the law at each of the 40 RK4 stages per tick, filters and gamma_hat
integrated with the plant) and once with ``sampled`` (the law once per tick, u held).  Wall
time and process CPU time per simulated second, warm (kernels compiled and cached), median
over interleaved repeats, through the real engine loop.  The target: continuous <= 2x sampled.  No assertion: this
machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--config", default=str(ROOT / "configs" / "sim_ch6_force_tracking_1hz.yaml"))
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--substeps", type=int, default=10, help="RK4 substeps per tick, the same for both")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from hydrocli.config import load_config
    from hydrocli.run.engine import run_loop
    from hydrocli.run.runner import build

    cfgs, per, cpu = {}, {"sampled": [], "continuous": []}, {"sampled": [], "continuous": []}
    for timing in per:
        cfg = load_config(args.config, [f"controller.timing={timing}", f"duration={args.duration}",
                                        f"substeps={args.substeps}"])
        ex = build(cfg)  # warm-up: compile or load every kernel
        run_loop(ex.backend, ex.controller, ex.reference_at, 50, cfg.T, cfg.command_limit, ex.ref_unit)
        cfgs[timing] = cfg
    for _ in range(args.repeats):  # interleaved, so both timings see the same machine load
        for timing, cfg in cfgs.items():
            ex = build(cfg)
            t0, c0 = time.perf_counter(), time.process_time()
            run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit)
            per[timing].append((time.perf_counter() - t0) / cfg.duration)
            cpu[timing].append((time.process_time() - c0) / cfg.duration)
    print(f"config: {args.config}  ({args.duration:g} s simulated, {args.substeps} substeps, {args.repeats} repeats)")
    for timing in per:
        print(f"{timing + ' timing:':<20}{1e3 * statistics.median(per[timing]):7.2f} ms wall, "
              f"{1e3 * statistics.median(cpu[timing]):7.2f} ms CPU per simulated second "
              f"(min wall {1e3 * min(per[timing]):.2f})")
    rw = statistics.median(per["continuous"]) / statistics.median(per["sampled"])
    rc = statistics.median(cpu["continuous"]) / statistics.median(cpu["sampled"])
    print(f"ratio continuous/sampled: {rw:.2f} wall, {rc:.2f} CPU (target <= 2)")


if __name__ == "__main__":
    main()
