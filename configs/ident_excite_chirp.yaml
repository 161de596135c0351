# Identification excitation 2 of 2 (hydrocli.analysis.excitation.design of
# rig_ch6_force_tracking_1hz): a linear chirp 0.3 -> 20 Hz of the position reference,
# +-11.5 mm about the ch. 6 working position (63.3 mm), under the position loop
# u = Kp*(r - x1), through the rig's 12-bit noisy sensors.  Above the loop's bandwidth
# (about 1 Hz) the command is Kp*11.5 mm = 1.5 V at every frequency and the acceleration grows
# with the frequency: m*a separates from k*x1.  Run it with ident_excite_sine, then
#   hydroservo identify RUN_SINE RUN_CHIRP
# hydroservo verdict: stable
name: ident_excite_chirp
description: Identification excitation, position chirp 0.3-20 Hz +-11.5 mm about 63.3 mm, rig sensors
duration: 12.0
rate: 1000.0
substeps: 10
seed: 0
backend: sim
plant:
  model: detailed
  param_set: thesis_rig
  initial: operating_point   # at rest at the reference's offset
sensors:
  enabled: true
  position:
    gain: 0.0075      # m/V (LVDT)
    offset: 0.06      # m: the span -15 .. 135 mm, as rig_ch6
    noise: 0.002      # V
  load_pressure:
    gain: -1.5232e6   # Pa/V
    noise: 0.005      # V
  valve_position:
    noise: 0.002      # V
reference:
  kind: chirp
  quantity: position
  offset: 0.06327     # m
  amplitude: 0.0115   # m
  frequency: 0.3      # Hz, start
  frequency_end: 20.0 # Hz, end
controller:
  type: position_p
  gains:
    Kp: 129.8         # V/m
metrics:
  settle_time: 0.0
