"""Start-up cost of whole ``hydroservo`` processes, side by side with the floor of any numba
program; prints a table.

    python benchmarks/bench_startup.py [--repeats 5] [--tree DIR] [--only-cli]

Every figure is a fresh process (``python -m hydrocli ...``, warm numba cache), wall time and
CPU time (user + sys of the child; the steadier figure on a shared machine), median over
--repeats, and both as a multiple of the numba floor:

* floors: ``python -c pass``; a process that imports numba and calls one cached kernel (the
  least any numba program pays);
* ``hydroservo --help``, ``list -n 5`` (three stored runs), ``show RUN``;
* ``hydroservo run`` of a 10 s preset: ch2_open_loop_sine (no filter) and
  rig_ch4_pressure_tracking (Butterworth-filtered pressure), ``--json``;
* the same ch2 run with Python's collector as the interpreter leaves it (the app called
  directly instead of ``hydrocli.cli.main``: no pause through start-up and the loop,
  hydrocli.collector, and no ``gc.freeze()`` at exit), to show what the collector costs.

``--recompile`` adds the cost of a first run: a copy of the package with an empty kernel
cache (every kernel compiles), then the same run after an edit to one module (hydrocli.core.kernels
recompiles only that module's kernels and its importers').

Bytecode: an installed package runs from its ``.pyc`` files, so the children may write and
read them (in a private ``PYTHONPYCACHEPREFIX``, nothing lands in the tree) even where the
environment sets ``PYTHONDONTWRITEBYTECODE`` (this VM does: every process would then compile
hydrocli's ~40 modules from source, about 0.15-0.2 s of CPU the floor's one-line module does
not pay).  ``--no-bytecode`` measures with the environment as it is.

``--only-cli`` times only the floors, ``--help``, ``list`` and ``show`` (the three runs that
make the stored runs still run, once, untimed).

``--tree DIR`` measures another checkout of the package (e.g. ``git archive`` of main into a
temp folder) for before/after figures.  No assertion: this machine is shared and noisy.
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

ROOT = Path(__file__).resolve().parents[1]

FLOOR_KERNEL = '''
from numba import njit


@njit(cache=True)
def one(x):
    return x + 1.0
'''


def timed(cmd: list[str], env: dict, cwd: Path) -> tuple[float, float]:
    """(wall s, child CPU s) of one process; it must exit 0."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr.strip()[-400:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tree", type=Path, default=ROOT, help="checkout whose hydrocli to measure")
    ap.add_argument("--recompile", action="store_true", help="also time a cold cache and one-module edits")
    ap.add_argument("--only-cli", action="store_true",
                    help="time only the floors, --help, list and show (not the runs)")
    ap.add_argument("--no-bytecode", action="store_true",
                    help="keep the environment's PYTHONDONTWRITEBYTECODE (compile every module from source)")
    args = ap.parse_args()
    if args.recompile:
        recompile(args.tree.resolve())
        return
    tree = args.tree.resolve()
    py = sys.executable
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop("NUMBA_CACHE_DIR", None)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.no_bytecode:
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
        (tmp / "floor_kernel.py").write_text(FLOOR_KERNEL)
        runs = tmp / "runs"
        cfg = str(ROOT / "configs")
        run_ch2 = [py, "-m", "hydrocli", "run", f"{cfg}/ch2_open_loop_sine.yaml", "--json", "--runs-dir", str(runs)]
        run_ch4 = [py, "-m", "hydrocli", "run", f"{cfg}/rig_ch4_pressure_tracking.yaml", "--json", "--runs-dir",
                   str(runs)]
        no_freeze = [py, "-c", "import sys; from hydrocli.cli import app; sys.argv = ['hydroservo'] + sys.argv[1:]; "
                     "app()", "run", f"{cfg}/ch2_open_loop_sine.yaml", "--json", "--runs-dir", str(runs)]
        # warm every cache (numba kernels, .pyc) and make the runs list/show read
        for cmd in (run_ch2, run_ch4, run_ch2):
            timed(cmd, env, tree)
        run_id = sorted(p.name for p in runs.iterdir())[-1]
        floor_numba = [py, "-c", f"import sys; sys.path.insert(0, {str(tmp)!r}); import floor_kernel; "
                       "floor_kernel.one(1.0)"]
        timed(floor_numba, env, tree)
        cases = [
            ("python -c pass", [py, "-c", "pass"]),
            ("numba floor: import + 1 cached kernel", floor_numba),
            ("hydroservo --help", [py, "-m", "hydrocli", "--help"]),
            ("hydroservo list -n 5", [py, "-m", "hydrocli", "list", "-n", "5", "--runs-dir", str(runs)]),
            ("hydroservo show RUN", [py, "-m", "hydrocli", "show", run_id, "--runs-dir", str(runs)]),
            ("run ch2_open_loop_sine (10 s)", run_ch2),
            ("run rig_ch4_pressure_tracking (10 s, filtered)", run_ch4),
            ("run ch2_open_loop_sine, no hydrocli.run.lifecycle", no_freeze),
        ]
        if args.only_cli:
            cases = [(label, cmd) for label, cmd in cases if not label.startswith("run ")]
        results = {}
        for _ in range(args.repeats):  # interleaved, so a burst of load hits every case alike
            for label, cmd in cases:
                results.setdefault(label, []).append(timed(cmd, env, tree))
    print(f"tree: {tree}   python {sys.version.split()[0]}   median of {args.repeats}, warm caches, "
          f"{'no bytecode (.py compiled in every process)' if args.no_bytecode else 'bytecode cached (.pyc)'}")
    print(f"{'process':<44}{'wall s':>8}{'CPU s':>8}{'wall/floor':>12}{'CPU/floor':>11}")
    floor = results["numba floor: import + 1 cached kernel"]
    floor_wall = statistics.median(w for w, _ in floor)
    floor_cpu = statistics.median(c for _, c in floor)
    for label, _ in cases:
        wall = statistics.median(w for w, _ in results[label])
        cpu = statistics.median(c for _, c in results[label])
        print(f"{label:<44}{wall:>8.3f}{cpu:>8.3f}{wall / floor_wall:>11.2f}x{cpu / floor_cpu:>10.2f}x")


def recompile(tree: Path) -> None:
    """A cold kernel cache, then an edit to one module at a time, in a temp copy of the package."""
    import shutil

    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        shutil.copytree(tree / "hydrocli", tmp / "pkg" / "hydrocli", ignore=shutil.ignore_patterns("__pycache__"))
        env = dict(os.environ, PYTHONPATH=str(tmp / "pkg"), NUMBA_CACHE_DIR=str(tmp / "cache"))
        cmd = [py, "-m", "hydrocli", "run", str(ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"), "--json",
               "--runs-dir", str(tmp / "runs")]
        print(f"tree: {tree}   run rig_ch4_pressure_tracking (10 s) in a temp copy of the package")
        print(f"{'kernel cache':<52}{'wall s':>8}{'CPU s':>8}")
        rows = [("cold (every kernel compiles)", None), ("warm", None),
                ("after an edit to sensors.py", "sensors.py"), ("after an edit to estimators.py", "estimators.py"),
                ("after an edit to controllers/backstepping.py", "controllers/backstepping.py"),
                ("after an edit to friction.py (the plant imports it)", "friction.py")]
        for label, edit in rows:
            if edit is not None:
                f = tmp / "pkg" / "hydrocli" / edit
                f.write_text(f.read_text() + "\n# an edit\n")
            wall, cpu = timed(cmd, env, tmp)
            print(f"{label:<52}{wall:>8.2f}{cpu:>8.2f}")


if __name__ == "__main__":
    main()
