# Thesis ch. 6 force tracking (as configs/ch6_force_tracking_1hz.yaml) on a rig: backend daq with the
# virtual driver (a simulated rig process; no board needed).  Run on NI hardware by setting
# backend.driver: nidaqmx and the physical channels; check the channels first:
#   hydroservo rig check configs/rig_ch6_force_tracking_1hz.yaml
# NOTE (issue 6, merge): base copied from ch6_force_tracking_1hz.yaml before its re-tuning; re-base on
# the new ch6 preset (force-estimate feedback, new gains) when the branches meet.
name: rig_ch6_force_tracking_1hz
description: Adaptive force tracking 1013 + 131 sin(2 pi t) N on the virtual rig (daq backend, 1 kHz wall clock)
duration: 10.0
rate: 1000.0
substeps: 10
seed: 0
backend:
  type: daq
  driver: virtual
  address: null             # null: a private rig; or unix:PATH printed by `hydroservo rig serve`
  channels:                 # MODEL.md §2.5: SI = gain * V + offset
    position: {physical: Dev1/ai0, range: [-10.0, 10.0], gain: 0.0075, offset: 0.05}   # centres the
                            # span (-0.025..0.125 m) on the spring-loaded working range (~0.06 m)
    load_pressure: {physical: Dev1/ai1, range: [-10.0, 10.0], gain: -1.5232e6, offset: 0.0}
    valve_position: {physical: Dev1/ai2, range: [-10.0, 10.0], gain: 1.27e-5, offset: 0.0}
    command: {physical: Dev1/ao0, range: [-10.0, 10.0]}
  safety:
    position: [-0.005, 0.1005]        # m: the stroke (0..0.1 m here) with 0.5 mm of margin
    load_pressure: [-1.03e7, 1.03e7]  # Pa: the supply pressure
    command: [-9.95, 9.95]            # V: the amplifier's clip
  safe_output: -0.05        # V (MODEL.md §2.5)
  watchdog: 0.1             # s without a command -> the rig writes the safe output itself
  io_timeout: 0.5           # s
  timing:
    mode: auto              # virtual: software-timed on demand
    spin: 2.0e-4            # s
    overrun: {threshold: 0.005, policy: warn}
    realtime: {sched_fifo: true, priority: 50, lock_memory: true, cpu: null, gc_off: true}
plant:
  model: detailed
  initial: equilibrium
reference:
  kind: sine
  quantity: force
  offset: 1013.0      # N
  amplitude: 131.0    # N
  frequency: 1.0      # Hz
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
  velocity:
    estimator: lpd
    cutoff: 70.0
    median: true
  pressure_filter:
    enabled: true     # C code: x3 = x3f, 3rd-order Butterworth at 10 Hz
    cutoff: 10.0      # Hz
  friction_feedforward:
    enabled: true
metrics:
  settle_time: 2.0
