# Thesis ch. 6 at 2 Hz (the thesis reports about 33 % overshoot): adaptive backstepping force tracking,
# F = 1013 + 131 sin(4 pi t) N against the load spring, k3 = 500, k4 = 1000,
# gamma_hat(0) = 0.5 gamma, directional estimates as on the rig (§6.2).
name: ch6_force_tracking_2hz
description: Adaptive force tracking 1013 + 131 sin(4 pi t) N, directional gamma estimates
duration: 10.0
rate: 1000.0
substeps: 10
seed: 0
backend: sim
plant:
  model: detailed
  initial: equilibrium
reference:
  kind: sine
  quantity: force
  offset: 1013.0      # N
  amplitude: 131.0    # N
  frequency: 2.0      # Hz
controller:
  type: adaptive_backstepping
  gains:
    k3: 500.0         # 1/s; the thesis's 3000 (continuous-time SIMULINK) is beyond a 1 kHz loop:
                      # on the reduced plant with exact model and true velocity k3 = 3000 gives
                      # 125 % RMS force error, k3 = 500 gives 0.3 %
    k4: 1000.0
    rho3_over_rho4: 4.0e-23
  adaptation:
    rho_gamma_over_rho3: 6.4e-7
    gamma0: 0.5
    directional: true
  velocity:
    estimator: lpd
    cutoff: 70.0
    median: true
  pressure_filter:
    enabled: true     # C code: x3 = x3f, 3rd-order Butterworth at 10 Hz
    cutoff: 10.0      # Hz
  friction_feedforward:
    enabled: true
metrics:
  settle_time: 2.0
