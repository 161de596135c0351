# Thesis ch. 6 SIMULINK at 2 Hz: sim_ch6_force_tracking_1hz with a 2 Hz reference (25 s).
# Thesis claims: tracking as at 1 Hz in simulation (the 33 % overshoot is the rig's, Figs. 6.15-6.18).
# hydroservo verdict: stable; force error against F_est about 34 %, peak overshoot about 24 %.
base: sim_ch6_force_tracking_1hz.yaml
name: sim_ch6_force_tracking_2hz
description: ch. 6 SIMULINK adaptive force tracking 2 Hz, F_est feedback, continuous timing
reference:
  frequency: 2.0
