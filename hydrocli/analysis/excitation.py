"""Excitation runs designed for identification, with amplitudes from the config's limits.

``design(cfg)`` returns the runs that ``hydrocli.analysis.identify.identify`` needs to
determine m, k, F_offset, the kinetic friction levels (and what the data allow of f_str,
v_str, f_v), alpha, beta and gamma from the measured channels only.  Each is a
``(name, config dict)`` pair: the given config (its backend, plant, sensors, rate, seed) with
the controller, the reference, the start, the duration and the metrics replaced, as plain
data that ``hydrocli.config.validate_dict`` accepts (``hydroservo run`` accepts it written
out as YAML).

Both runs close the loop on the measured position with ``position_p`` (u = Kp*(r - x1),
MODEL.md §5): an open-loop valve command integrates into the stroke (the flow at any mean
command fills the cylinder until the spring holds Ps*A, far beyond x_max), the position loop
keeps the piston centred whatever the plant.

* ``sine``: a slow position sine of amplitude ``a_sine`` about the centre x_c, period
  ``SINE_PERIOD``.  At each reversal the command is small and changes slowly, so the force
  on the piston ramps slowly through the stick band and the breakaway is caught (one each
  way per period: it separates F_offset from the kinetic levels); in between the piston
  slides at up to a_sine*2*pi/SINE_PERIOD over the whole window (k, the kinetic levels and
  the friction slope at low speed).
* ``chirp``: a linear chirp of the position reference, ``CHIRP_F0`` .. f1 Hz, amplitude
  ``a_chirp``.  Below the loop's bandwidth w_b = Kv*Kp (Kv = K*Cv*sqrt(Ps - |PL|)/A, the
  valve's velocity gain) the piston follows it; above it the command is Kp*a_chirp at every
  frequency, so the velocity amplitude stays near Kv*Kp*a_chirp while the acceleration
  grows with the frequency (m*a well above the friction at the end: m separates from k).

The limits and the formulas (P the config's parameter set, the nominal plant):

* position window [lo, hi]: the stroke +-x_max, the position sensor's readable span (sim
  with sensors: ``sensors.position``; daq: ``backend.channels.position``) and
  ``backend.safety.position``, intersected, each end moved in by ``MARGIN`` of the width;
* centre x_c: the config's working position (the operating point of its pressure, force or
  position reference offset, MODEL.md §5), inside [lo + a, hi - a]; otherwise mid-window;
* sine amplitude a_sine = min(``SINE_SHARE``*(hi - lo)/2, the largest excursion whose spring
  force keeps |PL| <= ``PRESSURE_SHARE``*p_lim, p_lim the supply Ps within the pressure
  sensor's span and the safety limit);
* command limit u_lim = min(command_limit, u_sat, backend.safety.command, the command
  channel's range); Kp = ``COMMAND_SHARE``*u_lim/(2*a_sine): an error of the whole swing
  2*a_sine would ask ``COMMAND_SHARE`` of u_lim, so the spool stays inside its stroke
  (xv = K*u, K*u_sat = xv_max on thesis_rig);
* chirp amplitude a_chirp = a_sine/2 (the command Kp*a_chirp is then ``COMMAND_SHARE``/4 of
  u_lim above the bandwidth);
* chirp end f1 = min(``CHIRP_F1``, the valve's natural frequency sqrt(wn2)/(2 pi)/3, the
  hydraulic natural frequency sqrt(alpha*A/m)/(2 pi)/3, rate/20): the piston's mechanics are
  the rigid body of eq. 2.3 well below both.

Run lengths (``SINE_DURATION``, ``CHIRP_DURATION``) are in wall-clock time on a rig; the
metrics window starts at 0 (every sample is data).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from hydrocli.model.plants.operating_point import operating_point

#: share of the position window kept free at each end
MARGIN = 0.10
#: share of the half window the slow sine may span from the centre
SINE_SHARE = 0.5
#: share of the pressure limit the spring force may use at the sine's ends
PRESSURE_SHARE = 0.5
#: share of the command limit the largest command may reach
COMMAND_SHARE = 0.6
#: period of the slow sine [s]
SINE_PERIOD = 2.0
#: the chirp's start and (upper bound of its) end frequency [Hz]
CHIRP_F0 = 0.3
CHIRP_F1 = 20.0
#: run lengths [s]
SINE_DURATION = 8.0
CHIRP_DURATION = 12.0


class ExcitationRun(NamedTuple):
    """One designed run: its name and the config (plain data) that runs it."""

    name: str
    config: dict


class Limits(NamedTuple):
    """The safe region an excitation keeps to, SI (see the module doc)."""

    position: tuple[float, float]
    pressure: float
    command: float
    centre: float
    a_sine: float
    Kp: float
    a_chirp: float
    f_end: float


def _sig(x: float, digits: int = 4) -> float:
    """x to ``digits`` significant digits (a designed config reads as it was meant)."""
    return float(f"{x:.{digits - 1}e}")


def _span(gain: float, offset: float, v_lo: float, v_hi: float) -> tuple[float, float]:
    a, b = gain * v_lo + offset, gain * v_hi + offset
    return min(a, b), max(a, b)


def limits(cfg) -> Limits:
    """The position window, pressure and command limits of ``cfg`` and the amplitudes derived
    from them (module doc)."""
    P = cfg.plant.parameters()
    pos = [(-P.x_max, P.x_max)]
    pres = [(-P.Ps, P.Ps)]
    cmd = [min(cfg.command_limit, P.u_sat)]
    be = cfg.backend
    if be.type == "daq":
        ch = be.channels
        pos.append(_span(ch.position.gain, ch.position.offset, *ch.position.range))
        pres.append(_span(ch.load_pressure.gain, ch.load_pressure.offset, *ch.load_pressure.range))
        cmd.append(min(abs(ch.command.range[0]), abs(ch.command.range[1])))
        if be.safety.position is not None:
            pos.append(tuple(be.safety.position))
        if be.safety.load_pressure is not None:
            pres.append(tuple(be.safety.load_pressure))
        if be.safety.command is not None:
            cmd.append(min(abs(be.safety.command[0]), abs(be.safety.command[1])))
    elif cfg.sensors.enabled:
        chans = cfg.sensors.channels()
        pos.append(chans["position"].span)
        pres.append(chans["load_pressure"].span)
    lo, hi = max(p[0] for p in pos), min(p[1] for p in pos)
    if not hi > lo:
        raise ValueError(f"the position limits leave no room to move (window {lo:g} .. {hi:g} m)")
    width = hi - lo
    lo, hi = lo + MARGIN * width, hi - MARGIN * width
    p_lim = min(min(-p[0], p[1]) for p in pres)
    u_lim = min(cmd)
    if p_lim <= 0 or u_lim <= 0:
        raise ValueError(f"the pressure ({p_lim:g} Pa) or command ({u_lim:g} V) limit leaves no room to move")
    # the working position: where the config's own experiment holds the piston
    ref = cfg.reference
    centre = 0.5 * (lo + hi)
    if ref.quantity in ("pressure", "force", "position") and cfg.plant.model == "detailed":
        try:
            centre = float(operating_point(P, "detailed", ref.quantity, ref.offset)[0])
        except ValueError:
            pass
    a_sine = SINE_SHARE * 0.5 * (hi - lo)
    # spring force at the ends within the pressure share: |k*(x_c +- a - x_s) - F_offset| <= share*p_lim*A
    if P.k > 0:
        f_lim = PRESSURE_SHARE * p_lim * P.A
        room = min(f_lim - (P.k * (centre - P.x_s) - P.F_offset), f_lim + (P.k * (centre - P.x_s) - P.F_offset))
        a_sine = min(a_sine, max(room, 0.0) / P.k)
    centre = min(max(centre, lo + a_sine), hi - a_sine)
    if a_sine <= 0:
        raise ValueError("the position and pressure limits leave no room to move the piston")
    Kp = COMMAND_SHARE * u_lim / (2.0 * a_sine)
    f_valve = math.sqrt(P.wn2) / (2 * math.pi) if cfg.plant.valve == "second_order" else 1.0 / (2 * math.pi * P.tau)
    f_hyd = math.sqrt(P.alpha * P.A / P.m) / (2 * math.pi)
    f_end = min(CHIRP_F1, f_valve / 3.0, f_hyd / 3.0, cfg.rate / 20.0)
    return Limits((lo, hi), p_lim, u_lim, _sig(centre), _sig(a_sine), _sig(Kp), _sig(0.5 * a_sine),
                  _sig(max(f_end, 2 * CHIRP_F0), 3))


def _base(cfg, name: str, description: str, duration: float, Kp: float, centre: float) -> dict:
    doc = cfg.resolved()
    doc["name"] = f"{cfg.name}_{name}"[:80]
    doc["description"] = description
    doc["duration"] = float(duration)
    doc["controller"] = {"type": "position_p", "gains": {"Kp": float(Kp)}}
    doc["metrics"] = {"settle_time": 0.0}
    if doc["plant"].get("model") == "detailed":
        # at rest at the centre, the spring's force held by the pressure (the reference's offset)
        doc["plant"]["initial"] = "operating_point"
    return doc


def design(cfg) -> list[ExcitationRun]:
    """The excitation runs for ``cfg`` (an ``ExperimentConfig``: a rig or sim config), in the
    order to run them: ``sine`` then ``chirp`` (module doc).  Raises ValueError when the
    config's limits leave no room to move."""
    L = limits(cfg)
    sine = _base(cfg, "excite_sine", f"identification: slow position sine +-{1e3 * L.a_sine:.3g} mm about "
                  f"{1e3 * L.centre:.3g} mm, Kp {L.Kp:.4g} V/m", SINE_DURATION, L.Kp, L.centre)
    sine["reference"] = {"kind": "sine", "quantity": "position", "offset": float(L.centre),
                          "amplitude": float(L.a_sine), "frequency": 1.0 / SINE_PERIOD, "phase": 0.0}
    chirp = _base(cfg, "excite_chirp", f"identification: position chirp {CHIRP_F0:g}-{L.f_end:.3g} Hz, "
                  f"+-{1e3 * L.a_chirp:.3g} mm about {1e3 * L.centre:.3g} mm, Kp {L.Kp:.4g} V/m",
                  CHIRP_DURATION, L.Kp, L.centre)
    chirp["reference"] = {"kind": "chirp", "quantity": "position", "offset": float(L.centre),
                          "amplitude": float(L.a_chirp), "frequency": CHIRP_F0, "frequency_end": float(L.f_end),
                          "phase": 0.0}
    return [ExcitationRun("sine", sine), ExcitationRun("chirp", chirp)]


__all__ = ["ExcitationRun", "Limits", "design", "limits"]
