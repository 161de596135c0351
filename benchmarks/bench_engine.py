"""Speed of the hot loop and of a whole ``hydroservo run``; prints its figures.

    python benchmarks/bench_engine.py [--repeats 5]

1. wall time per simulated second: detailed plant, 1 kHz, 10 RK4 substeps, warm
   (kernels compiled and cached), through the real engine loop with the
   open-loop controller and its estimator chain (target <= 5 ms), with its compiled
   tick (the default) and with the interpreter's (``tick="python"``);
   benchmarks/bench_tick.py compares both with a hand-written compiled loop;
2. the same for the plant integration alone (backend.advance), to show what the
   Python-level loop costs on top;
3. the whole CLI: ``hydroservo run configs/ch2_open_loop_sine.yaml`` (10 s) in a
   fresh process, start-up included (target < 3 s).
Timings are medians over the repeats; no assertion, this machine is noisy.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--config", default=str(ROOT / "configs" / "ch2_open_loop_sine.yaml"))
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from hydrocli.config import load_config
    from hydrocli.run.engine import run_loop
    from hydrocli.run.runner import build

    cfg = load_config(args.config)
    sim_s = cfg.duration
    build(cfg)  # warm-up: compile or load every kernel
    ex = build(cfg)
    run_loop(ex.backend, ex.controller, ex.reference_at, 10, cfg.T, cfg.command_limit, ex.ref_unit)

    loop, py_loop, adv = [], [], []
    for _ in range(args.repeats):
        for tick, out in (("auto", loop), ("python", py_loop)):
            ex = build(cfg)
            t0 = time.perf_counter()
            run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit,
                     tick=tick)
            out.append((time.perf_counter() - t0) / sim_s)
        ex = build(cfg)
        b = ex.backend
        r = ex.reference_at(np.arange(cfg.n_ticks) * cfg.T)[0].tolist()
        t0 = time.perf_counter()
        for k in range(cfg.n_ticks):
            b.apply(r[k])
            b.advance()
        adv.append((time.perf_counter() - t0) / sim_s)

    cli = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(max(3, args.repeats // 2)):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "hydrocli", "run", args.config, "--runs-dir", tmp, "--json"],
                           check=True, capture_output=True, cwd=ROOT)
            cli.append(time.perf_counter() - t0)

    print(f"config: {args.config}  ({cfg.plant.model} plant, {cfg.rate:g} Hz, {cfg.substeps} substeps, "
          f"{sim_s:g} s simulated)")
    print(f"engine loop, warm:        {1e3 * statistics.median(loop):7.2f} ms per simulated second "
          f"(min {1e3 * min(loop):.2f}; target <= 5; compiled tick)")
    print(f"  with the Python tick:   {1e3 * statistics.median(py_loop):7.2f} ms per simulated second "
          f"(min {1e3 * min(py_loop):.2f})")
    print(f"plant advance only:       {1e3 * statistics.median(adv):7.2f} ms per simulated second")
    print(f"whole 'hydroservo run':   {statistics.median(cli):7.2f} s for {sim_s:g} s simulated, start-up "
          f"included (min {min(cli):.2f}; target < 3)")


if __name__ == "__main__":
    main()
