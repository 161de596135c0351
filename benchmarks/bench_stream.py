"""Memory and time of streamed runs (issue 6); prints its figures.

    python benchmarks/bench_stream.py [--hours 1] [--repeats 3] [--baseline DIR]

1. peak RSS of ``hydroservo run configs/ch2_open_loop_sine.yaml duration=3600`` (1 h of
   simulated time at 1 kHz, 3.6e6 ticks) in a fresh process, with the wall time, the file
   size, and the peak RSS of a 10 s run for comparison (bounded: the two should be close);
2. wall time of a whole 10 s run (``runner.execute``: loop, streaming, metrics, final file)
   next to the in-memory loop (``runner.simulate``) in the same process, warm; medians.
``--baseline DIR`` also times item 2 with the hydrocli found in DIR (e.g. a ``git archive
main`` export) for a before/after on the same machine at the same moment.
No assertion: this machine is noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "ch2_open_loop_sine.yaml"

_TIMER = r"""
import json, statistics, sys, tempfile, time
from pathlib import Path
from hydrocli.config import load_config
from hydrocli.run import runner
cfg = load_config(sys.argv[1], ["duration=10"])
runner.simulate(cfg)
sim, exe = [], []
for _ in range(int(sys.argv[2])):
    t0 = time.perf_counter(); runner.simulate(cfg); sim.append(time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter(); runner.execute(cfg, Path(d)); exe.append(time.perf_counter() - t0)
print(json.dumps({"simulate": statistics.median(sim), "execute": statistics.median(exe)}))
"""


def _peak_rss(duration: float, runs: str) -> tuple[float, float, int]:
    """(peak RSS MB, wall s, file bytes) of one ``hydroservo run`` in a fresh process."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out:
        p = subprocess.Popen([sys.executable, "-m", "hydrocli", "run", str(CONFIG), f"duration={duration:g}",
                              "--runs-dir", runs, "--json"], stdout=out, stderr=subprocess.DEVNULL, env=env)
        _, status, usage = os.wait4(p.pid, 0)  # this child's own rusage
        p.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            raise SystemExit(f"hydroservo run duration={duration:g} exited {p.returncode}")
        out.seek(0)
        path = json.loads(out.read())["path"]
    return usage.ru_maxrss / 1024.0, wall, os.path.getsize(path)


def _times(pythonpath: Path, repeats: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    out = subprocess.run([sys.executable, "-c", _TIMER, str(CONFIG), str(repeats)], capture_output=True, text=True,
                         env=env, cwd=pythonpath, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline", type=Path, default=None, help="a checkout to time for 'before'")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as runs:
        _peak_rss(1.0, runs)  # warm the kernel cache, so compiling is not measured
        small = _peak_rss(10.0, runs)
        big = _peak_rss(3600.0 * args.hours, runs)
    print(f"config: {CONFIG.name}, 1 kHz")
    print(f"peak RSS, 10 s run:            {small[0]:7.1f} MB  ({small[1]:.2f} s wall, file {small[2] / 1e6:.1f} MB)")
    print(f"peak RSS, {args.hours:g} h run ({3.6e6 * args.hours:.2g} ticks): {big[0]:7.1f} MB  "
          f"({big[1]:.1f} s wall, file {big[2] / 1e6:.0f} MB; in memory the rows alone would be "
          f"{3.6e6 * args.hours * 18 * 8 / 1e9:.2f} GB)")
    # before/after interleaved, so both see the same load on this shared machine
    now, before = [], []
    for _ in range(args.repeats):
        now.append(_times(ROOT, 1))
        if args.baseline is not None:
            before.append(_times(args.baseline, 1))

    def med(rows, key):
        return 1e3 * statistics.median(r[key] for r in rows)

    print(f"10 s run, warm, median of {args.repeats} fresh processes: execute (loop, streaming, metrics, final "
          f"file) {med(now, 'execute'):.0f} ms; the loop alone in memory (simulate) {med(now, 'simulate'):.0f} ms")
    if before:
        print(f"  before (baseline {args.baseline}): execute {med(before, 'execute'):.0f} ms; "
              f"simulate {med(before, 'simulate'):.0f} ms")

if __name__ == "__main__":
    main()
