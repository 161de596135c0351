# Thesis Figs. 6.15-6.18 (ch. 6 on the rig at 2 Hz): rig_ch6_force_tracking_1hz with a 2 Hz reference.
# Thesis claims: about 33 % force overshoot with near-perfect valve tracking.
# hydroservo verdict: stable; force peak overshoot about 60 % of the amplitude, valve tracking
# error about 1 %.
base: rig_ch6_force_tracking_1hz.yaml
name: rig_ch6_force_tracking_2hz
description: ch. 6 rig adaptive force tracking 2 Hz, sampled 1 kHz, sensors, F_est feedback
reference:
  frequency: 2.0
