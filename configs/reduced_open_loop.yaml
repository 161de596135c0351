# The design model of eq. 2.3 (no friction but b, no limits) under the same
# 1 V, 1 Hz sine: compare with ch2_open_loop_sine to see what the reduced
# model leaves out (hydroservo plot RUN_DETAILED RUN_REDUCED).
# hydroservo verdict: stable.
name: reduced_open_loop
description: Reduced model (eq. 2.3, b = 361 N s/m), open loop 1 V 1 Hz sine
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
  quantity: voltage
  amplitude: 1.0
  frequency: 1.0
controller:
  type: open_loop
metrics:
  settle_time: 7.0
