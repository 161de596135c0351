# Thesis Figs. 4.11-4.17 (ch. 4 on the rig): backstepping pressure tracking,
# 30 + 8 sin(2 pi t) bar, as the 1 kHz rig ran it (Appendix A C code): the law sampled once per
# tick (timing: sampled), 12-bit sensors with noise, LPD + median velocity, 10 Hz 3rd-order
# Butterworth on the pressure, friction feed-forward, k3 = 500, k4 = 1000, the thesis's
# controller model, the rig's friction (thesis_rig).
# Thesis claims: tracking with errors of a few bar on the rig.
# hydroservo verdict: stable; about 68 % RMS error (MODEL.md §7: about 68 % noise-free; a 1 kHz
# loop with 12-bit sensors cannot reach the sim's error on this plant).
name: rig_ch4_pressure_tracking
description: ch. 4 rig pressure tracking, sampled 1 kHz, sensors, LPD + median, 10 Hz Butterworth
duration: 10.0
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
    offset: 0.04      # m: centres the working range in the +/-10 V span
    noise: 0.002      # V
  load_pressure:
    gain: -1.5232e6   # Pa/V (1500 psi per 6.79 V)
    noise: 0.005      # V
  valve_position:
    noise: 0.002      # V
reference:
  kind: sine
  quantity: pressure
  offset: 30.0e5      # Pa
  amplitude: 8.0e5    # Pa
  frequency: 1.0      # Hz
controller:
  type: backstepping
  timing: sampled
  gains:
    k3: 500.0
    k4: 1000.0
    rho3_over_rho4: 4.0e-23
  velocity:
    estimator: lpd
    cutoff: 70.0      # rad/s
    median: true
  pressure_filter:
    enabled: true     # C code: x3 = x3f, 3rd-order Butterworth at 10 Hz
    cutoff: 10.0      # Hz
  friction_feedforward:
    enabled: true
metrics:
  settle_time: 2.0
