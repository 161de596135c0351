# Thesis Figs. 6.6-6.14 on a rig: rig_ch6_force_tracking_1hz.yaml unchanged but for the backend:
# backend.type daq with the virtual driver (a simulated rig process in wall-clock time, on a Unix
# socket; no board needed), 10 s. Run it on NI hardware by setting backend.driver: nidaqmx and the
# physical channels; check the channels first:
#   hydroservo rig check configs/rig_ch6_force_tracking_1hz_daq.yaml
# Thesis claims: the rig tracked "very well" at 1 Hz.
# hydroservo verdict: stable (as its sim twin; lateness statistics in the run's metrics).
base: rig_ch6_force_tracking_1hz.yaml
name: rig_ch6_force_tracking_1hz_daq
description: ch. 6 rig adaptive force tracking 1 Hz on the virtual rig (daq backend, 1 kHz wall clock)
duration: 10.0
backend:
  type: daq
  driver: virtual
  address: null             # null: a private rig; or unix:PATH printed by `hydroservo rig serve`
  channels:                 # MODEL.md §2.5: SI = gain * V + offset
    position: {physical: Dev1/ai0, range: [-10.0, 10.0], gain: 0.0075, offset: 0.06}   # centres the
                            # span (-0.015..0.135 m) on the working range (x1 near 63 mm)
    load_pressure: {physical: Dev1/ai1, range: [-10.0, 10.0], gain: -1.5232e6, offset: 0.0}
    valve_position: {physical: Dev1/ai2, range: [-10.0, 10.0], gain: 1.27e-5, offset: 0.0}
    command: {physical: Dev1/ao0, range: [-10.0, 10.0]}
    load_force: {physical: Dev1/ai3, range: [-10.0, 10.0], gain: 200.0, offset: 0.0}   # the load cell
                            # between rod and spring (N/V): scored as load_force_rms_error_pct; the
                            # stroke's spring force (0..1.6 kN) within its +-2 kN; null: no load cell
  safety:
    position: [-0.005, 0.1005]        # m: the stroke with 0.5 mm of margin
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
metrics:
  settle_time: 5.0
