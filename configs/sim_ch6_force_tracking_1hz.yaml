# Thesis Figs. 6.3-6.5 (ch. 6 SIMULINK): adaptive backstepping force tracking,
# 1013 + 131 sin(2 pi t) N, feeding back the force estimate F_est = k*x1 + m*a_hat
# (force_feedback: estimate, Fig. 6.1, no friction feed-forward), k3 = 3000, k4 = 1000,
# rho3/rho4 = 8.06e-24, rho_gamma/rho3 = 6.45e-7, gamma_hat(0) = 1.38 gamma (0.8e9 in the
# thesis's valve unit), one gamma_hat, LPD velocity, 50 Hz 3rd-order pressure low-pass,
# the ch. 6 friction set, from the operating point under 1013 N, 25 s (the length of Fig. 6.5),
# the law in continuous time (timing: continuous) as in SIMULINK.
# Thesis claims: "near perfect" force and valve tracking, gamma_hat moving by less than 0.8 %.
# hydroservo verdict: stable; force error against F_est about 21 % of the amplitude with the
# thesis's alpha/beta, gamma_hat settling near 0.73 gamma with about 9 % ripple (it absorbs the
# alpha/beta mismatch); controller.model=exact: about 6 %, gamma_hat 0.99 gamma, ripple 1.4 %.
name: sim_ch6_force_tracking_1hz
description: ch. 6 SIMULINK adaptive force tracking 1 Hz, F_est feedback, continuous timing
duration: 25.0
rate: 1000.0
substeps: 10
seed: 0
backend: sim
plant:
  model: detailed
  param_set: thesis_ch6_sim
  initial: operating_point   # at rest with F_est = 1013 N
reference:
  kind: sine
  quantity: force
  offset: 1013.0      # N
  amplitude: 131.0    # N
  frequency: 1.0      # Hz
controller:
  type: adaptive_backstepping
  timing: continuous
  force_feedback: estimate
  gains:
    k3: 3000.0
    k4: 1000.0
    rho3_over_rho4: 8.06e-24  # m^2/Pa^2 (thesis 1e-11/0.8e9 in its valve unit)
  adaptation:
    rho_gamma_over_rho3: 6.45e-7
    gamma0: 1.38
    directional: false
  velocity:
    estimator: lpd
    cutoff: 70.0
    median: false             # the median is a sampled filter
  pressure_filter:
    enabled: true
    cutoff: 50.0              # Hz, analog 3rd-order Butterworth under continuous timing
metrics:
  settle_time: 5.0
