# Thesis Fig. 4.7 (ch. 4 SIMULINK, gain variation): sim_ch4_pressure_tracking with k4 = 2000.
# Thesis claims: unstable.
# hydroservo verdict: see the README table (MODEL.md §7 reports k3 = 2000 limit-cycling; this
# variant's verdict is measured, not assumed).
base: sim_ch4_pressure_tracking.yaml
name: sim_ch4_k4_2000
description: ch. 4 SIMULINK pressure tracking with k4 = 2000 (thesis Fig. 4.7, reported unstable)
controller:
  gains:
    k4: 2000.0
