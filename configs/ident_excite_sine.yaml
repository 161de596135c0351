# Identification excitation 1 of 2 (hydrocli.analysis.excitation.design of
# rig_ch6_force_tracking_1hz): a slow 0.5 Hz position sine, +-23 mm about the ch. 6 working
# position (63.3 mm), under the position loop u = Kp*(r - x1), through the rig's 12-bit noisy
# sensors.  Its slow reversals give the breakaway each way (F_offset apart from the kinetic
# levels); its sliding gives k and the kinetic friction.  Run it with ident_excite_chirp, then
#   hydroservo identify RUN_SINE RUN_CHIRP
# Amplitudes from the limits: the stroke, the position sensor's span, the supply pressure and
# the command limit (docs/analysis.md#excitation).
# hydroservo verdict: stable
name: ident_excite_sine
description: Identification excitation, slow position sine 0.5 Hz +-23 mm about 63.3 mm, rig sensors
duration: 8.0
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
  kind: sine
  quantity: position
  offset: 0.06327     # m
  amplitude: 0.023    # m
  frequency: 0.5      # Hz
controller:
  type: position_p
  gains:
    Kp: 129.8         # V/m: the whole swing (46 mm) would ask 6 V, 60 % of the command limit
metrics:
  settle_time: 0.0
