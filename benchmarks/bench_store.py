"""What storing a run costs (issue 8: under 10 ms for a 10-s run); prints the split and the total.

    python benchmarks/bench_store.py [--repeats 15] [CONFIG ...]

For each config (default: the two 10-s presets of the issue, ch2 open loop and the rig
ch4 pressure loop, ~20-37 signals, 10 000 ticks), in one warm process:

* ``runner.simulate`` (build + the loop in memory) and ``runner.execute`` (build, loop
  streamed to the run file, metrics, final file), median of the repeats, wall and CPU;
* storing = execute - simulate - metrics (the issue's definition), and its split, timed
  inside execute by wrapping the store's steps: provenance and start attributes, creating
  the start sidecar (run.start.json), the streamed file (SWMR, every dataset and
  attribute; a simulation makes it only at a hand-over before its end, so a 10-s run
  has none), the block appends (writer thread), reading the rows back, the final file (signals, descriptions and scales,
  metrics and plant parameters, checksum), fsyncs, and the rest (staging, lock, rename);
* the file size, and what gzip + shuffle (the streamed chunks of a long run) would give.

The first call of a process also pays the package-version listing and ``git`` once
(provenance, cached per process); they are printed apart.  No assertion: print only.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ("configs/ch2_open_loop_sine.yaml", "configs/rig_ch4_pressure_tracking.yaml")


class Timers:
    """Wall and CPU time spent inside wrapped functions, per run (outermost call of each label)."""

    def __init__(self):
        self.wall: dict[str, float] = defaultdict(float)
        self.cpu: dict[str, float] = defaultdict(float)
        self._depth: dict[str, int] = defaultdict(int)

    def wrap(self, owner, attr: str, label: str) -> None:
        fn = getattr(owner, attr, None)
        if fn is None:  # (an older store without this step: benchmarks/bench_store.py run on it)
            return
        t = self

        def timed(*a, **k):
            if t._depth[label]:
                return fn(*a, **k)
            t._depth[label] += 1
            w0, c0 = time.perf_counter(), time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                t.wall[label] += time.perf_counter() - w0
                t.cpu[label] += time.thread_time() - c0
                t._depth[label] -= 1

        setattr(owner, attr, timed)

    def reset(self) -> None:
        self.wall.clear()
        self.cpu.clear()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("configs", nargs="*", default=list(DEFAULT))
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from hydrocli.judge import metrics  # first: it sets the BLAS threads
    from hydrocli.run import provenance, runfile, runner
    from hydrocli import storage
    from hydrocli.storage import folders, image, writer
    import h5py
    from hydrocli.config import load_config

    t0 = time.perf_counter()
    provenance.packages()
    t_pk = time.perf_counter() - t0
    t0 = time.perf_counter()
    provenance.git_commit()
    t_git = time.perf_counter() - t0

    T = Timers()
    # the store's steps (the writer thread's appends are timed in that thread: thread_time)
    T.wrap(provenance, "attrs", "provenance + start attrs")
    T.wrap(runfile, "start_attrs", "provenance + start attrs")
    T.wrap(storage.RunWriter, "_write_start", "start sidecar (JSON)")
    T.wrap(storage.RunWriter, "_create", "create streamed file")
    T.wrap(storage.RunWriter, "append", "appends")
    T.wrap(storage.RunWriter, "tail", "read rows back")
    T.wrap(writer, "_describe_signals", "final: descriptions, scales")
    T.wrap(writer, "_write_tail", "final: metrics, plant params")
    T.wrap(image, "final_file", "final: image + values (splice)")
    T.wrap(writer, "put_changed", "final: root attrs changed")
    T.wrap(writer, "_write_tables_and_checksum", "final: checksum")
    T.wrap(writer, "fsync_path", "fsync")
    T.wrap(folders, "fsync_path", "fsync")
    T.wrap(storage.RunWriter, "finish", "final file (all)")
    T.wrap(metrics, "judge", "metrics + verdict")
    order = ("provenance + start attrs", "start sidecar (JSON)", "create streamed file", "appends", "read rows back",
             "final: descriptions, scales", "final: metrics, plant params", "final: image + values (splice)",
             "final: root attrs changed", "final: checksum", "fsync",
             "final file (all)")

    print(f"h5py {h5py.__version__}, HDF5 {h5py.version.hdf5_version}; package listing {1e3 * t_pk:.1f} ms and "
          f"git {1e3 * t_git:.1f} ms once per process (cached)")
    for path in args.configs:
        cfg = load_config(ROOT / path if not Path(path).is_absolute() else path)
        tmp = Path(tempfile.mkdtemp(prefix="bench_store_"))
        runner.execute(cfg, tmp)  # warm: kernels, imports
        sim_w, sim_c, ex_w, ex_c = [], [], [], []
        parts_w, parts_c = defaultdict(list), defaultdict(list)
        for _ in range(args.repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            runner.simulate(cfg)
            sim_w.append(time.perf_counter() - w0)
            sim_c.append(time.process_time() - c0)
            T.reset()
            w0, c0 = time.perf_counter(), time.process_time()
            out = runner.execute(cfg, tmp)
            ex_w.append(time.perf_counter() - w0)
            ex_c.append(time.process_time() - c0)
            for k in set(order) | {"metrics + verdict"}:
                parts_w[k].append(T.wall.get(k, 0.0))
                parts_c[k].append(T.cpu.get(k, 0.0))
        med = lambda xs: 1e3 * statistics.median(xs)  # noqa: E731
        store_w = [e - s - m for e, s, m in zip(ex_w, sim_w, parts_w["metrics + verdict"])]
        store_c = [e - s - m for e, s, m in zip(ex_c, sim_c, parts_c["metrics + verdict"])]
        size = os.path.getsize(out.path)
        with h5py.File(out.path) as f:
            n_sig, n = len(f["signals"]), f["signals/t"].size
        print(f"\n{Path(path).name}: {cfg.duration:g} s at {cfg.rate:g} Hz, {n_sig} signals x {n} ticks, "
              f"median of {args.repeats} [ms]")
        print(f"  {'':34s} {'wall':>7s} {'CPU':>7s}")
        print(f"  {'runner.simulate (loop in memory)':34s} {med(sim_w):7.2f} {med(sim_c):7.2f}")
        print(f"  {'runner.execute':34s} {med(ex_w):7.2f} {med(ex_c):7.2f}")
        print(f"  {'  metrics + verdict':34s} {med(parts_w['metrics + verdict']):7.2f} "
              f"{med(parts_c['metrics + verdict']):7.2f}")
        print(f"  {'STORING = execute-simulate-metrics':34s} {med(store_w):7.2f} {med(store_c):7.2f}")
        for k in order:
            ind = "    " if k.startswith("final:") or k == "fsync" else "  "
            print(f"  {ind + k:34s} {med(parts_w[k]):7.2f} {med(parts_c[k]):7.2f}")
        print(f"  file {size / 1e6:.2f} MB ({out.path.name}, plain float64, contiguous)", end="")
        with h5py.File(out.path) as f, tempfile.TemporaryDirectory() as d:
            with h5py.File(Path(d) / "gz.h5", "w") as g:
                for k, ds in f["signals"].items():
                    g.create_dataset(k, data=ds[()], chunks=(min(ds.size, storage.CHUNK),), compression="gzip",
                                     compression_opts=storage.GZIP_LEVEL, shuffle=True)
            gz = os.path.getsize(Path(d) / "gz.h5")
        print(f"; gzip {storage.GZIP_LEVEL} + shuffle would be {gz / 1e6:.2f} MB ({100 * (1 - gz / size):.0f} % smaller)")
    print(f"\nload average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
