# Thesis Fig. 4.7 (ch. 4 SIMULINK, gain variation): sim_ch4_pressure_tracking with k4 = 2000.
# Thesis claims: unstable.
# hydroservo verdict: limit_cycle (about 430 % RMS error, an 87 Hz oscillation, the command
# saturated half the time); a limit cycle too at the thesis's own 1 ms step (substeps=1).
base: sim_ch4_pressure_tracking.yaml
name: sim_ch4_k4_2000
description: ch. 4 SIMULINK pressure tracking with k4 = 2000 (thesis Fig. 4.7, reported unstable)
controller:
  gains:
    k4: 2000.0
