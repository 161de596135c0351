# MODEL.md §7: the design model (eq. 2.3, b = 361 N s/m) under backstepping with exact
# model parameters and the true velocity; pressure RMS error after 2 s about 0.7 % of
# the 8 bar amplitude.
# hydroservo verdict: stable.
name: reduced_backstepping
description: Reduced plant, backstepping with exact parameters and true velocity, 30 + 8 sin(2 pi t) bar
duration: 10.0
rate: 1000.0
substeps: 10
seed: 0
backend: sim
plant:
  model: reduced
  initial: equilibrium
reference:
  kind: sine
  quantity: pressure
  offset: 30.0e5      # Pa
  amplitude: 8.0e5    # Pa
  frequency: 1.0      # Hz
controller:
  type: backstepping
  model: exact        # alpha, beta, gamma, tau, K from the plant
  gains:
    k3: 200.0         # 1/s
    k4: 1000.0        # 1/s
    rho3_over_rho4: 4.0e-23   # m^2/Pa^2
  velocity:
    estimator: true   # sim only: the plant's own velocity
  friction_feedforward:
    enabled: false    # the reduced plant has no Coulomb friction
metrics:
  settle_time: 2.0
