"""``api.run`` against the engine's own ``runner.execute``, per call in a warm process; prints a table.

    python benchmarks/bench_api.py [--calls 12] [--tree PATH ...] [CONFIG]

Each tree (this checkout by default; ``--tree /work/main --tree .`` compares two) is measured
in a fresh process of its own with ``PYTHONPATH`` set to it: after two warm-up calls, the
process times, call after call and interleaved, ``runner.execute(cfg, root)`` on a config
loaded beforehand, ``load_config`` + ``runner.execute`` (what ``api.run`` has to do at least),
and ``api.run(config, [], root)``, each storing into its own temporary runs folder.  Wall
time per call (``time.perf_counter``), medians and minima; the ratios are api.run over
execute alone and over load_config + execute.  The trees' processes alternate round by
round, so a burst of load on the shared machine hits them alike.  Nothing is asserted.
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
from hydrocli import api
from hydrocli.config import load_config
from hydrocli.run import runner
config, calls = Path(sys.argv[1]), int(sys.argv[2])
out = {"execute": [], "load_config + execute": [], "api.run": []}
with tempfile.TemporaryDirectory() as tmp:
    roots = {k: Path(tmp) / str(i) for i, k in enumerate(out)}
    cfg = load_config(config, [])
    for _ in range(2):  # warm: kernels loaded, file images cached, first-call costs paid
        runner.execute(cfg, roots["execute"])
        api.run(config, [], roots["api.run"])
    for _ in range(calls):
        t = time.perf_counter()
        runner.execute(cfg, roots["execute"])
        out["execute"].append(time.perf_counter() - t)
        t = time.perf_counter()
        runner.execute(load_config(config, []), roots["load_config + execute"])
        out["load_config + execute"].append(time.perf_counter() - t)
        t = time.perf_counter()
        api.run(config, [], roots["api.run"])
        out["api.run"].append(time.perf_counter() - t)
print(json.dumps(out))
'''


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=12, help="timed calls of each kind per round")
    ap.add_argument("--rounds", type=int, default=2, help="processes per tree, alternating")
    ap.add_argument("--tree", type=Path, action="append",
                    help="checkout whose hydrocli to measure (repeat to compare trees); default: this one")
    ap.add_argument("config", nargs="?", default=str(ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"))
    args = ap.parse_args()
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    times = {t: {} for t in trees}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.rounds):
            for tree in trees:
                env = dict(os.environ, PYTHONPATH=str(tree))
                p = subprocess.run([sys.executable, "-c", CHILD, args.config, str(args.calls)], env=env,
                                   capture_output=True, text=True, cwd=tmp)
                if p.returncode != 0:
                    sys.exit(f"{tree}: the child failed:\n{p.stderr}")
                for k, v in json.loads(p.stdout.strip().splitlines()[-1]).items():
                    times[tree].setdefault(k, []).extend(v)
    print(f"{Path(args.config).name}: wall time per call, {args.rounds} x {args.calls} calls (median / min, ms)")
    print(f"{'tree':<28} {'execute':>15} {'load+execute':>15} {'api.run':>15} {'api/execute':>12} {'api/(load+ex)':>14}")
    for tree in trees:
        m = {k: (statistics.median(v), min(v)) for k, v in times[tree].items()}
        ex, lex, api = m["execute"], m["load_config + execute"], m["api.run"]
        print(f"{str(tree)[-28:]:<28} {ex[0] * 1e3:7.1f} / {ex[1] * 1e3:5.1f} {lex[0] * 1e3:7.1f} / {lex[1] * 1e3:5.1f} "
              f"{api[0] * 1e3:7.1f} / {api[1] * 1e3:5.1f} {api[0] / ex[0]:11.2f}x {api[0] / lex[0]:13.2f}x")


if __name__ == "__main__":
    main()
