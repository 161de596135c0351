"""The engine's tick against a hand-written compiled loop (issue 8); prints its figures.

    python benchmarks/bench_tick.py [--repeats 5] [--duration 10]

For each preset (detailed plant: ch2_open_loop_sine, rig_ch4_pressure_tracking; reduced plant:
reduced_open_loop, reduced_backstepping), in ms of CPU time per simulated second, warm
(time.process_time: on a shared machine wall time swings 2x, CPU time much less):

* reference: one @njit loop over all the ticks, written here by hand, that calls the same
  kernels the engine's parts call (the plant's ``sim.sample_tick`` = the sensors and the plant's
  outputs, ``estimators.observe_step``, the law: u = r or ``backstepping.tracking_step``, the
  plant's ``sim.advance_tick`` = integrator.advance; generic over the plant's sim kernels as
  those are over the plant, hydrocli.core.kernels.variant), logging into whole-run arrays: the
  floor for this computation;
* engine, Python tick: ``engine.run_loop(..., tick="python")`` (the interpreter runs the tick);
* engine, compiled tick: ``engine.run_loop`` (the default: the parts' kernels composed into one
  cached kernel, hydrocli.core.kernels.tick_runner), which also evaluates the reference block by
  block, copies the rows to the sink and looks at the clock between chunks.

It checks that the reference computes the same rows as the engine (bit for bit), so the
comparison is of equal work.  Best and median over --repeats, the ratios of the best; no
assertion (the machine is shared).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hydrocli.backends import sim  # noqa: E402
from hydrocli.core.kernels import generic, variant  # noqa: E402
from hydrocli.model.controllers.backstepping import tracking_step  # noqa: E402
from hydrocli.model.estimators import observe_step  # noqa: E402

#: the reference loop is generic over the plant, as the sim backend's kernels are: its variant
#: for a plant calls that plant's ``sim.sample_tick`` and ``sim.advance_tick``
GENERIC = ("plant",)
plant = None

PRESETS = ("ch2_open_loop_sine", "rig_ch4_pressure_tracking", "reduced_open_loop", "reduced_backstepping")


@generic(cache=True)
def reference_loop(sargs, aargs, op, of, ost, z, cp, bf, cs, clog, c0, tracking, r, rd, lim, ulog):
    """Every tick of a run in one compiled loop; returns the ticks done."""
    n = r.shape[0]
    for k in range(n):
        y = sim.sample_tick(k, sargs)
        observe_step(op, of, ost, y, z, clog, k)
        if tracking:
            u = tracking_step(cp, bf, cs, z, r[k], rd[k], clog, k, c0)
        else:
            u = r[k]
        u = lim if u > lim else (-lim if u < -lim else u)
        ulog[k] = u
        if sim.advance_tick(k, u, aargs) != 0:
            return k + 1
    return n


def reference(cfg):
    """(seconds, rows as {name: column}) of the hand-written loop on a freshly built experiment."""
    from hydrocli.run.runner import build

    ex = build(cfg)
    b, c, n = ex.backend, ex.controller, cfg.n_ticks
    blog, clog = b.begin(n), c.begin(n)
    noise = np.zeros((n, 3))
    b.noise.fill(noise, 0)
    b.noise = noise  # the same noise, pre-drawn (a table the backend reads too)
    c.init(b.sample(0))
    t = np.arange(n) * cfg.T
    r, rd = ex.reference_at(t)
    r, rd = np.ascontiguousarray(r, dtype=np.float64), np.ascontiguousarray(rd, dtype=np.float64)
    tracking = hasattr(c, "params")
    cp = c.params if tracking else np.zeros(1)
    bf = c.flags if tracking else np.zeros(1, dtype=np.int64)
    cs = c.state if tracking else np.zeros(1)
    ob = c.observer
    ulog = np.full(n, np.nan)
    t0 = time.process_time()
    loop = variant(sys.modules[__name__], plant=b.plant).reference_loop
    done = loop(b._sample_args(0), b._advance_args(), ob.params, ob.flags, ob.state, ob.z, cp, bf, cs, clog,
                len(ob.signals), tracking, r, rd, float(cfg.command_limit), ulog)
    dt = time.process_time() - t0
    rows = {name: blog[:done, i] for i, (name, _, _) in enumerate(b.signals)}
    rows["command"] = ulog[:done]
    rows.update({name: clog[:done, i] for i, (name, _, _) in enumerate(c.signals)})
    return dt, rows


def engine(cfg, tick: str):
    from hydrocli.run.engine import run_loop
    from hydrocli.run.runner import build

    ex = build(cfg)
    t0 = time.process_time()
    res = run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit,
                   tick=tick)
    return time.process_time() - t0, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("presets", nargs="*", default=list(PRESETS))
    args = ap.parse_args()
    from hydrocli.config import load_config

    print(f"ms of CPU time per simulated second, warm kernels, best of {args.repeats} (the least disturbed "
          f"by other load; the median in brackets)")
    print(f"{'preset':<28}{'plant':<10}{'reference':>16}{'Python tick':>16}{'compiled':>16}"
          f"{'Py/ref':>8}{'comp/ref':>10}  same rows")
    for name in args.presets:
        cfg = load_config(ROOT / "configs" / f"{name}.yaml", [f"duration={args.duration:g}"])
        s = cfg.duration
        reference(cfg), engine(cfg, "python"), engine(cfg, "auto")  # warm: load every kernel
        ref, py, comp = [], [], []
        for _ in range(args.repeats):  # interleaved, so a burst of load hits all three alike
            dt, rows = reference(cfg)
            ref.append(dt / s)
            dt, _ = engine(cfg, "python")
            py.append(dt / s)
            dt, res = engine(cfg, "auto")
            comp.append(dt / s)
        same = all(np.array_equal(res.signal(k), v, equal_nan=True) for k, v in rows.items())
        br, bp, bc = (1e3 * min(v) for v in (ref, py, comp))
        mr, mp, mc = (1e3 * statistics.median(v) for v in (ref, py, comp))
        cells = "".join(f"{b:>8.2f} ({m:5.2f})" for b, m in ((br, mr), (bp, mp), (bc, mc)))
        print(f"{name:<28}{cfg.plant.model:<10}{cells}{bp / br:>7.2f}x{bc / br:>9.2f}x  {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
