"""Predicted against measured stability map of the ch. 4 loop; prints the agreement.

    python benchmarks/map_agreement.py [--out map.csv]

The measured map: one simulation per cell (the nonlinear detailed plant with its friction,
the friction feed-forward and the median on, as configured), 3 s, judged over t >= 1 s:
unstable when the run fails, the run's own verdict says so (hydrocli.judge.metrics), or the
command sits on its limit for more than 1 % of the ticks (a loop that is unstable in small
signal grows until the command saturates: a limit cycle, MODEL.md §7's last point; the
verdict on main does not catch that yet).
The predicted map: ``hydroservo analyze``'s linearisation per cell.  Grid: k3 x loop rate,
ch4_pressure_tracking with true velocity and no pressure filter (MODEL.md §7).  The
measured map is written as a CSV that ``hydroservo analyze --measured`` reads.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

from hydrocli.judge import metrics
from hydrocli.run import runner
from hydrocli.analysis import stability
from hydrocli.config import load_config

ROOT = Path(__file__).resolve().parents[1]
BASE = ["controller.velocity.estimator=true", "controller.velocity.median=false",
        "controller.pressure_filter.enabled=false", "sensors.enabled=false"]
K3 = [100.0, 200.0, 300.0, 500.0, 1000.0]
RATES = [1000.0, 2000.0, 5000.0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("ch4_measured_map.csv"))
    args = ap.parse_args()
    cfg_path = ROOT / "configs" / "rig_ch4_pressure_tracking.yaml"
    measured = {}
    t0 = time.perf_counter()
    with open(args.out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["controller.gains.k3", "rate", "verdict"])
        for k3 in K3:
            for rate in RATES:
                cfg = load_config(cfg_path, BASE + [f"controller.gains.k3={k3}", f"rate={rate}", "duration=3",
                                                    "metrics.settle_time=1"])
                res = runner.simulate(cfg)
                mets, verdict = metrics.evaluate(res.as_dict(), cfg)
                sat = mets.get("saturated_fraction", (0.0, ""))[0]
                v = "stable" if verdict == "stable" and res.status == "complete" and sat <= 0.01 else "unstable"
                measured[(k3, rate)] = v
                w.writerow([k3, rate, v])
    t_meas = time.perf_counter() - t0
    cfg = load_config(cfg_path, BASE)
    t0 = time.perf_counter()
    cells = stability.stability_map(cfg, {"controller.gains.k3": K3, "rate": RATES})
    t_pred = time.perf_counter() - t0
    agree, n = stability.agreement(cells, measured)
    print(f"{'k3':>8} {'rate':>7}  {'predicted':>10} {'rho':>7}  {'measured':>9}")
    for c in cells:
        k = tuple(c.values.values())
        print(f"{k[0]:8g} {k[1]:7g}  {c.verdict:>10} {c.spectral_radius:7.4f}  {measured[k]:>9}"
              + ("" if measured[k] == c.verdict else "   <- differs"))
    print(f"agreement: {agree} of {n} cells (measured map {t_meas:.1f} s, predicted {t_pred:.1f} s); "
          f"measured map written to {args.out}")


if __name__ == "__main__":
    main()
