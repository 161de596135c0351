# Not in the thesis: rig_ch6_force_tracking_1hz with the model-based velocity observer
# (a steady-state Kalman filter on the position with the measured pressure as force input,
# designed from the controller's model; its velocity through the LPD's 70 rad/s roll-off,
# a_hat from a 20 rad/s roll-off of it) in place of the LPD + median; same gains.
# Thesis claims: velocity estimation was the rig's weak link (ch. 6).
# hydroservo verdict: stable; force error against F_est 12.2 % (the LPD's 15.4 %), against F
# 24.8 % (the LPD's 27.8 %): README "The velocity observer".
base: rig_ch6_force_tracking_1hz.yaml
name: rig_ch6_force_tracking_observer
description: rig_ch6_force_tracking_1hz with the Kalman velocity observer instead of the LPD
controller:
  velocity:
    estimator: observer
    median: false
    observer:
      output_cutoff: null        # the LPD's corner (velocity.cutoff, 70 rad/s)
      acceleration_cutoff: 20.0  # rad/s, a_hat's roll-off (the default)
