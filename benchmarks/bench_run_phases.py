"""Where the CPU time of a whole warm ``hydroservo run`` goes, phase by phase; prints a table.

    python benchmarks/bench_run_phases.py [--repeats 5] [CONFIG ...]

Each repeat is a fresh process running ``hydrocli.cli.main`` on the config (``--json``, a temp
runs folder; the collector paused as ``hydrocli.cli.entry`` pauses it, but the process then
exits as usual, to print its table) with a few functions wrapped to time themselves (CPU time, time.process_time):
the imports, config loading, building the parts, provenance, opening the run file, the loop
(with the first kernel call, which pays numba's one-off start-up, the floor of any numba
program, given apart), the hand-over of the last rows, the metrics (read back from the file)
and the final file.  Medians over the repeats.  Like bench_startup.py, the children use cached
bytecode as an installed package does.  Nothing is asserted (the machine is shared).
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
import json, sys, time
cpu = time.process_time
marks = {"interpreter start": cpu()}
import hydrocli.run.lifecycle
hydrocli.run.lifecycle.pause()  # as hydrocli.cli.entry does (the runner resumes the collector after the loop)
t = cpu()
import hydrocli.cli as cli
marks["import hydrocli.cli (typer, pydantic)"] = cpu() - t
t = cpu()
import hydrocli.config as config
marks["import hydrocli.config (numba, the parts)"] = cpu() - t
t = cpu()
from hydrocli.run import engine, judging, provenance, runfile, runner
from hydrocli import storage
from hydrocli.storage import stream
marks["import runner, store (h5py)"] = cpu() - t
timed = {}


def wrap(owner, name, label):
    f = getattr(owner, name)

    def w(*a, **k):
        t0 = cpu()
        try:
            return f(*a, **k)
        finally:
            timed[label] = timed.get(label, 0.0) + cpu() - t0
    setattr(owner, name, w)


for owner, name, label in [(provenance, "attrs", "provenance.attrs"), (runner, "build", "runner.build"),
                           (runfile, "open_run", "open the run file"), (runner, "run_loop", "engine.run_loop"),
                           (stream.FileSink, "close", "hand over the last rows (FileSink.close)"),
                           (judging, "judge", "metrics (read back + compute)"),
                           (storage.RunWriter, "finish", "final file (RunWriter.finish)")]:
    wrap(owner, name, label)
from numba.core import dispatcher

first = []
_cfa = dispatcher.Dispatcher._compile_for_args


def cfa(self, *a, **k):
    t0 = cpu()
    try:
        return _cfa(self, *a, **k)
    finally:
        first.append(cpu() - t0)


dispatcher.Dispatcher._compile_for_args = cfa
sys.argv = ["hydroservo", "run", sys.argv[1], "--json", "--runs-dir", sys.argv[2]]
import contextlib, io

t = cpu()
try:
    with contextlib.redirect_stdout(io.StringIO()):
        cli.main()
except SystemExit:
    pass
marks["the run command, all"] = cpu() - t
marks.update(timed)
marks["  of the loop: first kernel load (numba start-up)"] = first[0] if first else 0.0
marks["  of the loop: other kernel loads"] = sum(first[1:])
marks["total in process"] = cpu()
print(json.dumps(marks))
'''


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tree", type=Path, action="append",
                    help="checkout whose hydrocli to measure (repeat it to compare trees, interleaved); default: this one")
    ap.add_argument("configs", nargs="*", default=[str(ROOT / "configs" / "ch2_open_loop_sine.yaml"),
                                                   str(ROOT / "configs" / "rig_ch4_pressure_tracking.yaml")])
    args = ap.parse_args()
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    with tempfile.TemporaryDirectory() as tmp:
        envs = []
        for i, tree in enumerate(trees):
            env = dict(os.environ, PYTHONPATH=str(tree), PYTHONPYCACHEPREFIX=str(Path(tmp) / f"pycache{i}"))
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            envs.append(env)
        for cfg in args.configs:
            runs = [[] for _ in trees]
            for i in range(args.repeats + 1):  # the first warms the bytecode and kernel caches
                for env, out in zip(envs, runs):  # interleaved, so a burst of load hits every tree alike
                    p = subprocess.run([sys.executable, "-c", CHILD, cfg, str(Path(tmp) / "runs")], env=env,
                                       capture_output=True, text=True, cwd=tmp)
                    if p.returncode != 0:
                        raise SystemExit(p.stderr[-2000:])
                    if i:
                        out.append(json.loads(p.stdout.strip().splitlines()[-1]))
            print(f"{Path(cfg).name}: CPU ms, median of {args.repeats} warm processes"
                  + ("".join(f"; [{i}] {t}" for i, t in enumerate(trees)) if len(trees) > 1 else ""))
            for key in runs[0][0]:
                cells = "".join(f"{1e3 * statistics.median(r[key] for r in out):9.1f}" for out in runs)
                print(f"  {key:<52}{cells}")


if __name__ == "__main__":
    main()
