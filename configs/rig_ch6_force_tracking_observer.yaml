# Not in the thesis: rig_ch6_force_tracking_1hz with the model-based velocity observer
# (a steady-state Kalman filter on the position with the measured pressure as force input,
# designed from the controller's model) in place of the LPD + median; same gains.
# Thesis claims: velocity estimation was the rig's weak link (ch. 6).
# hydroservo verdict: stable; force error against F_est about 15 %, the LPD's within 0.5 %,
# but the error against F grows (README: the observer does not beat the LPD here).
base: rig_ch6_force_tracking_1hz.yaml
name: rig_ch6_force_tracking_observer
description: rig_ch6_force_tracking_1hz with the Kalman velocity observer instead of the LPD
controller:
  velocity:
    estimator: observer
    median: false
