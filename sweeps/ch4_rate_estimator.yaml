# Sample rate x velocity estimator for pressure tracking (rig_ch4_pressure_tracking): what loop
# rate does the rig need, and what does estimating the velocity cost (LPD + median, the C code;
# the model-based observer) against the plant's true velocity?  The plant's substep h =
# T/substeps is held at 0.1 ms (rate and substeps zipped), so only the controller's sampling
# changes; the median is the LPD's (zipped with the estimator).  5 x 3 points.
name: ch4_rate_estimator
config: ../configs/rig_ch4_pressure_tracking.yaml
zip:
  - rate: [250, 500, 1000, 2000, 5000]
    substeps: [40, 20, 10, 5, 2]
  - controller.velocity.estimator: [lpd, observer, "true"]
    controller.velocity.median: [true, false, false]
metrics: [rms_error_pct, max_error_pct, phase_lag, gain_ratio, saturated_fraction, stable]
plot: {metric: rms_error_pct, x: rate, y: controller.velocity.estimator, kind: curves, log_x: true}
