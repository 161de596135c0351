# Thesis Figs. 2.11-2.15: "unit negative feedback" on the LVDT voltage,
# u = (r - x1)/c1 with c1 = 0.0075 m/V, so 1 V of reference is 7.5 mm.
# hydroservo verdict: stable.
name: ch2_closed_loop_sine
description: Closed loop position, unit feedback on the LVDT, 1 V (7.5 mm) 1 Hz sine (thesis Figs. 2.11-2.15)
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
  quantity: position
  amplitude: 0.0075   # m (= 1 V on the LVDT)
  frequency: 1.0      # Hz
controller:
  type: position_p
  gains:
    Kp: 133.333333    # V/m = 1/c1
metrics:
  settle_time: 7.0
