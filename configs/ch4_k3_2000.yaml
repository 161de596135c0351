# Thesis Fig. 4.19: ch4_pressure_tracking with k3 raised to 2000.
# tracking on the detailed plant, 30 + 8 sin(2 pi t) bar, friction feed-forward,
# k3 = 500, k4 = 1000, LPD + median velocity, the thesis's controller model
# (alpha = 1.513e10, beta = 1: a realistic mismatch).
name: ch4_k3_2000
description: "Backstepping pressure tracking, 30 + 8 sin(2 pi t) bar, friction feed-forward, k3 = 2000, k4 = 1000 (thesis Fig. 4.19)"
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
  quantity: pressure
  offset: 30.0e5      # Pa
  amplitude: 8.0e5    # Pa
  frequency: 1.0      # Hz
controller:
  type: backstepping
  gains:
    k3: 2000.0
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
