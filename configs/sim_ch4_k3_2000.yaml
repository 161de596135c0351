# Thesis Figs. 4.18-4.19 (§4.3.1, gain variation): sim_ch4_pressure_tracking with k3 = 2000.
# Thesis claims: unstable.
# hydroservo verdict: limit_cycle (about 550 % RMS error, an 80 Hz oscillation; MODEL.md §7: about 500 %).
base: sim_ch4_pressure_tracking.yaml
name: sim_ch4_k3_2000
description: ch. 4 SIMULINK pressure tracking with k3 = 2000 (thesis Figs. 4.18-4.19, reported unstable)
controller:
  gains:
    k3: 2000.0
