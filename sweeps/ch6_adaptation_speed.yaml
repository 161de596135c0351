# Adaptation speed: rho_gamma/rho3 x gamma_hat(0) for adaptive force tracking on the rig
# (rig_ch6_force_tracking_1hz, thesis §6: rho_gamma/rho3 = 6.45e-7, gamma_hat(0) = 1.38 gamma,
# directional estimates, F_est feedback). 6 x 5 points, 10 s each (metrics over t >= 5 s).
name: ch6_adaptation_speed
config: ../configs/rig_ch6_force_tracking_1hz.yaml
set: [duration=10]
grid:
  controller.adaptation.rho_gamma_over_rho3: [6.45e-9, 6.45e-8, 6.45e-7, 6.45e-6, 6.45e-5, 6.45e-4]
  controller.adaptation.gamma0: [0.5, 1.0, 1.38, 2.0, 4.0]
metrics: [rms_error_pct, force_rms_error_pct, max_error_pct, phase_lag, gamma_hat_upper_ratio,
          gamma_hat_lower_ratio, saturated_fraction, stable]
plot: {metric: rms_error_pct, x: controller.adaptation.rho_gamma_over_rho3, y: controller.adaptation.gamma0}
