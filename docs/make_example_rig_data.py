"""Make ``docs/example_rig_data.csv``: rig-style data (rig units, no true states) from a sim run.

    PYTHONPATH=. python docs/make_example_rig_data.py

The thesis ch. 2 open-loop experiment (1 V, 1 Hz sine, 10 s, configs/ch2_open_loop_sine.yaml)
measured through the sensor model: 12-bit converters, thesis calibrations, Gaussian noise
(position 2 mV, pressure 5 mV, valve 2 mV), seed 7.  Columns: t_s [s], u_V [V], x_mm [mm],
PL_bar [bar], xv_um [um], i.e. what a data logger next to the rig would write.  Import it:

    hydroservo import docs/example_rig_data.csv --time t_s --map command=u_V \\
        --map position=x_mm*1e-3 --map load_pressure=PL_bar*1e5 --map valve_position=xv_um*1e-6
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hydrocli.run import runner
from hydrocli.config import load_config

ROOT = Path(__file__).resolve().parents[1]
OVERRIDES = ["sensors.enabled=true", "sensors.position.noise=0.002", "sensors.load_pressure.noise=0.005",
             "sensors.valve_position.noise=0.002", "seed=7"]


def main() -> None:
    cfg = load_config(ROOT / "configs" / "ch2_open_loop_sine.yaml", OVERRIDES)
    res = runner.simulate(cfg)
    d = res.as_dict()
    cols = np.column_stack([d["t"], d["command"], d["position"] * 1e3, d["load_pressure"] * 1e-5,
                            d["valve_position"] * 1e6])
    out = ROOT / "docs" / "example_rig_data.csv"
    with open(out, "w") as fh:
        fh.write("# example rig data: ch2 open loop, 1 V 1 Hz sine, made by docs/make_example_rig_data.py "
                 "(sim with sensors: 12 bit, noise)\n")
        np.savetxt(fh, cols, delimiter=",", header="t_s,u_V,x_mm,PL_bar,xv_um", comments="",
                   fmt=("%.3f", "%.5g", "%.5g", "%.5g", "%.5g"))
    print(out, out.stat().st_size, "bytes")


if __name__ == "__main__":
    main()
