# Adaptation speed: rho_gamma/rho3 x gamma_hat(0) for adaptive force tracking
# (ch6_force_tracking_1hz, thesis §6: rho_gamma/rho3 = 6.4e-7, gamma_hat(0) = 0.5 gamma).
# 6 x 5 points, 10 s each.
name: ch6_adaptation_speed
config: ../configs/ch6_force_tracking_1hz.yaml
grid:
  controller.adaptation.rho_gamma_over_rho3: [6.4e-9, 6.4e-8, 6.4e-7, 6.4e-6, 6.4e-5, 6.4e-4]
  controller.adaptation.gamma0: [0.25, 0.5, 1.0, 2.0, 4.0]
metrics: [rms_error_pct, max_error_pct, phase_lag, gamma_hat_upper_ratio, gamma_hat_lower_ratio,
          gamma_hat_upper_p2p_pct, saturated_fraction, stable]
plot: {metric: rms_error_pct, x: controller.adaptation.rho_gamma_over_rho3, y: controller.adaptation.gamma0}
