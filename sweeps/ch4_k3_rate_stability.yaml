# Predicted against measured stability (MODEL.md §7, thesis §4.3): k3 x loop rate of the ch. 4
# pressure loop with the plant's true velocity (no LPD, no median), no pressure filter and ideal
# sensors, the case whose valve and hydraulic modes merge near 842 rad/s and which a 1 kHz ZOH
# tips over for k3 above about 200.  5 x 3 points, 3 s each (metrics over t >= 1 s), about 2 s
# on two cores.  Overlay the linearised prediction and print the agreement:
#   hydroservo sweep sweeps/ch4_k3_rate_stability.yaml
#   hydroservo sweep plot ch4_k3_rate_stability --predicted
name: ch4_k3_rate_stability
config: ../configs/rig_ch4_pressure_tracking.yaml
set: [controller.velocity.estimator=true, controller.velocity.median=false,
      controller.pressure_filter.enabled=false, sensors.enabled=false, duration=3, metrics.settle_time=1]
grid:
  controller.gains.k3: [100, 200, 300, 500, 1000]
  rate: [1000, 2000, 5000]
metrics: [rms_error_pct, max_error_pct, saturated_fraction, oscillation_frequency, oscillation_amplitude_pct,
          load_pressure_p2p, stable]
plot: {metric: rms_error_pct, x: rate, y: controller.gains.k3}
