"""The same experiment on the virtual rig and in sim: force error, verdict, lateness; prints a table.

    python benchmarks/compare_rig_sim.py [--config configs/rig_ch6_force_tracking_1hz_daq.yaml]
                                         [--rig-runs 3] [--duration 10]

For a daq config, runs it ``--rig-runs`` times on a private virtual rig (wall clock), then the
same config with ``backend: sim`` twice: sensors ideal, and with the rig's measurement (its
channel offsets and 12-bit quantisation, no noise).  A rig has no true force, so the force
error compared is reference - force_estimate (the controller's own F = PL*A - Ff_hat, logged
by both backends) over t >= metrics.settle_time; the sim also shows the true-force error.
The spread between the rig runs is what wall-clock jitter does; the sim rows are
deterministic.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "rig_ch6_force_tracking_1hz_daq.yaml"))
    ap.add_argument("--rig-runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--figure", type=Path, help="also draw the first rig run against the sim (PNG)")
    ap.add_argument("overrides", nargs="*", help="KEY=VALUE overrides of the config, e.g. backend.type=daq "
                    "to run a sim preset on the rig")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from hydrocli.judge import metrics
    from hydrocli.config import load_config
    from hydrocli.run.engine import run_loop
    from hydrocli.run.runner import build

    ov = list(args.overrides) + ([f"duration={args.duration}"] if args.duration else [])
    rig_cfg = load_config(args.config, ov)
    ch = rig_cfg.backend.channels
    # the same experiment in sim: everything but the backend section
    sim_ov = ov + ["backend=sim"]
    quant_ov = sim_ov + ["sensors.enabled=true"] + [
        f"sensors.{n}.{k}={v}" for n, c in (("position", ch.position), ("load_pressure", ch.load_pressure),
                                            ("valve_position", ch.valve_position))
        for k, v in (("gain", c.gain), ("offset", c.offset), ("noise", 0.0))]

    def one(cfg):
        ex = build(cfg)
        res = run_loop(ex.backend, ex.controller, ex.reference_at, cfg.n_ticks, cfg.T, cfg.command_limit, ex.ref_unit)
        sig = res.as_dict()
        mets, verdict = metrics.evaluate(sig, cfg)
        mask = metrics.window(sig, cfg)
        row = {"status": res.status, "verdict": verdict.split(":")[0]}
        e_est = (sig["reference"] - sig["force_estimate"])[mask] if "force_estimate" in sig else None
        row["force_err_est"] = float(np.sqrt(np.mean(e_est ** 2))) if e_est is not None and \
            cfg.reference.quantity == "force" else mets.get("rms_error", (float("nan"), ""))[0]
        row["force_err_true"] = mets.get("rms_error", (float("nan"), ""))[0] if "force" in sig else float("nan")
        row["lat_p99"] = mets.get("tick_lateness_p99", (float("nan"), ""))[0]
        row["lat_max"] = mets.get("tick_lateness_max", (float("nan"), ""))[0]
        row["overruns"] = mets.get("tick_overruns", (float("nan"), ""))[0]
        row["why"] = verdict
        row["signals"] = sig
        return row

    rows = []
    for i in range(args.rig_runs):
        rows.append((f"rig run {i + 1}", one(rig_cfg)))
    rows.append(("sim, sensors ideal", one(load_config(args.config, sim_ov))))
    rows.append(("sim, rig's 12-bit channels", one(load_config(args.config, quant_ov))))
    what = "force error = RMS(reference - force_estimate)" if rig_cfg.reference.quantity == "force" else \
        "error = the rms_error metric (measured)"
    print(f"{rig_cfg.name}: {rig_cfg.duration:g} s at {rig_cfg.rate:g} Hz; {what} over t >= "
          f"{rig_cfg.metrics.settle_time:g} s")
    print(f"{'':<28}{'status':<10}{'verdict':<10}{'err (meas.)':>15}{'F err (true) N':>16}"
          f"{'lat p99 ms':>12}{'lat max ms':>12}{'overruns':>10}")
    for name, r in rows:
        print(f"{name:<28}{r['status']:<10}{r['verdict']:<10}{r['force_err_est']:>15.5g}{r['force_err_true']:>16.1f}"
              f"{r['lat_p99'] * 1e3:>12.2f}{r['lat_max'] * 1e3:>12.2f}{r['overruns']:>10.0f}")
    rig = np.array([r["force_err_est"] for n, r in rows if n.startswith("rig")])
    print(f"rig error: mean {rig.mean():.4g}, spread (max - min) {np.ptp(rig):.3g} "
          f"= {100 * np.ptp(rig) / rig.mean():.1f} % of the mean")
    for name, r in rows:
        print(f"  {name}: {r['why']}")
    if args.figure:
        draw(args.figure, rig_cfg, rows[0][1]["signals"], rows[-2][1]["signals"])
        print(f"figure: {args.figure}")


def draw(path: Path, cfg, rig: dict, sim: dict) -> None:
    """Tracked quantity (rig and sim) and the rig's tick lateness and compute time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hydrocli.core import units

    q = cfg.reference.quantity
    name, si = {"force": ("force_estimate", "N"), "pressure": ("load_pressure", "Pa"),
                "position": ("position", "m")}.get(q, ("position", "m"))
    unit, scale = units.shown(si, float(np.nanmax(np.abs(sim[name]))))
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), constrained_layout=True)
    ax[0].plot(sim["t"], sim["reference"] * scale, "k--", lw=1, label="reference")
    ax[0].plot(sim["t"], sim[name] * scale, lw=1, label=f"sim: {name}")
    ax[0].plot(rig["t"], rig[name] * scale, lw=1, alpha=0.8, label=f"virtual rig: {name}")
    ax[0].set_ylabel(f"{q} [{unit}]")
    ax[0].set_xlabel("time t [s]")
    lo, hi = ax[0].get_ylim()
    ax[0].set_ylim(lo, hi + 0.3 * (hi - lo))  # room above the traces for the legend
    ax[0].legend(loc="upper center", fontsize=8, ncols=3)
    ax[0].set_title(f"{cfg.name}: the same config in sim and on the virtual rig ({cfg.rate:g} Hz wall clock)")
    ax[1].plot(rig["t"], rig["tick_lateness"] * 1e3, lw=0.7)
    ax[1].set_ylabel("tick lateness [ms]")
    ax[1].set_yscale("symlog", linthresh=0.01)
    c = rig["tick_compute"][1:] * 1e3
    ax[2].hist(c[np.isfinite(c)], bins=np.logspace(-2, 2, 80))
    ax[2].set_xscale("log")
    ax[2].set_xlabel("tick compute time: I/O + controller [ms]")
    ax[2].set_ylabel("ticks")
    ax[1].set_xlabel("time t [s]")
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
