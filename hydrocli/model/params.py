"""Plant parameters: one frozen, typed, SI record with a unit and a source per field.

The default set is ``thesis_rig`` (MODEL.md §2.4).  Derived coefficients of the
design model (MODEL.md §2.1, Merritt):

    alpha = A / Ch      [N/m^3]
    beta  = Ctp / Ch    [1/s]
    gamma = Cv / Ch     [Pa^0.5/(m s)]   (x3' gains gamma*sqrt(Pa)*x4 [Pa/s] with x4 in m)

Every field carries ``unit``, ``source`` and ``description`` metadata, so that
``hydroservo params`` can show them and the run store can write them as HDF5
attributes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields


def _p(default: float, unit: str, source: str, description: str):
    return field(default=default, metadata={"unit": unit, "source": source, "description": description})


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the valve-controlled cylinder (MODEL.md §2.2-§2.4)."""

    # mechanics
    m: float = _p(24.0, "kg", "thesis, least squares", "moving mass")
    k: float = _p(16010.0, "N/m", "thesis", "load spring rate")
    A: float = _p(3.2673e-4, "m^2", "(0.030^2 - 0.022^2)*pi/4", "piston annulus area")
    x_s: float = _p(0.0, "m", "plant coordinate", "spring free position (contact point for spring: contact)")
    F_offset: float = _p(-28.2, "N", "Fig. 2.4 'force offset'", "constant force offset on the piston")
    x_max: float = _p(0.1, "m", "thesis §2.1", "stroke limit |x1| <= x_max")
    b: float = _p(361.0, "N s/m", "App. B Cm", "viscous damping, reduced model only")
    # hydraulics
    Ps: float = _p(1.0342e7, "Pa", "thesis (1500 psi)", "supply pressure")
    Ch: float = _p(2e-14, "m^3/Pa", "Fig. 2.4", "hydraulic capacitance Vt/(4 beta_e)")
    Ctp: float = _p(2e-12, "m^3/(s Pa)", "Fig. 2.4", "total leakage coefficient")
    Cv: float = _p(4.5527e-4, "m^2/(s Pa^0.5)", "App. B Co = Cd*w/sqrt(rho)", "orifice flow coefficient")
    Q_max: float = _p(3e-4, "m^3/s", "App. B Qmax", "valve flow limit")
    # servo valve and electronics
    K: float = _p(1.27e-5, "m/V", "stroke/10 V", "valve DC gain")
    wn2: float = _p(2.5676e5, "1/s^2", "thesis p. 21 (measured)", "2nd-order valve: wn^2")
    c: float = _p(625.29, "1/s", "thesis p. 21 (measured)", "2nd-order valve: 2 zeta wn")
    tau: float = _p(1.0 / 573.0, "s", "thesis p. 21", "1st-order valve time constant")
    xv_max: float = _p(1.27e-4, "m", "thesis §2.1 'Servo Limit'", "spool stroke limit")
    rate_limit: float = _p(800.0, "V/s", "thesis §2.1", "command rate limit")
    u_sat: float = _p(10.0, "V", "thesis §2.1", "amplifier saturation")
    # friction (Karnopp + Stribeck + viscous, MODEL.md §2.3)
    Fs_pos: float = _p(225.0, "N", "thesis §2.2", "breakaway (static) friction, positive direction")
    Fs_neg: float = _p(225.0, "N", "thesis §2.2", "breakaway (static) friction, negative direction")
    Fk_pos: float = _p(240.0, "N", "thesis §2.1", "kinetic friction, x2 > 0")
    Fk_neg: float = _p(220.0, "N", "thesis §2.1", "kinetic friction magnitude, x2 < 0")
    f_str: float = _p(-1700.0, "N s/m", "thesis §2.1", "Stribeck slope")
    v_str: float = _p(0.1, "m/s", "thesis §2.1", "Stribeck velocity range")
    f_v: float = _p(20.0, "N s/m", "App. B fv", "viscous friction coefficient")
    v_stick: float = _p(0.005, "m/s", "thesis §2.2", "Karnopp stick band half-width")

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValueError(f"{f.name}: expected a finite number [{f.metadata['unit']}], got {v!r}")
        for name in POSITIVE:
            if getattr(self, name) <= 0:
                raise ValueError(
                    f"{name}: must be > 0 [{self.unit(name)}], got {getattr(self, name)!r}"
                )
        for name in NON_NEGATIVE:
            if getattr(self, name) < 0:
                raise ValueError(
                    f"{name}: must be >= 0 [{self.unit(name)}], got {getattr(self, name)!r}"
                )

    # derived design-model coefficients (MODEL.md §2.1)
    @property
    def alpha(self) -> float:
        """alpha = A/Ch [N/m^3]."""
        return self.A / self.Ch

    @property
    def beta(self) -> float:
        """beta = Ctp/Ch [1/s]."""
        return self.Ctp / self.Ch

    @property
    def gamma(self) -> float:
        """gamma = Cv/Ch [Pa^0.5/(m s)], x4 in m."""
        return self.Cv / self.Ch

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def unit(cls, name: str) -> str:
        return _FIELDS[name].metadata["unit"]

    @classmethod
    def describe(cls, name: str) -> dict:
        md = _FIELDS[name].metadata
        return {"unit": md["unit"], "source": md["source"], "description": md["description"]}

    def replace(self, **overrides: float) -> "PlantParams":
        return dataclasses.replace(self, **overrides)

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


_FIELDS = {f.name: f for f in fields(PlantParams)}

POSITIVE = ("m", "A", "Ps", "Ch", "Cv", "Q_max", "K", "wn2", "c", "tau", "xv_max",
            "rate_limit", "u_sat", "x_max", "v_str", "v_stick")
NON_NEGATIVE = ("k", "b", "Ctp", "Fs_pos", "Fs_neg", "Fk_pos", "Fk_neg", "f_v")

#: Named parameter sets (config ``plant.param_set``; ``plant.params.*`` overrides on top).
#: ``thesis_rig`` is MODEL.md §2.4; the thesis changed its SIMULINK friction between chapters
#: (MODEL.md §5 "Friction per chapter"): breakaway stays 225 N in every set.
PARAM_SETS: dict[str, PlantParams] = {
    "thesis_rig": PlantParams(),
    "thesis_ch4_sim": PlantParams(Fk_pos=200.0, Fk_neg=200.0, f_str=-1144.0, v_str=0.14, v_stick=0.01),
    "thesis_ch6_sim": PlantParams(Fk_pos=240.0, Fk_neg=220.0, f_str=-1200.0, v_str=0.12, v_stick=0.01),
}
#: one line per set, for ``hydroservo params``
PARAM_SET_NOTES: dict[str, str] = {
    "thesis_rig": "MODEL.md §2.4: the rig and the ch. 2 simulations",
    "thesis_ch4_sim": "ch. 4 SIMULINK friction: Fk 200/200 N, Stribeck -1144 N s/m over 0.14 m/s, v_stick 0.01 m/s",
    "thesis_ch6_sim": "ch. 6 SIMULINK friction: Fk 240/220 N, Stribeck -1200 N s/m over 0.12 m/s, v_stick 0.01 m/s",
}

DERIVED = {
    "alpha": ("N/m^3", "A/Ch", "pressure-velocity coupling of eq. 2.3"),
    "beta": ("1/s", "Ctp/Ch", "leakage coefficient of eq. 2.3"),
    "gamma": ("Pa^0.5/(m s)", "Cv/Ch", "flow gain of eq. 2.3 (x4 in m)"),
}
