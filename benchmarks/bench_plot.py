"""Speed and memory of ``hydroservo plot``; prints its figures.

    python benchmarks/bench_plot.py [--hours 1] [--config configs/rig_ch4_pressure_tracking.yaml]
    python benchmarks/bench_plot.py --one-run [--repeats 5] [--config A.yaml --config B.yaml]

Long run (issue 9: under 10 s and under 1 GB):

1. a 10 s run of the config is made, then tiled (time kept continuous) into a run file of
   the asked length with every signal of the original, written by the store's own writer
   (``storage.write_run``: the same chunking, compression and checksum as a real run): 3.6
   million samples per signal for one hour at 1 kHz (about 36 signals for a tracking
   controller);
2. ``hydroservo plot RUN`` runs in a fresh process; its wall time, CPU time (all processes)
   and peak memory summed over the whole process tree (PSS, so pages shared by fork count
   once; sampled from /proc every 0.05 s) are printed, with the figures written.

``--one-run`` (issue 8: ``plot`` of one 10 s run under 1.5 s, whole process, warm): each
config (default rig_ch4_pressure_tracking and ch2_open_loop_sine) is run once, then
``hydroservo plot RUN`` in a fresh process --repeats times after one untimed warm-up (page
and font caches); the median and the best wall and CPU time are printed, after the floor:
a process that only imports what ``plot`` imports.

No assertion: this machine is shared; the load average is printed with each figure.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_ONE_RUN = ("rig_ch4_pressure_tracking.yaml", "ch2_open_loop_sine.yaml")


def _env() -> dict:
    return {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp")}


def base_run(config: Path, root: Path, duration: float | None = 10.0) -> Path:
    from hydrocli.run import runner
    from hydrocli.config import load_config

    return runner.execute(load_config(config, [f"duration={duration:g}"] if duration else []), root).path


def make_long_run(config: Path, hours: float, root: Path) -> Path:
    """A run file of ``hours`` made by tiling a 10 s run of ``config`` (see the module docstring)."""
    from hydrocli import storage

    src = base_run(config, root / "base")
    with h5py.File(src, "r") as f:
        attrs = {k: v for k, v in f.attrs.items() if k not in ("signals_sha256", "hydroservo_version")}
        g = f["signals"]
        sig = [(k, g[k][()], str(g[k].attrs["units"]), str(g[k].attrs["description"])) for k in g]
        metrics = {k: (float(ds[()]), str(ds.attrs["units"])) for k, ds in f["metrics"].items()}
        params = {k: (float(ds[()]), {"unit": str(ds.attrs["units"]), "source": str(ds.attrs["source"]),
                                      "description": str(ds.attrs["description"])})
                  for k, ds in f["plant_params"].items()}
    n10 = sig[0][1].size
    reps = int(round(hours * 3600 / 10))
    n = n10 * reps
    t = dict((k, v) for k, v, _, _ in sig)["t"]
    T = float(t[1] - t[0])
    long_sig = [(k, (np.arange(n) * T) if k == "t" else np.tile(v, reps), u, d) for k, v, u, d in sig]
    run_id = f"20990101T000000000Z_long_{hours:g}h"
    attrs.update(run_id=run_id, duration_s=n * T, ticks=n, ticks_planned=n)
    d = root / run_id
    d.mkdir(parents=True)
    return storage.write_run(d, attrs, long_sig, metrics, params)


def _tree_pss(pid: int) -> int:
    """Proportional set size [kB] of a process and all its descendants (Linux /proc): pages
    shared by fork are counted once in the sum, not once per process."""
    total = 0
    stack = [pid]
    while stack:
        p = stack.pop()
        try:
            with open(f"/proc/{p}/smaps_rollup") as fh:
                for line in fh:
                    if line.startswith("Pss:"):
                        total += int(line.split()[1])
                        break
            for task in Path(f"/proc/{p}/task").iterdir():
                kids = (task / "children").read_text().split()
                stack += [int(k) for k in kids]
        except (OSError, ValueError):
            continue
    return total


def plot_process(path: Path, out: Path, sample_memory: bool = True) -> dict:
    """``hydroservo plot PATH --out OUT`` in a fresh process: wall, CPU (all processes), peak
    PSS of the process tree, figures written."""
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "hydrocli", "plot", str(path), "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    peak = 0
    if sample_memory:
        while proc.poll() is None:   # the sum over the process tree (workers included)
            peak = max(peak, _tree_pss(proc.pid))
            time.sleep(0.05)
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"plot exited {proc.returncode}: {stderr.strip()[-600:]}")
    return {"wall": wall, "cpu": (ru.ru_utime + ru.ru_stime) - (ru0.ru_utime + ru0.ru_stime),
            "pss_MB": peak / 1024, "maxrss_MB": ru.ru_maxrss / 1024, "figures": len(stdout.split())}


def _load() -> str:
    return open("/proc/loadavg").read().split()[0] if Path("/proc/loadavg").exists() else "?"


def long_run(args) -> None:
    config = args.config[0] if args.config else ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        path = make_long_run(config, args.hours, root)
        with h5py.File(path) as f:
            n, k = f["signals/t"].shape[0], len(f["signals"])
        print(f"run file: {n:,} samples x {k} signals ({path.stat().st_size / 1e6:.0f} MB on disk), "
              f"made in {time.perf_counter() - t0:.1f} s")
        for i in range(args.repeats):
            r = plot_process(path, root / f"plots{i}")
            print(f"hydroservo plot ({args.hours:g} h), fresh process: {r['wall']:.1f} s wall, {r['cpu']:.1f} s CPU "
                  f"(all processes), peak memory {r['pss_MB']:.0f} MB (PSS summed over the process tree), "
                  f"{r['figures']} figures (target < 10 s, < 1024 MB; load average {_load()})")


def _floor(repeats: int) -> tuple[float, float]:
    """(median wall, median CPU) of a process that only imports what plot imports."""
    walls, cpus = [], []
    for _ in range(repeats):
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import hydrocli.cli, hydrocli.analysis.plots, hydrocli.analysis.vouch"],
                       cwd=ROOT, env=_env(), check=True)
        walls.append(time.perf_counter() - t0)
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append((ru.ru_utime + ru.ru_stime) - (ru0.ru_utime + ru0.ru_stime))
    return statistics.median(walls), statistics.median(cpus)


def one_run(args) -> None:
    configs = args.config or [ROOT / "configs" / c for c in DEFAULT_ONE_RUN]
    wall, cpu = _floor(args.repeats)
    print(f"floor: a process that only imports what plot imports: wall median {wall:.2f} s, CPU median {cpu:.2f} s")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for config in configs:
            path = base_run(Path(config), root / "runs", None)
            plot_process(path, root / "warm", sample_memory=False)   # page cache, font cache
            res = [plot_process(path, root / f"p{i}", sample_memory=False) for i in range(args.repeats)]
            walls, cpus = [r["wall"] for r in res], [r["cpu"] for r in res]
            print(f"hydroservo plot {Path(config).name} (10 s run, {res[0]['figures']} figures), fresh process, "
                  f"{args.repeats} repeats: wall median {statistics.median(walls):.2f} s (best {min(walls):.2f}), "
                  f"CPU median {statistics.median(cpus):.2f} s (best {min(cpus):.2f}), max RSS "
                  f"{max(r['maxrss_MB'] for r in res):.0f} MB (target < 1.5 s; load average {_load()})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0, help="length of the long run [h]")
    ap.add_argument("--config", type=Path, action="append", help="config (repeat with --one-run)")
    ap.add_argument("--one-run", action="store_true", help="time plot of one 10 s run per config instead")
    ap.add_argument("--repeats", type=int, default=None, help="plot processes per run [default: 1 long, 5 one-run]")
    args = ap.parse_args()
    if args.one_run:
        args.repeats = args.repeats or 5
        one_run(args)
    else:
        args.repeats = args.repeats or 1
        long_run(args)


if __name__ == "__main__":
    main()
