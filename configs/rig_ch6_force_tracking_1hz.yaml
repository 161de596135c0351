# Thesis Figs. 6.6-6.14 (ch. 6 on the rig): adaptive backstepping force tracking,
# 1013 + 131 sin(2 pi t) N, as the 1 kHz rig ran it (Appendix A C code): sampled timing,
# 12-bit sensors with noise, F_est = k*x1 + m*a_hat fed back (force_feedback: estimate),
# LPD + median velocity, 10 Hz Butterworth on the pressure, directional gamma_hat, the thesis
# gains (k3 = 3000, k4 = 1000, rho3/rho4 = 8.06e-24, rho_gamma/rho3 = 6.45e-7,
# gamma_hat(0) = 1.38 gamma), the rig's friction, from the operating point (the pre-phase
# variant is rig_ch6_force_tracking_prephase).
# Thesis claims: the rig tracked "very well" at 1 Hz.
# hydroservo verdict: stable, no stroke limit; force error against F_est about 15 %.
name: rig_ch6_force_tracking_1hz
description: ch. 6 rig adaptive force tracking 1 Hz, sampled 1 kHz, sensors, F_est feedback, LPD + median
duration: 25.0
rate: 1000.0
substeps: 10
seed: 0
backend: sim
plant:
  model: detailed
  param_set: thesis_rig
  initial: operating_point
sensors:
  enabled: true
  position:
    gain: 0.0075      # m/V (LVDT)
    offset: 0.06      # m: centres the working range (x1 near 63 mm) in the +/-10 V span
    noise: 0.002      # V
  load_pressure:
    gain: -1.5232e6   # Pa/V
    noise: 0.005      # V
  valve_position:
    noise: 0.002      # V
reference:
  kind: sine
  quantity: force
  offset: 1013.0      # N
  amplitude: 131.0    # N
  frequency: 1.0      # Hz
controller:
  type: adaptive_backstepping
  timing: sampled
  force_feedback: estimate
  gains:
    k3: 3000.0
    k4: 1000.0
    rho3_over_rho4: 8.06e-24
  adaptation:
    rho_gamma_over_rho3: 6.45e-7
    gamma0: 1.38
    directional: true   # thesis §6.2: one estimate per valve direction
  velocity:
    estimator: lpd
    cutoff: 70.0
    median: true
  pressure_filter:
    enabled: true       # C code: 3rd-order Butterworth at 10 Hz
    cutoff: 10.0
metrics:
  settle_time: 5.0
