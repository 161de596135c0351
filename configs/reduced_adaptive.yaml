# MODEL.md §7: adaptive backstepping on the design model from gamma_hat(0) = 0.5 gamma;
# with rho_gamma/rho3 in [1e-7, 6.4e-7] gamma_hat is within 1 % of gamma after 1 s.
# Try controller.adaptation.rho_gamma_over_rho3=1e-8 to see it go unstable.
# hydroservo verdict: stable.
name: reduced_adaptive
description: Reduced plant, adaptive backstepping from gamma_hat(0) = 0.5 gamma, true velocity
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
  offset: 30.0e5
  amplitude: 8.0e5
  frequency: 1.0
controller:
  type: adaptive_backstepping
  model: exact
  gains:
    k3: 200.0
    k4: 1000.0
    rho3_over_rho4: 4.0e-23
  adaptation:
    rho_gamma_over_rho3: 6.4e-7
    gamma0: 0.5       # x the model's gamma
  velocity:
    estimator: true
  friction_feedforward:
    enabled: false
metrics:
  settle_time: 2.0
