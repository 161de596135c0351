"""Throughput of a sweep on the local pool against the ideal; prints its figures.

    python benchmarks/bench_sweep.py [--points 32] [--workers N] [--config configs/rig_ch4_pressure_tracking.yaml]

1. Per point, in this process, warm (medians over 5): validation (load_config),
   build, the pure loop (engine.run_loop), metrics, storing (store.write_run), and
   the whole runner.execute.
2. A sweep of ``--points`` ten-second detailed-plant points (the config with the
   seed varied, so every point is its own experiment and costs the same) on the local
   pool with one worker per core: pool start-up (until every worker is ready) apart,
   the steady-state rate between the first and the last result.
3. Efficiency = steady-state rate / ideal rate, the ideal being cores / pure loop time
   per point (the issue's definition), and also against cores / whole-execute time per
   point (what the pool itself loses: dispatch, journal, tables).  Both again in CPU
   time: on a shared machine wall times mostly measure the other jobs; CPU time per
   point and the workers' busy fraction do not.
No assertion: this machine is shared; the load average is printed alongside.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _median(f, n=5, clock=time.perf_counter) -> float:
    ts = []
    for _ in range(n):
        t0 = clock()
        f()
        ts.append(clock() - t0)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=32)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--config", default=str(ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"))
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from hydrocli import metrics, runner, store
    from hydrocli.config import load_config
    from hydrocli.engine import run_loop
    from hydrocli.params import PlantParams
    from hydrocli.sweep import spec as sspec
    from hydrocli.sweep.executors import LocalPool
    from hydrocli.sweep.run import run_sweep

    cfg = load_config(args.config)
    runner.simulate(cfg)  # warm: kernels loaded
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    t_valid = _median(lambda: load_config(args.config, ["seed=3"]))
    t_build = _median(lambda: runner.build(cfg))
    exs = [runner.build(cfg) for _ in range(5)]
    loops, loops_cpu = [], []
    for ex in exs:
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_loop(ex.backend, ex.controller, ex.r, ex.r_dot, cfg.T, cfg.command_limit, ex.ref_unit)
        loops.append(time.perf_counter() - t0)
        loops_cpu.append(time.process_time() - c0)
    t_loop, c_loop = statistics.median(loops), statistics.median(loops_cpu)
    sig = res.as_dict()
    t_metrics = _median(lambda: metrics.evaluate(sig, cfg))
    mets, _ = metrics.evaluate(sig, cfg)
    signals = [(n, res.data[:, i], res.units[i], res.descriptions[i]) for i, n in enumerate(res.names)]
    P = cfg.plant.parameters()
    pp = {n: (getattr(P, n), PlantParams.describe(n)) for n in PlantParams.names()}
    attrs = {"status": "complete", "rate_Hz": cfg.rate, "config": cfg.resolved_yaml()}

    def write():
        d = tmp / f"w{time.perf_counter_ns()}"
        d.mkdir()
        store.write_run(d, attrs, signals, mets, pp)

    t_store = _median(write)
    t_exec = _median(lambda: runner.execute(cfg, tmp / "exec"))
    c_exec = _median(lambda: runner.execute(cfg, tmp / "exec"), clock=time.process_time)
    print(f"config {Path(args.config).name}: {cfg.duration:g} s at {cfg.rate:g} Hz, {cfg.plant.model} plant, "
          f"{cfg.controller.type}")
    print("per point, warm, in one process (median of 5):")
    for name, t in (("validation (load_config)", t_valid), ("build", t_build), ("pure loop (run_loop)", t_loop),
                    ("metrics", t_metrics), ("storing (write_run)", t_store), ("whole runner.execute", t_exec)):
        print(f"  {name:<26} {1e3 * t:8.1f} ms wall")
    print(f"  {'pure loop, CPU time':<26} {1e3 * c_loop:8.1f} ms; whole execute {1e3 * c_exec:.1f} ms CPU")

    n = args.workers
    spec = sspec.from_cli(Path(args.config), [f"seed=range(1000,{1000 + args.points})"], name="bench")
    spec.build()
    stamps: list[float] = []
    pool = LocalPool(n)
    t0 = time.perf_counter()
    res = run_sweep(spec, tmp / "sweep", pool, on_progress=lambda i, tot, row: stamps.append(time.perf_counter())
                    if row else None, table_every=1.0)
    total = time.perf_counter() - t0
    steady = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else float("nan")
    ideal_loop = n / t_loop
    ideal_exec = n / t_exec
    print(f"sweep of {args.points} points on {n} workers (local pool):")
    print(f"  pool start-up              {pool.startup_s:8.2f} s (until every worker is ready; "
          "kernels load with its first point)")
    print(f"  first result after         {stamps[0] - t0:8.2f} s; all {len(stamps)} after {total:.2f} s")
    print(f"  steady-state rate          {steady:8.2f} points/s")
    print(f"  ideal, cores / pure loop   {ideal_loop:8.2f} points/s  -> efficiency {100 * steady / ideal_loop:5.1f} %")
    print(f"  ideal, cores / execute     {ideal_exec:8.2f} points/s  -> efficiency {100 * steady / ideal_exec:5.1f} %")
    journal = tmp / "sweep" / "sweeps" / "bench" / "journal.jsonl"
    rows = [json.loads(line) for line in journal.read_text().splitlines()]
    wall = sum(r["wall_s"] for r in rows)
    cpu = sum(r["cpu_s"] for r in rows)
    # from the first point's start (the first result minus its own time) to the last result
    span = stamps[-1] - (stamps[0] - rows[0]["wall_s"])
    print(f"  workers busy               {100 * wall / (n * span):8.1f} % of the sweep's span (dispatch loss)")
    print(f"  per point in a worker      {1e3 * wall / len(rows):8.1f} ms wall, {1e3 * cpu / len(rows):.1f} ms CPU "
          f"(alone: {1e3 * t_exec:.1f} ms wall; wall > CPU means the cores were shared)")
    busy = wall / (n * span)
    print("the same, in CPU time (robust when other jobs share the cores):")
    print(f"  rate with free cores       {n * busy / (cpu / len(rows)):8.2f} points/s = cores x busy / CPU per point")
    print(f"  ideal, cores / loop CPU    {n / c_loop:8.2f} points/s  -> efficiency "
          f"{100 * busy * c_loop / (cpu / len(rows)):5.1f} %")
    print(f"  ideal, cores / execute CPU {n / c_exec:8.2f} points/s  -> efficiency "
          f"{100 * busy * c_exec / (cpu / len(rows)):5.1f} %")
    print(f"  verdicts                   {res.counts}")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
