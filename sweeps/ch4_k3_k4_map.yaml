# The k3 x k4 stability map of the rig pressure loop (thesis §4.3: k3 = 500, k4 = 1000 tracks;
# k4 = 2000 (Fig. 4.7) and k3 = 2000 (Figs. 4.18-4.19) are reported unstable on the rig).
# 8 x 8 points of rig_ch4_pressure_tracking (sampled 1 kHz, 12-bit sensors, LPD + median,
# 10 Hz Butterworth), 10 s each; about 2 s on two cores.
name: ch4_k3_k4_map
config: ../configs/rig_ch4_pressure_tracking.yaml
grid:
  controller.gains.k3: [125, 250, 500, 750, 1000, 1500, 2000, 3000]
  controller.gains.k4: [500, 1000, 1500, 1750, 2000, 2250, 2500, 3000]
metrics: [rms_error_pct, max_error_pct, phase_lag, gain_ratio, saturated_fraction, valve_rms_error,
          oscillation_frequency, oscillation_amplitude_pct, load_pressure_p2p, stable]
plot: {metric: rms_error_pct, x: controller.gains.k4, y: controller.gains.k3}
