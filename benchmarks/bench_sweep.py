"""Throughput of a sweep on the local pool against the ideal; prints its figures.

    python benchmarks/bench_sweep.py [--points 48] [--workers N] [--rounds 3] [--config configs/...yaml]

1. Per point, in this process, warm (medians): validation (load_config, done in the
   parent for every point before the pool starts), build, the pure loop (engine.run_loop
   in memory), and the whole runner.execute with its parts timed inside it (metrics +
   verdict, storing, provenance), CPU time.
2. A sweep of ``--points`` ten-second detailed-plant points (the config with the seed
   varied, so every point is its own experiment and costs the same) on the local pool
   with one worker per core: pool start-up (until every worker is ready) apart, the
   steady-state rate between the first and the last result.
3. Efficiency against the issue's ideal, cores / pure loop time per point: in wall time
   (steady rate / ideal; on a shared machine this measures the other jobs too) and in CPU
   time (loop CPU / all the CPU a point costs, workers and parent together: the rate on
   free cores over the ideal), also against the loop's CPU as it ran in the workers
   (two busy cores slow each other's loop), and against whole execute (what the pool
   itself loses).  Per-point overhead = all CPU per point - loop CPU.
4. ``--rounds`` interleaved rounds: the pure loops of every point on all cores at once (the
   ideal, measured in the same minute as the sweep and with every core busy), then the
   sweep; the efficiency of each round and their median (the figure the README quotes: it
   is the one this VM's drift does not move).
No assertion: this machine is shared; the load average is printed alongside.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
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
    ap.add_argument("--points", type=int, default=48)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--config", default=str(ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"))
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of pure loops and the sweep (0: none)")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from hydrocli.judge import metrics  # first: it sets the BLAS threads
    from hydrocli.run import provenance, runner
    from hydrocli import storage
    from hydrocli.config import load_config
    from hydrocli.run.engine import run_loop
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
        run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit)
        loops.append(time.perf_counter() - t0)
        loops_cpu.append(time.process_time() - c0)
    t_loop, c_loop = statistics.median(loops), statistics.median(loops_cpu)
    # execute, with its parts timed inside it (CPU time of the thread that runs them)
    parts: dict[str, list[float]] = {"metrics + verdict": [], "storing": [], "provenance": []}
    acc = {k: 0.0 for k in parts}

    def timed(owner, attr, label):
        fn = getattr(owner, attr, None)
        if fn is None:  # (an older store without this step)
            return None

        def w(*a, **k):
            c0 = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                acc[label] += time.thread_time() - c0
        setattr(owner, attr, w)
        return fn

    orig = [(metrics, "judge", timed(metrics, "judge", "metrics + verdict")),
            (provenance, "attrs", timed(provenance, "attrs", "provenance"))]
    for cls, attr in ((storage.RunWriter, "_create"), (storage.RunWriter, "append"), (storage.RunWriter, "tail"),
                      (storage.RunWriter, "finish")):
        orig.append((cls, attr, timed(cls, attr, "storing")))
    ex_w, ex_c = [], []
    for _ in range(7):
        for k in acc:
            acc[k] = 0.0
        t0, c0 = time.perf_counter(), time.process_time()
        runner.execute(cfg, tmp / "exec")
        ex_w.append(time.perf_counter() - t0)
        ex_c.append(time.process_time() - c0)
        for k in acc:
            parts[k].append(acc[k])
    for owner, attr, fn in orig:
        if fn is not None:
            setattr(owner, attr, fn)
    t_exec, c_exec = statistics.median(ex_w), statistics.median(ex_c)
    c_parts = {k: statistics.median(v) for k, v in parts.items()}
    print(f"config {Path(args.config).name}: {cfg.duration:g} s at {cfg.rate:g} Hz, {cfg.plant.model} plant, "
          f"{cfg.controller.type}")
    print("per point, warm, in one process (median; CPU time unless said):")
    print(f"  {'validation (load_config)':<28} {1e3 * t_valid:8.1f} ms wall (in the parent, before the pool starts)")
    print(f"  {'build':<28} {1e3 * t_build:8.1f} ms wall")
    print(f"  {'pure loop (run_loop)':<28} {1e3 * c_loop:8.1f} ms CPU, {1e3 * t_loop:.1f} ms wall")
    print(f"  {'whole runner.execute':<28} {1e3 * c_exec:8.1f} ms CPU, {1e3 * t_exec:.1f} ms wall")
    print(f"  {'  beyond the loop':<28} {1e3 * (c_exec - c_loop):8.1f} ms CPU, of which:")
    for k, v in c_parts.items():
        print(f"  {'    ' + k:<28} {1e3 * v:8.1f} ms CPU")
    rest = c_exec - c_loop - sum(c_parts.values())
    print(f"  {'    the rest':<28} {1e3 * rest:8.1f} ms CPU (build, threads; negative: the streamed loop "
          "is cheaper than the in-memory one, which joins its rows)")

    n = args.workers
    spec = sspec.from_cli(Path(args.config), [f"seed=range(1000,{1000 + args.points})"], name="bench")
    t0 = time.perf_counter()
    spec.build()  # every point validated, keyed and its resolved YAML made, before the pool starts
    t_prep = (time.perf_counter() - t0) / args.points
    stamps: list[float] = []
    pool = LocalPool(n)
    r0s, r0c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    la0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    res = run_sweep(spec, tmp / "sweep", pool, on_progress=lambda i, tot, row: stamps.append(time.perf_counter())
                    if row else None, table_every=1.0)
    total = time.perf_counter() - t0
    r1s, r1c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_parent = (r1s.ru_utime + r1s.ru_stime) - (r0s.ru_utime + r0s.ru_stime)
    cpu_workers = (r1c.ru_utime + r1c.ru_stime) - (r0c.ru_utime + r0c.ru_stime)
    steady = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else float("nan")
    ideal_loop = n / t_loop
    ideal_exec = n / t_exec
    pts = len(stamps)
    print(f"sweep of {args.points} points on {n} workers (local pool):")
    print(f"  parent's preparation       {1e3 * t_prep:8.1f} ms per point (validate, key, resolved YAML; "
          f"{t_prep * args.points:.2f} s before the pool starts)")
    print(f"  pool start-up              {pool.startup_s:8.2f} s (fork until every worker is ready)")
    print(f"  first result after         {stamps[0] - t0:8.2f} s; all {pts} after {total:.2f} s")
    print("wall-time based (measures the other jobs too on a shared machine):")
    print(f"  steady-state rate          {steady:8.2f} points/s (first to last result)")
    print(f"  ideal, cores / pure loop   {ideal_loop:8.2f} points/s  -> efficiency {100 * steady / ideal_loop:5.1f} %")
    print(f"  ideal, cores / execute     {ideal_exec:8.2f} points/s  -> efficiency {100 * steady / ideal_exec:5.1f} %")
    journal = tmp / "sweep" / "sweeps" / "bench" / "journal.jsonl"
    rows = [json.loads(line) for line in journal.read_text().splitlines()]
    wall = sum(r["wall_s"] for r in rows)
    cpu = sum(r["cpu_s"] for r in rows)
    # from the first point's start (the first result minus its own time) to the last result
    span = stamps[-1] - (stamps[0] - rows[0]["wall_s"])
    busy = wall / (n * span)
    print(f"  workers busy               {100 * busy:8.1f} % of the sweep's span (dispatch loss)")
    print("CPU-time based (the steadier figure):")
    print(f"  CPU per point in run_point {1e3 * cpu / len(rows):8.1f} ms (execute + the journal row)")
    print(f"  CPU per point, workers     {1e3 * cpu_workers / pts:8.1f} ms (all their CPU: start-up, pipes, "
          "warm-up included)")
    sys_w = (r1c.ru_stime - r0c.ru_stime) / pts
    print(f"    of which system time     {1e3 * sys_w:8.1f} ms (page faults, the page cache of ~3 MB of new file "
          "per point, the writes)")
    print(f"  CPU per point, parent      {1e3 * cpu_parent / pts:8.1f} ms (dispatch, journal, tables; "
          "its own start-up included)")
    per = (cpu_workers + cpu_parent) / pts
    print(f"  per-point overhead         {1e3 * (per - c_loop):8.1f} ms CPU outside the loop "
          f"({1e3 * c_loop:.1f} ms loop)")
    print(f"  efficiency, loop CPU       {100 * c_loop / per:8.1f} %  = loop CPU / all CPU per point "
          "(the rate on free cores over the ideal)")
    print(f"  efficiency, execute CPU    {100 * c_exec / per:8.1f} %  (what the pool itself loses)")
    loop_w = sum(r.get("loop_cpu_s", 0.0) for r in rows) / len(rows)
    print(f"  loop CPU in the workers    {1e3 * loop_w:8.1f} ms per point (alone {1e3 * c_loop:.1f} ms: two busy "
          "cores slow each other)")
    print(f"  efficiency, workers' loop  {100 * loop_w / per:8.1f} %  = their loop CPU / all CPU per point "
          "(overhead only, contention apart)")
    print(f"  verdicts                   {res.counts}")
    print(f"load average {la0:.2f} before, {os.getloadavg()[0]:.2f} after, on {os.cpu_count()} cores")
    # (its runs, ~3 MB a point: left behind, they fill the page cache and slow the next pass)
    shutil.rmtree(tmp, ignore_errors=True)
    if args.rounds:
        interleaved(args, spec, n)


_POINTS: list = []  # the sweep's points, for the pure-loop workers (forked: they inherit them)


def _pure_loops(idx: list[int]) -> list[float]:
    """Loop CPU [s] of the points ``idx``, each built and run in memory (no storing, no metrics)."""
    from hydrocli.run import runner
    from hydrocli.run.engine import run_loop

    out = []
    for i in idx:
        cfg = _POINTS[i].cfg
        ex = runner.build(cfg)
        c0 = time.process_time()
        run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit)
        out.append(time.process_time() - c0)
    return out


def interleaved(args, spec, n: int) -> None:
    """Rounds of (the pure loops of every point on all cores at once, then the sweep itself): the
    ideal is measured beside the sweep, in the same minute and with every core busy as in the
    sweep, so the machine's drift (+-30 % from pass to pass on this VM) falls out of the ratio."""
    import multiprocessing as mp

    from hydrocli.sweep import spec as sspec
    from hydrocli.sweep.executors import LocalPool
    from hydrocli.sweep.run import run_sweep

    print(f"interleaved rounds ({args.rounds}): pure loops of the {args.points} points on {n} cores, then the sweep")
    effs = []
    for r in range(args.rounds):
        _POINTS[:] = spec.build()
        with mp.get_context("fork").Pool(n) as pool:
            loops = sorted(x for part in pool.map(_pure_loops, [list(range(i, len(_POINTS), n)) for i in range(n)])
                           for x in part)
        t_loop = statistics.median(loops)
        sp = sspec.from_cli(Path(args.config), [f"seed=range(1000,{1000 + args.points})"], name=f"bench{r}")
        sp.build()
        root = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
        stamps: list[float] = []
        try:
            run_sweep(sp, root, LocalPool(n), table_every=1.0,
                      on_progress=lambda i, tot, row: stamps.append(time.perf_counter()) if row else None)
        finally:
            shutil.rmtree(root, ignore_errors=True)
        steady = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        ideal = n / t_loop
        effs.append(steady / ideal)
        print(f"  round {r + 1}: pure loop {1e3 * t_loop:5.1f} ms CPU (all cores busy) -> ideal {ideal:5.1f} points/s; "
              f"sweep {steady:5.1f} points/s -> efficiency {100 * steady / ideal:5.1f} %")
    print(f"  efficiency over the rounds: median {100 * statistics.median(effs):.1f} % "
          f"(min {100 * min(effs):.1f}, max {100 * max(effs):.1f})")

if __name__ == "__main__":
    main()
