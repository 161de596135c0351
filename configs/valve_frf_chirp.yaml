# Servo-valve frequency response (thesis p. 21: the valve's measured 2nd-order fit,
# wn = 506.7 rad/s, zeta = 0.617).  Open loop, a linear chirp 2 -> 250 Hz into the
# amplifier, small enough (0.05 V) that the 800 V/s rate limiter never acts within a
# substep, so the valve sees a clean zero-order hold.  Then:
#   hydroservo bode RUN --input command --output valve_position
# hydroservo verdict: stable
name: valve_frf_chirp
description: Valve FRF, open-loop 0.05 V chirp 2-250 Hz (thesis p. 21 2nd-order valve)
duration: 20.0
rate: 1000.0
substeps: 10
seed: 0
backend: sim
plant:
  model: detailed
  valve: second_order
reference:
  kind: chirp
  quantity: voltage
  amplitude: 0.05        # V
  frequency: 2.0         # Hz, start
  frequency_end: 250.0   # Hz, end
controller:
  type: open_loop
metrics:
  settle_time: 0.0
