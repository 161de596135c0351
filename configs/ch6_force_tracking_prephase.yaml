# As on the rig (C code main): the piston starts clear of a one-sided (contact) spring,
# a position regulator u = 64 (target - x1) V/m drives it onto the spring until the
# target is reached or 2 s pass, then adaptive force tracking takes over bumplessly.
name: ch6_force_tracking_prephase
description: Supervisor pre-phase onto a contact spring, then adaptive force tracking 1013 + 131 sin(2 pi t) N
duration: 10.0
rate: 1000.0
substeps: 10
seed: 0
backend: sim
plant:
  model: detailed
  spring: contact
  params:
    x_s: 0.0          # m, where the piston meets the spring
  initial:
    position: -0.02   # m, clear of the spring
reference:
  kind: sine
  quantity: force
  offset: 1013.0
  amplitude: 131.0
  frequency: 1.0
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
  pressure_filter:
    enabled: true     # C code: x3 = x3f, 3rd-order Butterworth at 10 Hz
    cutoff: 10.0      # Hz
  friction_feedforward:
    enabled: true
  supervisor:
    enabled: true
    target: 0.06      # m, onto the spring, near the 1013 N operating point (x = 61 mm)
    timeout: 2.0      # s
    gain: 64.0        # V/m
    limit: 4.95       # V
metrics:
  settle_time: 4.0
