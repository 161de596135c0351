"""Sweeps at scale against the ideal measured in the same run; prints its figures.

    python benchmarks/bench_sweep.py [--points 1000] [--workers 2] [--config configs/...yaml]
                                     [--skip-scaling | --only-scaling] [--scaling-points 200]
                                     [--rounds 1] [--first 1000,10000,100000]

1. The ideal: the pure loop (engine.run_loop in memory, no storing, no metrics) of sample
   points on every core at once, CPU time per point; ideal wall time = points x that / cores.
2. The whole command: ``hydroservo sweep CONFIG seed=range(...) -j N`` as a user types it
   (a fresh process: start-up, preparation and the final table included), ``--points``
   ten-second points of the default keep policy; its wall time against the ideal, and the
   steady state (the rate between the first and the last result, from the journal's
   stamps) against the ideal rate.  Parent and worker CPU per point beside the loop's.
   The command runs with the package's bytecode cached (an installed package's, whatever
   PYTHONDONTWRITEBYTECODE says here).  With ``--rounds R``: the median and the range of the
   rounds' shares.  Beside it, the share against the loop CPU the sweep's own workers measured
   (the journal's ``loop_cpu_s``): the same loop in the same minutes, which the machine's drift
   between the ideal's runs and the command does not move.
3. Disk per point for each keep policy (none, preview, all) on a small sweep of the same
   points, stable ones; none is also given from the whole command's sweep.
4. Resume: the whole command's sweep with its last 10 % of rows lost (as after a kill),
   beside 500 unrelated runs in the runs folder (hard links to one run file); the resume's
   wall time against the time of the points it had left at the steady rate, and against a
   new sweep of just those points (what starting any sweep costs).
5. Regeneration: random points of the sweep run again (``sweep regenerate``): equal checksums;
   and the same points by ``hydroservo run CONFIG OVERRIDES`` in a fresh process: equal too.
6. The first result of sweeps of 1,000, 10,000 and 100,000 points (``--first``; each command
   interrupted once it has one), beside the CPU time that making every point of it takes in
   one process (what the first point would wait for if every point were made first).
7. Scaling: points per second on 1 and 2 local workers and on a Dask LocalCluster of 2, 4 and 8
   single-threaded worker processes (BLAS and numba threads pinned to one), the overhead per
   point (all CPU per point less the loop's); Dask's 2 workers both with a task per point and
   with the executor's bundles of points, side by side.
No assertion: the machine is shared; the load average (``uptime``) is printed beside each part.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PIN = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


def load() -> str:
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


_CFGS: list = []


def _pure(idx: list[int]) -> list[float]:
    from hydrocli.run import runner
    from hydrocli.run.engine import run_loop

    out = []
    for i in idx:
        cfg = _CFGS[i]
        ex = runner.build(cfg)
        c0 = time.process_time()
        run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit)
        out.append(time.process_time() - c0)
    return out


def pure_loop(config: Path, n_workers: int, samples: int) -> float:
    """Median loop CPU [s] of ``samples`` points, run on every core at once (forked workers)."""
    from hydrocli.config import load_config
    from hydrocli.run import runner

    _CFGS[:] = [load_config(config, [f"seed={1000 + i}"]) for i in range(samples)]
    runner.simulate(_CFGS[0])  # kernels loaded before the fork
    with mp.get_context("fork").Pool(n_workers) as pool:
        parts = pool.map(_pure, [list(range(i, samples, n_workers)) for i in range(n_workers)])
    return statistics.median(x for p in parts for x in p)


def stamps(journal: Path) -> list[float]:
    out = []
    for line in journal.read_text().splitlines():
        try:
            out.append(datetime.fromisoformat(json.loads(line)["finished"].replace("Z", "+00:00")).timestamp())
        except (ValueError, KeyError):
            continue
    return sorted(out)


def du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def command(config: Path, points: int, workers: int, runs: Path, name: str, keep: str | None = None,
            seed0: int = 1000) -> tuple[float, dict, float]:
    """(wall time, the --json summary, children's CPU) of one whole ``hydroservo sweep`` command."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), **PIN)
    # the package's bytecode cached, as an installed package has it (pip compiles it): a
    # PYTHONDONTWRITEBYTECODE in the caller's environment would have every command compile
    # the whole package again before its first point (about 0.1 s, one core)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    args = [sys.executable, "-m", "hydrocli", "sweep", str(config), f"seed=range({seed0},{seed0 + points})",
            "-j", str(workers), "--runs-dir", str(runs), "--name", name, "--json"] + (["--keep", keep] if keep else [])
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0, e0 = time.perf_counter(), time.time()
    p = subprocess.run(args, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode not in (0, 3):
        raise SystemExit(f"the sweep failed ({p.returncode}): {p.stderr[-2000:]}")
    out = json.loads(p.stdout)
    out["_epoch"] = (e0, e0 + wall)  # (the command's start and end, wall clock: against the journal's stamps)
    return wall, out, (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)


def same_as_hydroservo_run(config: Path, runs: Path, got) -> bool:
    """Whether ``hydroservo run CONFIG OVERRIDES`` (a fresh process) of a regenerated point's
    overrides gives the signals the sweep recorded for it (the same checksum algorithm)."""
    from hydrocli import storage
    from hydrocli.sweep import policy
    from hydrocli.sweep.run import find, point_of

    point = point_of(find(runs, "whole").read_spec(), got.key[:12])
    alone = runs.parent / "alone"
    env = dict(os.environ, PYTHONPATH=str(ROOT), **PIN)
    p = subprocess.run([sys.executable, "-m", "hydrocli", "run", str(config), *point["overrides"],
                        "--runs-dir", str(alone), "--json"], env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"hydroservo run failed ({p.returncode}): {p.stderr[-2000:]}")
    path = Path(json.loads(p.stdout)["path"])
    return policy.signals_hash(storage.load_signals(path)[0], policy.algorithm_of(got.recorded)) == got.recorded


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "rig_ch4_pressure_tracking.yaml")
    ap.add_argument("--samples", type=int, default=40, help="points whose pure loop gives the ideal")
    ap.add_argument("--scaling-points", type=int, default=200)
    ap.add_argument("--skip-scaling", action="store_true")
    ap.add_argument("--only-scaling", action="store_true")
    ap.add_argument("--rounds", type=int, default=1, help="whole commands, each between two ideals")
    ap.add_argument("--first", default="1000,10000,100000",
                    help="point counts whose first result is timed (comma-separated; '' to skip)")
    args = ap.parse_args()
    os.environ.update(PIN)
    sys.path.insert(0, str(ROOT))
    n, N = args.workers, args.points
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    print(f"{os.cpu_count()} cores; {load()}")
    try:
        if args.only_scaling:
            scaling(args, tmp)
            return
        # 1 + 2: the ideal, the whole command, the ideal again (its median: the machine drifts);
        # --rounds R repeats the pair on fresh runs folders (the last one is reported in full,
        # the median and range of the rounds' shares beside it: the machine drifts by more than
        # the figure's distance from its target within minutes)
        shares = []
        for rnd in range(args.rounds):
            loop_a = pure_loop(args.config, n, args.samples)
            runs = tmp / f"whole{rnd}"
            l0 = load()
            wall, summary, cpu = command(args.config, N, n, runs, "whole")
            loop_b = pure_loop(args.config, n, args.samples)
            loop = statistics.median([loop_a, loop_b])
            shares.append(N * loop / n / wall)
            if args.rounds > 1:
                print(f"  round {rnd + 1}: whole command {wall:6.2f} s against the ideal {N * loop / n:5.2f} s "
                      f"({1e3 * loop:.1f} ms loop): {100 * N * loop / n / wall:5.1f} %; {l0}")
        ideal = N * loop / n
        st = stamps(runs / "sweeps" / "whole" / "journal.jsonl")
        steady = (len(st) - 1) / (st[-1] - st[0])
        rows = [json.loads(x) for x in (runs / "sweeps" / "whole" / "journal.jsonl").read_text().splitlines()]
        loop_w = statistics.median(r["loop_cpu_s"] for r in rows)
        cpu_w = statistics.median(r["cpu_s"] for r in rows)
        print(f"\nwhole command: hydroservo sweep {args.config.name} seed=range(...) -j {n}: {N} points of "
              f"{summary['counts']}; {load()}")
        print(f"  pure loop, all cores busy   {1e3 * loop:7.1f} ms CPU per point (before {1e3 * loop_a:.1f}, "
              f"after {1e3 * loop_b:.1f})")
        print(f"  ideal                       {ideal:7.2f} s   = {N} x {1e3 * loop:.1f} ms / {n} cores")
        print(f"  whole command               {wall:7.2f} s   -> {100 * ideal / wall:5.1f} % of the ideal")
        if len(shares) > 1:
            print(f"  over the {len(shares)} rounds           median {100 * statistics.median(shares):5.1f} % of the ideal "
                  f"(from {100 * min(shares):.1f} to {100 * max(shares):.1f} %)")
        print(f"  against the sweep's own loop {100 * N * loop_w / n / wall:6.1f} %   (the ideal of the loop CPU its workers "
              f"measured, {1e3 * loop_w:.1f} ms a point, in the same minutes)")
        print(f"  steady state                {steady:7.2f} points/s against {n / loop:.2f} ideal -> "
              f"{100 * steady * loop / n:5.1f} %")
        e0, e1 = summary["_epoch"]
        print(f"  outside the steady state    {wall - (st[-1] - st[0]):7.2f} s   (command start to the first result "
              f"{st[0] - e0:.2f} s, the last result to the command's exit {e1 - st[-1]:.2f} s)")
        in_points = sum(r["cpu_s"] for r in rows)
        print(f"  CPU per point               {1e3 * cpu / N:7.1f} ms all processes (workers: {1e3 * cpu_w:.1f} ms "
              f"in run_point, of which the loop {1e3 * loop_w:.1f} ms; outside run_point, the parent and the "
              f"workers' start: {cpu - in_points:.2f} s in all)")
        print(f"  CPU share of the loop       {100 * N * loop_w / cpu:7.1f} %   (the points' loops over all CPU of the "
              f"command: the share of the ideal it would reach with the cores to itself)")
        disk_whole = du(runs) / N
        print(f"  disk per point              {disk_whole / 1e3:7.1f} kB (keep none, the default)")

        # 3: disk per point by policy
        print(f"\ndisk per point by keep policy (40 stable points each); {load()}")
        for keep in ("none", "preview", "all"):
            r = tmp / f"disk_{keep}"
            _, s, _ = command(args.config, 40, n, r, "disk", keep, seed0=5000)
            print(f"  {keep:<8} {du(r) / 40 / 1e3:9.1f} kB per point   ({s['counts']})")

        # 4: resume after losing the last 10 % of rows, beside 500 unrelated runs
        lost = max(1, N // 10)
        journal = runs / "sweeps" / "whole" / "journal.jsonl"
        lines = journal.read_text().splitlines()
        journal.write_text("\n".join(lines[:-lost]) + "\n")
        from hydrocli.config import load_config
        from hydrocli.run import runner

        one = runner.execute(load_config(args.config, ["duration=1"]), runs)
        for i in range(500):  # (hard links: 1.5 GB of copies would still be written back during the resume)
            d = runs / f"20200101T0000{i:04d}Z_unrelated"
            d.mkdir()
            os.link(one.path, d / "run.h5")
        os.sync()
        wall_r, s, _ = command(args.config, N, n, runs, "whole")
        left = lost / steady
        print(f"\nresume: {N} points with {lost} left, beside {len(list(runs.iterdir())) - 1} other runs; {load()}")
        print(f"  ran {s['ran']}, already had {s['skipped']}: {wall_r:.2f} s against {left:.2f} s for {lost} points "
              f"at the steady rate: {wall_r - left:+.2f} s beyond them")
        # the same points as a new sweep of their own: what starting any sweep costs, beside what resuming adds
        wall_f, _, _ = command(args.config, lost, n, tmp / "fresh_left", "fresh", seed0=1000 + N - lost)
        print(f"  the same {lost} points as a new sweep: {wall_f:.2f} s ({wall_f - left:+.2f} s beyond the steady rate; "
              f"the resume {wall_r - wall_f:+.2f} s beyond that)")

        # 5: regeneration
        from hydrocli.sweep.run import regenerate

        got = [regenerate(runs, "whole", r["key"][:12]) for r in random.Random(1).sample(rows, 3)]
        print(f"\nregeneration of 3 random points: {['equal' if g.equal else 'DIFFERENT' for g in got]} "
              f"({got[0].now.split(':')[0]})")
        ran = [same_as_hydroservo_run(args.config, runs, g) for g in got]
        print(f"  the same points by hydroservo run CONFIG OVERRIDES: {['equal' if r else 'DIFFERENT' for r in ran]}")

        # 6: the first result of sweeps of any size, beside what making every point first would cost
        if args.first:
            first_results(args, tmp)

        if not args.skip_scaling:
            scaling(args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def first_results(args, tmp: Path) -> None:
    """Time from the command to its first journal row for sweeps of ``args.first`` points (the
    command then interrupted), beside the CPU time one process takes to make (validate and key)
    every point of the same sweep: what the first point would wait for if all were made first."""
    from hydrocli.sweep import spec as sspec

    print(f"\nfirst result of a sweep (interrupted after it), against making every point first; {load()}")
    env = dict(os.environ, PYTHONPATH=str(ROOT), **PIN)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    for n_points in (int(x) for x in args.first.split(",")):
        runs = tmp / f"first_{n_points}"
        journal = runs / "sweeps" / "first" / "journal.jsonl"
        t0 = time.perf_counter()
        p = subprocess.Popen([sys.executable, "-m", "hydrocli", "sweep", str(args.config), f"seed=range({n_points})",
                              "-j", str(args.workers), "--runs-dir", str(runs), "--name", "first", "--json"],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            while not (journal.exists() and journal.stat().st_size) and p.poll() is None:
                time.sleep(0.002)
            first = time.perf_counter() - t0
        finally:
            os.killpg(p.pid, signal.SIGINT)
            p.wait()
        spec = sspec.from_cli(args.config, [f"seed=range({n_points})"], name="first")
        c0 = time.process_time()
        spec.build()
        made = time.process_time() - c0
        print(f"  {n_points:>7} points: first result {first:5.2f} s after the command; making every point "
              f"first: {made:6.2f} s of CPU ({1e3 * made / n_points:.2f} ms a point)")
        shutil.rmtree(runs, ignore_errors=True)


def scaling(args, tmp: Path) -> None:
    from hydrocli.sweep import spec as sspec
    from hydrocli.sweep.executors import DaskExecutor, LocalPool
    from hydrocli.sweep.run import run_sweep

    P = args.scaling_points
    print(f"\nscaling: {P} points, points/s against workers (threads pinned to one per worker); {load()}")
    loop = pure_loop(args.config, 1, 10)
    print(f"  pure loop alone: {1e3 * loop:.1f} ms CPU -> {1 / loop:.1f} points/s per busy core")
    for i, (label, ex) in enumerate((
            ("local pool, 1 worker", LocalPool(1)), ("local pool, 2 workers", LocalPool(2)),
            ("Dask, 2 workers, a task a point", DaskExecutor(workers=2, bundle_s=0)),
            ("Dask, 2 workers (bundles)", DaskExecutor(workers=2)),
            ("Dask, 4 workers (bundles)", DaskExecutor(workers=4)),
            ("Dask, 8 workers (bundles)", DaskExecutor(workers=8)))):
        spec = sspec.from_cli(args.config, [f"seed=range(7000,{7000 + P})"], name="scale")
        root = tmp / f"scale_{i}"
        st: list[float] = []
        r0s, r0c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        res = run_sweep(spec, root, ex, on_progress=lambda i, tot, row: st.append(time.perf_counter()) if row else None)
        wall = time.perf_counter() - t0
        r1s, r1c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = sum(getattr(r1s, f) - getattr(r0s, f) + getattr(r1c, f) - getattr(r0c, f) for f in ("ru_utime", "ru_stime"))
        rows = [json.loads(x) for x in (root / "sweeps" / "scale" / "journal.jsonl").read_text().splitlines()]
        lw = statistics.median(r["loop_cpu_s"] for r in rows)
        steady = (len(st) - 1) / (st[-1] - st[0])
        # (Dask workers are the scheduler's grandchildren: their CPU is in the rows, not in rusage)
        per = cpu / P if ex.name == "local" else statistics.median(r["cpu_s"] for r in rows)
        print(f"  {label:<32} {steady:6.1f} points/s steady, {P / wall:5.1f} whole ({wall:5.1f} s, start-up "
              f"{ex.startup_s:.1f} s); loop {1e3 * lw:5.1f} ms, overhead {1e3 * (per - lw):5.1f} ms CPU per point"
              f" {'(all processes)' if ex.name == 'local' else '(in the worker)'}; {res.counts}")
    print(f"  {load()}")


if __name__ == "__main__":
    main()
