# Thesis Figs. 2.16-2.19: the detailed model in open loop under a 1 V, 1 Hz square wave.
# hydroservo verdict: stable.
name: ch2_open_loop_square
description: Open loop, 1 V 1 Hz square wave into the valve amplifier (thesis Figs. 2.16-2.19)
duration: 10.0        # s
rate: 1000.0          # Hz, the thesis rig's loop rate
substeps: 10          # RK4 substeps per tick
seed: 0
backend: sim
plant:
  model: detailed
  valve: second_order
  spring: linear
  initial: equilibrium
reference:
  kind: square
  quantity: voltage   # open loop: the reference is the command
  amplitude: 1.0      # V
  frequency: 1.0      # Hz
controller:
  type: open_loop
metrics:
  settle_time: 7.0    # s; the thesis plots t in [7, 10] s
