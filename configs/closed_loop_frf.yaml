# Closed-loop pressure frequency response: backstepping on the design model (eq. 2.3,
# MODEL.md §7: exact parameters, true velocity, k3 = 200, k4 = 1000, 1 kHz), a 0.1 bar
# chirp 0.2 -> 100 Hz about 30 bar.  Then:
#   hydroservo bode RUN --input reference --output load_pressure --fmax 100
# hydroservo verdict: stable
# The detailed plant is left out on purpose: its stick-slip friction makes a small-signal
# pressure loop limit-cycle (see 'hydroservo analyze' and MODEL.md §7).
name: closed_loop_frf
description: Backstepping pressure loop FRF on the reduced model, 30 bar + 0.1 bar chirp 0.2-100 Hz, k3 = 200, k4 = 1000
duration: 40.0
rate: 1000.0
substeps: 10
seed: 0
backend: sim
plant:
  model: reduced
  # the operating point under 30 bar ('hydroservo analyze' prints it), so no start-up transient
  initial: {position: 0.0612236, velocity: 0.0, load_pressure: 30.0e5, valve_position: 4.8638e-6}
reference:
  kind: chirp
  quantity: pressure
  offset: 30.0e5        # Pa: the operating point
  amplitude: 0.1e5      # Pa: small, so the spool stays on one side of 0 (g3' is not smooth there)
  frequency: 0.2        # Hz
  frequency_end: 100.0  # Hz
controller:
  type: backstepping
  model: exact
  gains: {k3: 200.0, k4: 1000.0, rho3_over_rho4: 4.0e-23}
  velocity: {estimator: true}
  pressure_filter: {enabled: false}
  friction_feedforward: {enabled: false}
metrics:
  settle_time: 0.5
