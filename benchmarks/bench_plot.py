"""Speed and memory of ``hydroservo plot`` on a one-hour run; prints its figures.

    python benchmarks/bench_plot.py [--hours 1] [--config configs/rig_ch4_pressure_tracking.yaml]

1. a 10 s run of the config is made, then tiled (in chunks, time kept continuous) into a
   run file of the asked length with every signal of the original: 3.6 million samples per
   signal for one hour at 1 kHz (about 37 signals for a tracking controller);
2. ``hydroservo plot RUN`` runs in a fresh process (it draws a long run with two worker
   processes); its wall time, CPU time and peak resident memory summed over the whole
   process tree (PSS, so pages shared by fork count once; sampled from /proc every 0.1 s) are printed, with the figures written.
Target (issue 9): under 10 s and under 1 GB.  No assertion: this machine is shared.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def make_long_run(config: Path, hours: float, root: Path) -> Path:
    from hydrocli import runner, store
    from hydrocli.config import load_config

    base = runner.execute(load_config(config, ["duration=10"]), root / "base")
    src = base.path
    n10 = None
    run_id = f"20990101T000000000Z_long_{hours:g}h"
    d = root / run_id
    d.mkdir(parents=True)
    with h5py.File(src, "r") as f:
        attrs = dict(f.attrs)
        sig = {k: f["signals"][k][()] for k in f["signals"]}
        units = {k: f["signals"][k].attrs["units"] for k in f["signals"]}
        n10 = sig["t"].size
    reps = int(round(hours * 3600 / 10))
    n = n10 * reps
    T = float(sig["t"][1] - sig["t"][0])
    attrs.update(run_id=run_id, duration_s=n * T, ticks=n, ticks_planned=n)
    with h5py.File(d / store.FILENAME, "w") as f:
        for k, v in attrs.items():
            f.attrs[k] = v
        g = f.create_group("signals")
        for k, v in sig.items():
            ds = g.create_dataset(k, shape=(n,), dtype="f8", chunks=(16384,), compression="gzip",
                                  compression_opts=4, shuffle=True)
            ds.attrs["units"] = units[k]
            for i in range(reps):
                ds[i * n10:(i + 1) * n10] = (np.arange(i * n10, (i + 1) * n10) * T) if k == "t" else v
        f.create_group("metrics")
        f.create_group("plant_params")
    return d / store.FILENAME


def _tree_rss(pid: int) -> int:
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "rig_ch4_pressure_tracking.yaml")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        path = make_long_run(args.config, args.hours, root)
        with h5py.File(path) as f:
            n, k = f["signals/t"].shape[0], len(f["signals"])
        print(f"run file: {n:,} samples x {k} signals ({path.stat().st_size / 1e6:.0f} MB on disk), "
              f"made in {time.perf_counter() - t0:.1f} s")
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        before = ru0.ru_maxrss
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "hydrocli", "plot", str(path), "--out", str(root / "plots")],
                                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
        tree_peak = 0
        while proc.poll() is None:   # the sum over the process tree (workers included), every 0.1 s
            tree_peak = max(tree_peak, _tree_rss(proc.pid))
            time.sleep(0.1)
        stdout, stderr = proc.communicate()
        out = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
        wall = time.perf_counter() - t0
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        peak = ru.ru_maxrss
        cpu = (ru.ru_utime + ru.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
        if out.returncode != 0:
            print(out.stderr)
            raise SystemExit(1)
        figs = len(out.stdout.split())
        load = open("/proc/loadavg").read().split()[0] if Path("/proc/loadavg").exists() else "?"
        print(f"hydroservo plot, fresh process: {wall:.1f} s wall, {cpu:.1f} s CPU (all processes), peak memory "
              f"{tree_peak / 1024:.0f} MB (PSS summed over the process tree) (largest single process "
              f"{max(peak, before) / 1024:.0f} MB), {figs} figures (target < 10 s, < 1024 MB; load average {load})")


if __name__ == "__main__":
    main()
