# Thesis Fig. 4.3-4.6 (ch. 4 SIMULINK): backstepping pressure tracking on the detailed plant,
# 30 + 8 sin(2 pi t) bar, friction feed-forward, k3 = 500, k4 = 1000, the thesis's controller
# model (alpha = 1.513e10, beta = 1: a realistic mismatch), run as the thesis ran it: the law
# in continuous time inside the RK4 (timing: continuous), the plant's own velocity, the ch. 4
# friction set, from the 30 bar operating point.
# Thesis claims: "follows with some tracking error and some phase lag".
# hydroservo verdict: stable; about 59 % RMS error of the 8 bar amplitude, gain 0.74, lag 11 deg
# (MODEL.md §7); controller.model=exact gives about 15 %.
name: sim_ch4_pressure_tracking
description: ch. 4 SIMULINK pressure tracking, continuous timing, true velocity, k3 = 500, k4 = 1000
duration: 10.0
rate: 1000.0
substeps: 10
seed: 0
backend: sim
plant:
  model: detailed
  param_set: thesis_ch4_sim
  initial: operating_point   # at rest at PL = 30 bar
reference:
  kind: sine
  quantity: pressure
  offset: 30.0e5      # Pa
  amplitude: 8.0e5    # Pa
  frequency: 1.0      # Hz
controller:
  type: backstepping
  timing: continuous
  gains:
    k3: 500.0
    k4: 1000.0
    rho3_over_rho4: 4.0e-23   # m^2/Pa^2 (thesis 5e-11/0.8e9 in its valve unit)
  velocity:
    estimator: true           # the SIMULINK model fed the plant's velocity
  friction_feedforward:
    enabled: true
metrics:
  settle_time: 2.0
