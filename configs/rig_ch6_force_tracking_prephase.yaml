# Thesis ch. 6 rig start-up (C code main): rig_ch6_force_tracking_1hz, but the piston starts
# clear of a one-sided (contact) spring and a position regulator u = 64 (target - x1) V/m drives
# it onto the spring until the target is reached or 2 s pass; then force tracking takes over
# bumplessly.
# Thesis claims: as rig_ch6_force_tracking_1hz once tracking ("very well" at 1 Hz).
# hydroservo verdict: stable; as rig_ch6_force_tracking_1hz once tracking (about 15 %).
base: rig_ch6_force_tracking_1hz.yaml
name: rig_ch6_force_tracking_prephase
description: Supervisor pre-phase onto a contact spring, then rig adaptive force tracking 1 Hz
plant:
  spring: contact
  params:
    x_s: 0.0          # m, where the piston meets the spring
  initial:
    position: -0.02   # m, clear of the spring
controller:
  supervisor:
    enabled: true
    target: 0.0633    # m, onto the spring, at the 1013 N operating point (1013 N / k)
    timeout: 2.0      # s
    gain: 64.0        # V/m
    limit: 4.95       # V
