# Closed-loop pressure frequency response of the ch. 4 backstepping loop, on the design
# rate the loop is stable at (5 kHz; at 1 kHz with true velocity it is not, see
# 'hydroservo analyze'): a 0.5 bar chirp 0.5 -> 100 Hz about 30 bar, true velocity, no
# pressure filter, friction feed-forward off.  Then:
#   hydroservo bode RUN --input reference --output load_pressure
name: ch4_closed_loop_frf
description: Backstepping pressure loop FRF, 30 bar + 0.5 bar chirp 0.5-100 Hz, k3 = 500, k4 = 1000, 5 kHz
duration: 20.0
rate: 5000.0
substeps: 2
seed: 0
backend: sim
plant:
  model: detailed
  initial: {position: 0.0594, velocity: 0.0, load_pressure: 30.0e5, valve_position: 4.1e-6}
reference:
  kind: chirp
  quantity: pressure
  offset: 30.0e5        # Pa: the operating point
  amplitude: 0.5e5      # Pa
  frequency: 0.5        # Hz
  frequency_end: 100.0  # Hz
controller:
  type: backstepping
  gains: {k3: 500.0, k4: 1000.0, rho3_over_rho4: 4.0e-23}
  velocity: {estimator: true}
  pressure_filter: {enabled: false}
  friction_feedforward: {enabled: false}
metrics:
  settle_time: 1.0
