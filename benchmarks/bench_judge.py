"""The metrics and verdict of a run against its loop, in CPU time; prints a table.

    python benchmarks/bench_judge.py [--repeats 5] [--rounds 1] [--tree PATH ...] [--durations 10 200]
                                     [--one-process] [CONFIG]

For each tree (this checkout by default; ``--tree /work/main --tree .`` compares two) and
each duration, a fresh process with ``PYTHONPATH`` set to the tree runs the config
(rig_ch4_pressure_tracking by default) through ``runner.execute`` at that duration, storing
into a temporary runs folder: one run first, then ``--repeats`` timed ones.  Per run it reads the loop's CPU time (``Outcome.loop_cpu_s``:
the loop thread's, ``time.thread_time``), the CPU time of the metrics and the verdict
(``hydrocli.judge.metrics.judge``) and that of the whole judge step (``hydrocli.run.judging.judge``:
the writer's hand-over of the stored rows too, which the final file is then written from),
on the thread that runs them (the checksum thread that hashes the rows meanwhile is not counted).
"first" is the first run of its process (a ``hydroservo run``: numba started, the kernels
loaded, every design made, the loop's share of that in its loop time, the metrics' in
theirs); "warm" the median of the repeats (a sweep's points: designs of up to 32 768 rows
are kept per process, longer ones are made per run, the Gram matrix of a long time axis
kept).  ``--one-process`` runs every duration in one process instead, in the order given
(a Python session's runs: a long run after a short one loads the long-run kernels and sums
its Gram matrix in its first judge, with numba started by the short one).  The trees' processes
alternate, so a burst of load on the shared machine hits them alike.  Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import json, sys, tempfile, time
from pathlib import Path
from hydrocli.config import load_config
from hydrocli.judge import metrics
from hydrocli.run import judging, runner
config, repeats, durations = Path(sys.argv[1]), int(sys.argv[2]), [float(d) for d in sys.argv[3:]]
spent = {"step": [], "judge": []}


def timed(f, key):
    def w(*a, **k):
        t = time.thread_time()
        try:
            return f(*a, **k)
        finally:
            spent[key].append(time.thread_time() - t)
    return w


judging.judge = timed(judging.judge, "step")
judging._metrics = type("M", (), {"judge": staticmethod(timed(metrics.judge, "judge")),
                                  "window_note": staticmethod(metrics.window_note)})
out = {}
with tempfile.TemporaryDirectory() as tmp:
    for d in durations:
        cfg = load_config(config, [f"duration={d:g}"])
        rows = []
        for i in range(repeats + 1):
            o = runner.execute(cfg, Path(tmp) / f"{d:g}")
            rows.append((o.loop_cpu_s, spent["judge"][-1], spent["step"][-1]))
        out[f"{d:g}"] = rows
print(json.dumps(out))
'''


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=1, help="processes per tree, alternating")
    ap.add_argument("--durations", type=float, nargs="+", default=[10.0, 200.0])
    ap.add_argument("--tree", type=Path, action="append",
                    help="checkout whose hydrocli to measure (repeat to compare trees); default: this one")
    ap.add_argument("config", nargs="?", default=str(ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"))
    ap.add_argument("--one-process", action="store_true",
                    help="every duration in one process, in the order given (see the docstring)")
    args = ap.parse_args()
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    got = {t: {} for t in trees}
    groups = [args.durations] if args.one_process else [[d] for d in args.durations]
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.rounds):
            for group in groups:
                for tree in trees:
                    env = dict(os.environ, PYTHONPATH=str(tree))
                    p = subprocess.run([sys.executable, "-c", CHILD, args.config, str(args.repeats),
                                        *[str(d) for d in group]], env=env, capture_output=True, text=True,
                                       cwd=tmp)
                    if p.returncode != 0:
                        sys.exit(f"{tree}: the child failed:\n{p.stderr}")
                    for d, rows in json.loads(p.stdout.strip().splitlines()[-1]).items():
                        got[tree].setdefault(d, []).append(rows)
    print(f"{Path(args.config).name}: CPU time per run (ms): the loop thread; the metrics and verdict "
          "(hydrocli.judge.metrics.judge); the judge step (the rows' hand-over from the writer too); "
          + ("every duration in one process, in this order" if args.one_process else "each duration in its own process"))
    print(f"{'tree':<24} {'duration':>8} {'':>6} {'loop':>8} {'metrics':>8} {'ratio':>7} {'step':>8} {'ratio':>7}")
    for d in [f"{d:g}" for d in args.durations]:
        for tree in trees:
            procs = got[tree][d]
            first = [r[0] for r in procs]
            warm = [row for r in procs for row in r[1:]]
            for label, rows in (("first", first), ("warm", warm)):
                med = [statistics.median(r[i] for r in rows) for i in range(3)]
                ratio = [statistics.median(r[i] / r[0] for r in rows) for i in (1, 2)]
                print(f"{str(tree)[-24:]:<24} {d + ' s':>8} {label:>6} {med[0] * 1e3:8.1f} {med[1] * 1e3:8.1f} "
                      f"{100 * ratio[0]:6.1f}% {med[2] * 1e3:8.1f} {100 * ratio[1]:6.1f}%")


if __name__ == "__main__":
    main()
