"""``substeps: auto`` against fixed N, both measured against a very fine fixed step; prints a table.

    python benchmarks/bench_substeps.py [--repeats 3] [--reference 400] [--duration 10]

For each scenario (ch2 open loop, ch6 adaptive force tracking) and each integrator setting:

* error: RMS over the run of (signal - signal at fixed N = --reference), for the true position
  x1, the true load pressure PL and the force F = PL*A - Ff, in % of that signal's
  peak-to-peak at the reference (the worst of the three is the "error" column), and the max
  abs position error in um;
* local error: from each reference state x_k, one period under the reference's command u_k,
  against the reference's x_k+1: the max over (x1, x2, PL, xv) scaled by (x_max, Q_max/A, Ps,
  xv_max), RMS over the ticks (the integrator's own accuracy, free of the closed loop's
  sensitivity, which dominates the trajectory error of the ch6 limit cycle);
* cost: mean RK4 substeps per period (fixed N: N; auto: the run's ``substeps_mean``), and the
  wall time of the plant integration alone (``backend.advance`` replayed under the run's own
  commands, so every setting integrates the same input) and of the whole engine loop, per
  simulated second, median over --repeats; speed-up = fixed-10 time / this time.  "compiled
  us/tick" is the same replay inside one compiled loop (no Python call per tick): the
  integrator's own cost, which is what a compiled sim tick would pay.

No assertion: this machine is noisy.  Kernels are compiled (or loaded) before timing.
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

from hydrocli.config import load_config  # noqa: E402
from hydrocli.core.kernels import generic, variant  # noqa: E402
from hydrocli.run.engine import run_loop  # noqa: E402
from hydrocli.model.plants import adaptive, integrator  # noqa: E402
from hydrocli.run.runner import build  # noqa: E402

SCENARIOS = ("ch2_open_loop_sine", "rig_ch6_force_tracking_1hz")
SETTINGS = (("fixed 3", ["substeps=3"]), ("fixed 10 (default)", ["substeps=10"]), ("fixed 20", ["substeps=20"]),
            ("fixed 40", ["substeps=40"]),
            ("auto tol=1e-4", ["substeps=auto", "substeps_auto.tol=1e-4"]),
            ("auto tol=1e-5", ["substeps=auto", "substeps_auto.tol=1e-5"]),
            ("auto tol=1e-6 (default)", ["substeps=auto"]))
COMPARED = ("position_true", "load_pressure_true", "force")


def run(preset: str, overrides: list[str], duration: float):
    cfg = load_config(ROOT / "configs" / f"{preset}.yaml", overrides + [f"duration={duration:g}"])
    ex = build(cfg)
    t0 = time.perf_counter()
    res = run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit)
    return cfg, res, time.perf_counter() - t0


def advance_time(cfg, commands: np.ndarray) -> float:
    """Wall time of the plant integration alone under the given held commands [s]."""
    b = build(cfg).backend
    b.begin(commands.size)
    t0 = time.perf_counter()
    for k in range(commands.size):
        b.sample(k)
        b.apply(commands[k])
        b.advance()
    return time.perf_counter() - t0


#: the replay loops are generic over the plant, as the integrators are (hydrocli.core.kernels.variant)
GENERIC = ("plant",)
plant = None


@generic()
def _replay_fixed(x, commands, p, f, T, N, work):
    for k in range(commands.size):
        integrator.advance(x, commands[k], p, f, T, N, work)


@generic()
def _replay_auto(x, commands, p, f, T, ap, work, start, coarse):
    for k in range(commands.size):
        adaptive.advance(x, commands[k], p, f, T, ap, work, start, coarse)


def compiled_time(cfg, commands: np.ndarray, repeats: int) -> float:
    """Wall time per tick of the plant integration in one compiled loop [s], best of repeats."""
    best = np.inf
    for _ in range(repeats + 1):
        b = build(cfg).backend
        replay = variant(sys.modules[__name__], plant=b.plant)
        t0 = time.perf_counter()
        if b.auto is None:
            replay._replay_fixed(b.x, commands, b.p, b.f, cfg.T, b.N, b.work)
        else:
            replay._replay_auto(b.x, commands, b.p, b.f, cfg.T, b.auto, b.work, b.scratch[0], b.scratch[1])
        best = min(best, time.perf_counter() - t0)
    return best / commands.size


def reference_states(cfg, commands: np.ndarray, N: int) -> np.ndarray:
    """The plant state at every tick under the given commands, integrated at fixed N."""
    b = build(cfg).backend
    X = np.empty((commands.size + 1, b.x.size))
    X[0] = b.x
    x = b.x.copy()
    for k in range(commands.size):
        integrator.for_plant(b.plant).advance(x, commands[k], b.p, b.f, cfg.T, N, b.work)
        X[k + 1] = x
    return X


def local_error(cfg, X: np.ndarray, commands: np.ndarray) -> float:
    """RMS over ticks of the scaled one-period error from the reference states (see above)."""
    b = build(cfg).backend
    P = cfg.plant.parameters()
    scale = np.array([P.x_max, P.Q_max / P.A, P.Ps, P.xv_max])
    err = np.empty(commands.size)
    for k in range(commands.size):
        b.x[:] = X[k]
        b.apply(commands[k])
        b.advance()
        err[k] = np.max(np.abs(b.x[:4] - X[k + 1, :4]) / scale)
    return float(np.sqrt(np.mean(err ** 2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--reference", type=int, default=400, help="fixed N of the reference solution")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    args = ap.parse_args()
    for preset in SCENARIOS:
        for _, ov in SETTINGS:  # compile or load every kernel first
            run(preset, ov, 0.01)
        _, ref, _ = run(preset, [f"substeps={args.reference}"], args.duration)
        refs = {n: ref.signal(n) for n in COMPARED}
        X = reference_states(ref_cfg := load_config(ROOT / "configs" / f"{preset}.yaml",
                                                    [f"duration={args.duration:g}"]),
                             ref.signal("command"), args.reference)
        del ref_cfg
        rows = []
        base_time = base_comp = None
        for label, ov in SETTINGS:
            loops, advs = [], []
            for _ in range(args.repeats):
                cfg, res, dt = run(preset, ov, args.duration)
                loops.append(dt / cfg.duration)
                advs.append(advance_time(cfg, res.signal("command")) / cfg.duration)
            n = min(res.ticks_done, ref.ticks_done)
            errs = [100 * np.sqrt(np.mean((res.signal(s)[:n] - refs[s][:n]) ** 2)) / np.ptp(refs[s][:n])
                    for s in COMPARED]
            pos_max = 1e6 * np.max(np.abs(res.signal("position_true")[:n] - refs["position_true"][:n]))
            mean_n = float(np.mean(res.signal("substeps_used"))) if "substeps_used" in res.names else \
                float(cfg.substeps)
            adv = statistics.median(advs)
            if label.startswith("fixed 10"):
                base_time = adv
            loc = local_error(cfg, X, ref.signal("command"))
            comp = compiled_time(cfg, ref.signal("command"), args.repeats)
            if label.startswith("fixed 10"):
                base_comp = comp
            rows.append((label, errs, pos_max, loc, mean_n, adv, statistics.median(loops), comp, res.status))
        print(f"\n{preset}: {args.duration:g} s, reference fixed N = {args.reference}, "
              f"median of {args.repeats}")
        print(f"{'integrator':<25}{'err x1 %':>9}{'err PL %':>9}{'err F %':>9}{'max|dx1| um':>12}"
              f"{'local err':>10}{'substeps':>9}{'advance ms/s':>13}{'speed-up':>9}{'loop ms/s':>10}"
              f"{'compiled us/tick':>17}{'speed-up':>9}  status")
        for label, errs, pos_max, loc, mean_n, adv, loop, comp, status in rows:
            print(f"{label:<25}{errs[0]:>9.3g}{errs[1]:>9.3g}{errs[2]:>9.3g}{pos_max:>12.3g}{loc:>10.2e}"
                  f"{mean_n:>9.2f}{1e3 * adv:>13.2f}{base_time / adv:>8.2f}x{1e3 * loop:>10.2f}"
                  f"{1e6 * comp:>17.3f}{base_comp / comp:>8.2f}x  {status}")


if __name__ == "__main__":
    main()
