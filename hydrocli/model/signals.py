"""The signal contract: one name means one thing on every backend (sim or rig).

Every backend logs what its sensors read, in SI, under the MODEL.md §1 names:

    position        m    x1 as measured (LVDT channel)
    load_pressure   Pa   PL as measured (pressure channel)
    valve_position  m    xv as measured (valve channel)

and, where the rig has one (``backend.channels.load_force`` of a daq config), its load cell:

    load_force      N    F_load = F_spring(x1) as measured (load cell between rod and spring)

On the sim backend with ``sensors.enabled: false`` the measurement is ideal (equal
to the true state).  The sim backend also logs the plant's true states and
internals, which no rig can know; they are *sim-only extras* (``TRUTH``), marked
in the run file with the attribute ``origin = "sim"``:

    position_true, velocity_true, load_pressure_true, valve_position_true,
    command_applied, friction, force (F = PL*A - Ff), flow

Metrics, verdicts and plots key on which signals a run has (``has``/``prefer``),
never on the backend or controller name.
"""

from __future__ import annotations

#: measured channels, the same on every backend
MEASURED = ("position", "load_pressure", "valve_position")
#: measured channels a rig logs only when configured (not part of the measurement vector y)
OPTIONAL_MEASURED = ("load_force",)

#: sim-only extras: the plant's true states and internals
TRUTH = ("position_true", "velocity_true", "load_pressure_true", "valve_position_true",
         "command_applied", "friction", "force", "flow",
         "substeps_used")  # the integrator's work per tick, with substeps: auto only

#: origin attribute of each kind of signal in the run file
ORIGIN_MEASURED, ORIGIN_SIM, ORIGIN_CONTROLLER, ORIGIN_ENGINE = "measured", "sim", "controller", "engine"


def origin(name: str) -> str:
    """Which part produced a signal: measured, sim (truth), engine (t, reference, command) or controller."""
    if name in MEASURED or name in OPTIONAL_MEASURED:
        return ORIGIN_MEASURED
    if name in TRUTH:
        return ORIGIN_SIM
    if name in ("t", "reference", "reference_rate", "command"):
        return ORIGIN_ENGINE
    return ORIGIN_CONTROLLER


def prefer(signals: dict, *names: str):
    """The first of ``names`` the run has (e.g. prefer(s, "velocity_true", "velocity_estimate")), else None."""
    for n in names:
        if n in signals:
            return signals[n]
    return None


def truth_or_measured(signals: dict, name: str):
    """The true state where the run has it (sim), else the measured channel (any backend)."""
    return prefer(signals, f"{name}_true", name)
