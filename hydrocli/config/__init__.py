"""The experiment config language: YAML, validated in full before anything runs.

``load_config(path, overrides)`` reads the file (a path, or a bare preset name found by
hydrocli.core.presets; a regular file of at most 1 MiB, through the bounded YAML loader of
hydrocli.core.inputs), applies command-line overrides in Hydra's
grammar (hydrocli.config.overrides: ``key=v``, ``+key=v``, ``++key=v``, ``~key``), validates
everything with pydantic (unknown keys are errors), and returns an ``ExperimentConfig``.
Any problem raises ``ConfigError`` whose message is one line:
``file:LINE: key.path: what is wrong (allowed: ...)`` or ``override 'k=v': key.path: ...``.

A ``table`` reference is read once, here: the rows and the file's hash travel with the
config (``ExperimentConfig.table``), so the run uses exactly what was validated and stores
it (``hydroservo rerun`` validates a stored config against the stored table).
"""

from __future__ import annotations

import difflib
import functools
import hashlib
import math
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

import yaml
from pydantic import BaseModel, Field, PrivateAttr, ValidationError, field_validator, model_validator

from hydrocli.core import presets as _presets
from hydrocli.backends import registry as backend_registry
from hydrocli.backends.daq_config import DaqBackendConfig, _Keyed
from hydrocli.config import overrides as _ov
from hydrocli.model.controllers import REGISTRY
from hydrocli.core.inputs import MAX_CONFIG_BYTES, InputError, decode, load_yaml, read_file, short
from hydrocli.model.params import PARAM_SETS, PlantParams
from hydrocli.model.references import KINDS, QUANTITY_UNITS, read_table
from hydrocli.core.schema import FieldError, Strict, fill_defaults, nonzero_gain
from hydrocli.model.sensors import DEFAULT_CHANNELS, Channel
from hydrocli.model.plants import PLANTS
from hydrocli.model.plants.operating_point import operating_point


#: the longest run, in ticks (11.6 days at 1 kHz).  Memory no longer limits it (the engine
#: streams its rows to the run file in blocks); the disk does: a tick takes 52 bytes
#: (open loop, 18 signals) to 107 bytes (adaptive backstepping, 38) compressed, measured, so
#: 1e9 ticks is a 50-110 GB file
MAX_TICKS = 1e9


class ConfigError(ValueError):
    """A bad config, override, file or id: one line, shown to the user as is (exit code 2)."""


# ---------------------------------------------------------------- sections


class InitialState(Strict):
    position: float = Field(0.0, description="x1 [m]")
    velocity: float = Field(0.0, description="x2 [m/s]")
    load_pressure: float = Field(0.0, description="PL [Pa]")
    valve_position: float = Field(0.0, description="xv [m]")


@functools.lru_cache(maxsize=64)
def _parameters(param_set: str, overrides: tuple) -> PlantParams:
    return PARAM_SETS[param_set].replace(**{k: v for k, v, _ in overrides})


class PlantConfig(Strict):
    model: str = Field("detailed", description="`detailed` (Fig. 2.4 chain, MODEL.md §2.2) or `reduced` (eq. 2.3); "
                       "any plant of hydrocli.model.plants.PLANTS")
    param_set: Literal[tuple(PARAM_SETS)] = "thesis_rig"  # type: ignore[valid-type]
    params: dict[str, float] = Field(default_factory=dict, description="overrides of the parameter set, SI")
    valve: Literal["second_order", "first_order"] = Field(
        "second_order", description="detailed only; the reduced model's valve is first order")
    spring: Literal["linear", "contact"] = Field("linear", description="detailed only; reduced is linear")
    initial: Union[Literal["equilibrium", "operating_point"], InitialState] = Field(
        "equilibrium", description="equilibrium: at rest, PL = 0; operating_point: at rest at the reference "
        "offset's operating point (hydrocli.model.plants.operating_point); or a mapping of the states")

    @model_validator(mode="before")
    @classmethod
    def _model_options(cls, v):
        # the reduced model (eq. 2.3) has a first-order valve and a linear spring and nothing else:
        # fill those in, and refuse options it would silently ignore
        if isinstance(v, dict) and v.get("model") == "reduced":
            v = dict(v)
            v.setdefault("valve", "first_order")
            if v["valve"] != "first_order":
                raise _KeyedError(("plant", "valve"), f"the reduced model (eq. 2.3) has a first-order valve; "
                                  f"got {v['valve']!r} (allowed: first_order)")
            if v.get("spring", "linear") != "linear":
                raise _KeyedError(("plant", "spring"), f"the reduced model (eq. 2.3) has a linear spring; "
                                  f"got {v['spring']!r} (allowed: linear)")
            unused = sorted(set(v.get("params") or {}) & DETAILED_ONLY)
            if unused:
                raise _KeyedError(("plant", "params", unused[0]), "has no effect on the reduced model (eq. 2.3) "
                                  "(use plant.model: detailed)")
        elif isinstance(v, dict) and isinstance(v.get("params"), dict):
            unused = sorted(set(v["params"]) & REDUCED_ONLY)
            if unused:
                raise _KeyedError(("plant", "params", unused[0]), "has no effect on the detailed model "
                                  "(its damping is the friction model's f_v) (use plant.model: reduced)")
        return v

    @field_validator("model", mode="before")
    @classmethod
    def _registered_plant(cls, v):
        # the registry, not a list written here: a new plant is its module and its entry in PLANTS
        if not isinstance(v, str) or v not in PLANTS:
            raise _KeyedError(("plant", "model"), f"got {v!r} (allowed: {' or '.join(PLANTS)})")
        return v

    @field_validator("params", mode="before")
    @classmethod
    def _known_params(cls, v):
        if not isinstance(v, dict):
            return v
        names = PlantParams.names()
        for key, value in v.items():
            if key not in names:
                raise _KeyedError(("plant", "params", str(key)), _unknown(str(key), names, "parameter"))
            if isinstance(value, bool):
                raise _KeyedError(("plant", "params", str(key)),
                                  f"expected a number [{PlantParams.unit(key)}], got {value!r}")
        return v

    def parameters(self) -> PlantParams:
        """The parameter set with ``params`` applied (a frozen PlantParams, shared: made once per
        distinct set and overrides; the build and the metrics of a run ask several times)."""
        # (the sign of each value in the key too: -0.0 == 0.0, and a parameter keeps its own)
        key = tuple(sorted((k, v, math.copysign(1.0, v)) for k, v in self.params.items()))
        return _parameters(self.param_set, key)


class ChannelConfig(Strict):
    gain: float = Field(description="SI per volt")
    offset: float = Field(0.0, description="SI value at 0 V")
    noise: float = Field(0.0, ge=0, description="Gaussian noise standard deviation [V]")
    bits: int = Field(12, ge=2, le=24)
    v_range: float = Field(10.0, gt=0, description="bipolar input range [V]")

    _nonzero = field_validator("gain")(classmethod(lambda cls, v: nonzero_gain(v)))


def _ch(gain: float):
    return Field(default_factory=lambda: ChannelConfig(gain=gain))


_CHANNEL_GAINS = {name: ch.gain for name, ch in DEFAULT_CHANNELS.items()}


#: parameters the detailed model does not use
REDUCED_ONLY = frozenset({"b"})

#: parameters the reduced model does not use
DETAILED_ONLY = frozenset({"x_s", "F_offset", "x_max", "Q_max", "wn2", "c", "xv_max", "rate_limit", "u_sat",
                           "Fs_pos", "Fs_neg", "Fk_pos", "Fk_neg", "f_str", "v_str", "f_v", "v_stick"})


class SensorsConfig(Strict):
    @model_validator(mode="before")
    @classmethod
    def _default_gains(cls, v):
        return fill_defaults(v, {name: {"gain": gain} for name, gain in _CHANNEL_GAINS.items()})

    enabled: bool = Field(False, description="sim: measure through calibration, quantisation and noise")
    position: ChannelConfig = _ch(_CHANNEL_GAINS["position"])
    load_pressure: ChannelConfig = _ch(_CHANNEL_GAINS["load_pressure"])
    valve_position: ChannelConfig = _ch(_CHANNEL_GAINS["valve_position"])

    def channels(self) -> dict[str, Channel]:
        """The three measured channels as sensor-model records (hydrocli.model.sensors)."""
        return {name: Channel(gain=c.gain, offset=c.offset, noise=c.noise, bits=c.bits, v_range=c.v_range)
                for name, c in (("position", self.position), ("load_pressure", self.load_pressure),
                                ("valve_position", self.valve_position))}


class ReferenceConfig(Strict):
    kind: Literal[KINDS] = "sine"  # type: ignore[valid-type]
    quantity: Literal[tuple(QUANTITY_UNITS)] = "voltage"  # type: ignore[valid-type]
    offset: float = 0.0
    amplitude: float = 1.0
    frequency: float = Field(1.0, gt=0, description="Hz (chirp: start frequency)")
    frequency_end: float = Field(10.0, gt=0, description="chirp end frequency [Hz]")
    phase: float = Field(0.0, description="rad")
    file: str | None = Field(None, description="table: CSV of time [s], value [SI]")
    hold: bool = Field(False, description="table: hold the end values where the table does not cover the run "
                       "(otherwise that is an error)")

    @model_validator(mode="before")
    @classmethod
    def _used_keys(cls, v):
        # a key the chosen kind ignores is refused, not silently dropped
        if isinstance(v, dict):
            kind = v.get("kind", "sine")
            used = REFERENCE_KEYS.get(kind) if isinstance(kind, str) else None
            if used is not None:
                for key in v:
                    if key not in used and key in cls.model_fields:
                        raise _KeyedError(("reference", key), f"a {kind} reference does not use it "
                                          f"(allowed for {kind}: {', '.join(sorted(used))})")
        return v

    @model_validator(mode="after")
    def _table_file(self):
        if self.kind == "table" and not self.file:
            raise ValueError("file: required for kind: table (a CSV of time,value)")
        return self


#: the keys each reference kind uses (hydrocli.model.references)
_COMMON_REF = {"kind", "quantity", "offset"}
REFERENCE_KEYS = {
    "constant": _COMMON_REF,
    "sine": _COMMON_REF | {"amplitude", "frequency", "phase"},
    "square": _COMMON_REF | {"amplitude", "frequency", "phase"},
    "chirp": _COMMON_REF | {"amplitude", "frequency", "frequency_end", "phase"},
    "table": _COMMON_REF | {"file", "hold"},
}


class MetricsConfig(Strict):
    settle_time: float = Field(0.0, ge=0, description="metrics use t >= settle_time [s]")


class AutoSubstepsConfig(Strict):
    """``substeps_auto``: settings of ``substeps: auto`` (hydrocli.model.plants.adaptive)."""

    base: int = Field(3, ge=1, le=1000, description="equal RK4 substeps per period where the plant is smooth")
    max: int = Field(96, ge=1, le=100000, description="finest grid T/max where a substep is refined")
    tol: float = Field(1e-6, gt=0, description="error per refined substep, relative to x_max, Q_max/A, Ps, "
                       "xv_max")

    @model_validator(mode="after")
    def _max_above_base(self):
        if self.max < self.base:
            raise _KeyedError(("substeps_auto", "max"), f"must be >= base ({self.base}), got {self.max}")
        return self


class SimBackendConfig(Strict):
    type: Literal["sim"] = "sim"


#: backend.type: sim (the plant integrated in model time) | daq (a rig: hydrocli.backends.daq_config)
BackendConfig = Annotated[Union[SimBackendConfig, DaqBackendConfig], Field(discriminator="type")]
#: backend.type -> its section
BACKENDS = {"sim": SimBackendConfig, "daq": DaqBackendConfig}

ControllerConfig = Annotated[
    Union[tuple(cls.Config for cls in REGISTRY.values())],  # type: ignore[misc]
    Field(discriminator="type"),
]


#: a config's name (it names its runs; a sweep's id is one too: hydrocli.sweep.spec)
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"
NAME_MAX = 80


class ExperimentConfig(Strict):
    name: str = Field(pattern=NAME_PATTERN, max_length=NAME_MAX)
    description: str = ""
    duration: float = Field(10.0, gt=0, description="s")
    rate: float = Field(1000.0, gt=0, description="Hz")
    substeps: Union[int, Literal["auto"]] = Field(
        10, description="RK4 substeps N per period, or auto: refined where the plant is discontinuous")
    substeps_auto: Optional[AutoSubstepsConfig] = Field(None, description="settings of substeps: auto")
    seed: int = Field(0, ge=0, lt=2**63)
    command_limit: float = Field(9.95, gt=0, description="controller output clip [V] (C code)")
    backend: BackendConfig = Field(default_factory=SimBackendConfig)
    plant: PlantConfig = Field(default_factory=PlantConfig)
    sensors: SensorsConfig = Field(default_factory=SensorsConfig)
    reference: ReferenceConfig = Field(default_factory=ReferenceConfig)
    controller: ControllerConfig = Field(default_factory=lambda: REGISTRY["open_loop"].Config(type="open_loop"))
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)

    @field_validator("substeps", mode="before")
    @classmethod
    def _substeps(cls, v: Any) -> Any:
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        if v == "auto":
            return v
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"expected an integer or auto, got {v!r} (allowed: 1..10000, auto)")
        if v < 1:
            raise ValueError(f"must be >= 1, got {v}")
        if v > 10000:
            raise ValueError(f"must be <= 10000, got {v}")
        return v

    @model_validator(mode="before")
    @classmethod
    def _auto_settings(cls, v: Any) -> Any:
        # substeps_auto is filled in for substeps: auto and refused (it would do nothing) otherwise
        if isinstance(v, dict):
            if v.get("substeps") == "auto":
                v = {**v, "substeps_auto": v.get("substeps_auto") or {}}
            elif v.get("substeps_auto") is not None:
                raise _KeyedError(("substeps_auto",), "has no effect with a fixed number of substeps "
                                  f"({v.get('substeps', 10)!r}; use substeps: auto)")
        return v

    @field_validator("backend", mode="before")
    @classmethod
    def _backend_shorthand(cls, v: Any) -> Any:
        return {"type": v} if isinstance(v, str) else v

    @property
    def T(self) -> float:
        return 1.0 / self.rate

    @property
    def n_ticks(self) -> int:
        """Ticks t_k = k*T for k = 0 .. n-1, covering [0, duration)."""
        return int(math.floor(self.duration * self.rate + 1e-9))

    @model_validator(mode="after")
    def _cross_checks(self):
        ctl = REGISTRY[self.controller.type]
        if self.reference.quantity not in ctl.quantities:
            raise _KeyedError(("reference", "quantity"),
                              f"controller {ctl.name} tracks {' or '.join(ctl.quantities)}, "
                              f"got {self.reference.quantity!r} (allowed: {', '.join(ctl.quantities)})")
        if self.duration * self.rate > MAX_TICKS:
            raise _KeyedError(("duration",), f"{self.duration:g} s at {self.rate:g} Hz is more than "
                              f"{MAX_TICKS:.0e} ticks (a 50-110 GB run file); split the experiment or lower the rate",
                              also=(("rate",),))
        pf = getattr(self.controller, "pressure_filter", None)
        if pf is not None and pf.enabled and not pf.cutoff < self.rate / 2:
            raise _KeyedError(("controller", "pressure_filter", "cutoff"),
                              f"must be below half the loop rate ({self.rate / 2:g} Hz), got {pf.cutoff:g}",
                              also=(("rate",),))
        vel = getattr(self.controller, "velocity", None)
        if vel is not None and vel.cutoff * self.T > 50:
            raise _KeyedError(("controller", "velocity", "cutoff"),
                              f"{vel.cutoff:g} rad/s is far above the loop rate; allowed: cutoff*T <= 50",
                              also=(("rate",),))
        if backend_registry.traits(self.backend.type).kind == backend_registry.HARDWARE:
            # a rig has no true states and runs in wall-clock time at the sampled rate
            if vel is not None and vel.estimator == "true":
                raise _KeyedError(("controller", "velocity", "estimator"),
                                  "true needs the plant's true velocity, which a rig does not have "
                                  "(backend.type: daq) (allowed: lpd, observer)", also=(("backend",),))
            if getattr(self.controller, "timing", "sampled") == "continuous":
                raise _KeyedError(("controller", "timing"), "continuous is a simulation-only idealisation; "
                                  "a rig runs sampled at the loop rate (allowed: sampled)", also=(("backend",),))
        if self.n_ticks < 2:
            raise _KeyedError(("duration",), f"gives {self.n_ticks} ticks at rate {self.rate:g} Hz; need >= 2",
                              also=(("rate",),))
        try:
            P = self.plant.parameters()
        except ValueError as exc:
            name = str(exc).split(":", 1)[0]
            raise _KeyedError(("plant", "params", name), str(exc).split(":", 1)[1].strip())
        self._plausible(P)
        _timing_and_start_checks(self)
        return self

    def _plausible(self, P: PlantParams) -> None:
        """Values that validate but make no sense on this plant and loop: refused with the limit."""
        ref = self.reference
        nyquist = self.rate / 2
        used = REFERENCE_KEYS[ref.kind]
        for key in ("frequency", "frequency_end"):
            if key in used and not getattr(ref, key) < nyquist:
                raise _KeyedError(("reference", key), f"must be below half the loop rate ({nyquist:g} Hz), "
                                  f"got {getattr(ref, key):g}", also=(("rate",),))
        init = self.plant.initial
        if not isinstance(init, str):
            for key, limit, name in (("position", P.x_max, "x_max"), ("valve_position", P.xv_max, "xv_max"),
                                     ("load_pressure", P.Ps, "Ps")):
                value = getattr(init, key)
                if abs(value) > limit:
                    raise _KeyedError(("plant", "initial", key), f"{value:g} is beyond the plant's limit "
                                      f"(allowed: |{key}| <= {name} = {limit:g} {PlantParams.unit(name)})")
        # (a voltage reference beyond the command limit is legal: the engine clips it, on purpose)
        limits = {"position": (P.x_max, "x_max"), "pressure": (P.Ps, "Ps"), "force": (P.Ps * P.A, "Ps*A")}
        if ref.quantity in limits and ref.kind != "table":
            limit, name = limits[ref.quantity]
            peak = abs(ref.offset) + (abs(ref.amplitude) if "amplitude" in used else 0.0)
            if peak > limit:
                unit = QUANTITY_UNITS[ref.quantity]
                raise _KeyedError(("reference", "amplitude" if "amplitude" in used else "offset"),
                                  f"the reference reaches {peak:g} {unit}, beyond the plant's limit "
                                  f"(allowed: |offset| + |amplitude| <= {name} = {limit:g} {unit})",
                                  also=(("reference", "offset"), ("reference", "amplitude"), ("plant", "params")))

    # ------------------------------------------------------------ the table a table reference reads
    _table: tuple = PrivateAttr(default=())
    _table_sha256: str = PrivateAttr(default="")

    @property
    def table(self) -> tuple[tuple[float, float], ...]:
        """The (time, value) rows of a ``table`` reference, as validated (empty otherwise)."""
        return self._table

    @property
    def table_sha256(self) -> str:
        """sha256 of the table file's bytes as read at validation ('' if not a table)."""
        return self._table_sha256

    def resolved(self) -> dict:
        """Every key with its value, defaults filled in, as plain data that validates again as it
        is: reference keys the kind does not use are left out, and substeps_auto only where it
        applies (so a fixed-N config resolves as before auto existed)."""
        doc = self.model_dump(mode="json", exclude={"substeps_auto"} if self.substeps_auto is None else None)
        used = REFERENCE_KEYS[self.reference.kind]
        doc["reference"] = {k: v for k, v in doc["reference"].items() if k in used}
        return doc

    def resolved_yaml(self, doc: dict | None = None) -> str:
        """``resolved()`` (or ``doc``, that dict already made) as YAML: the text stored in every
        run.  libyaml's emitter when PyYAML has it (4x faster; the same text: the representer is
        the same Python code, checked on every shipped preset)."""
        return yaml.dump(self.resolved() if doc is None else doc,
                         Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), sort_keys=False)

    def sha256(self) -> str:
        return hashlib.sha256(self.resolved_yaml().encode()).hexdigest()


def _timing_and_start_checks(cfg: "ExperimentConfig") -> None:
    """Continuous controller timing has no sensors (MODEL.md §5); the operating point needs a
    pressure, force or position reference (hydrocli.model.plants.operating_point)."""

    if getattr(cfg.controller, "timing", "sampled") == "continuous" and cfg.sensors.enabled:
        raise _KeyedError(("sensors", "enabled"), "sensors do not apply with controller.timing: continuous "
                          "(the law sees the plant's states); set sensors.enabled: false or timing: sampled")
    if getattr(cfg.controller, "timing", "sampled") == "continuous" and cfg.substeps == "auto":
        raise _KeyedError(("substeps",), "auto refines the sampled loop's plant integration; continuous "
                          "timing integrates the closed loop with a fixed N (allowed: an integer >= 1)")
    if cfg.plant.initial == "operating_point":
        try:
            operating_point(cfg.plant.parameters(), cfg.plant.model, cfg.reference.quantity, cfg.reference.offset)
        except ValueError as exc:
            raise _KeyedError(("plant", "initial"), str(exc))


class _KeyedError(ValueError):
    """A cross-field check failure that knows its key path; ``also``: the other keys whose
    values the check compares it with (a message blames the one an override set, if one did:
    ``_blamed``)."""

    def __init__(self, loc: tuple, msg: str, also: tuple = ()):
        super().__init__(msg)
        self.loc = loc
        self.msg = msg
        self.also = tuple(also)


def _blamed(loc: tuple, also: tuple, overridden: dict) -> tuple:
    """``loc``, or the first of the keys ``also`` that a command-line override set when none set
    ``loc`` (the value the user just gave is the one to name)."""
    if not overridden or _override_of(loc, overridden) is not None:
        return loc
    return next((k for k in also if _override_of(k, overridden) is not None), loc)


# ---------------------------------------------------------------- overrides (hydrocli.config.overrides)


def _switch_controller(section: dict, new) -> list[tuple]:
    """Keys of the file's controller section that the new controller type does not have."""
    cls = REGISTRY[new].Config if isinstance(new, str) and new in REGISTRY else None
    return _ov.prune_to_model({k: v for k, v in section.items() if k != "type"}, cls) if cls else []


def _switch_plant(section: dict, new) -> list[tuple]:
    """Options of the file's plant section that the new plant model does not have."""
    params = section.get("params") if isinstance(section.get("params"), dict) else {}
    if new == "reduced":
        out = [(k,) for k in ("valve", "spring") if k in section]
        return out + [("params", k) for k in params if k in DETAILED_ONLY]
    return [("params", k) for k in params if k in REDUCED_ONLY]


def _switch_reference(section: dict, new) -> list[tuple]:
    used = REFERENCE_KEYS.get(new) if isinstance(new, str) else None
    return [(k,) for k in section if used is not None and k not in used]


def _switch_estimator(section: dict, new) -> list[tuple]:
    """An estimator other than the LPD drops the file's ``median`` (the LPD's own filter), as a
    switch of type drops its section's keys: ``controller.velocity.estimator=observer`` on a
    config whose LPD has its median (``median=true`` given with it is still refused)."""
    return [("median",)] if (new is True or new in ("observer", "true")) and "median" in section else []


#: where a parameter file's values go: (config key path, key path inside the file)
PARAMETER_FILE_SLOTS = ((("plant", "params"), ("plant", "params")),
                        (("controller", "model"), ("controller", "model")))

SCHEMA = _ov.Schema(
    root=None,  # set below (ExperimentConfig)
    free_keys={("plant", "params"): PlantParams.names},
    switches={("controller", "type"): _switch_controller, ("plant", "model"): _switch_plant,
              ("reference", "kind"): _switch_reference, ("controller", "velocity", "estimator"): _switch_estimator},
    file_slots=frozenset(slot for slot, _ in PARAMETER_FILE_SLOTS),
)
SCHEMA.root = ExperimentConfig


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b.c=value`` (or ``+``/``++``/``~`` forms) -> (["a","b","c"], the value as Hydra's parser reads it)."""
    try:
        o = _ov.parse(text)
    except _ov.OverrideError as exc:
        raise ConfigError(str(exc)) from None
    return list(o.path), (None if o.op == "delete" and o.value is _ov._MISSING else o.value)


#: the settings whose value is a file's path (the parameter files' slots, ``PARAMETER_FILE_SLOTS``,
#: hold ``{file: ...}``)
_PATHS = (("reference", "file"), ("plant", "params", "file"), ("controller", "model", "file"))


def _absolute(name, folder: Path):
    """``name``, a file's path (a non-empty string), made absolute from ``folder``; anything else as it is."""
    return str((folder / name).absolute()) if isinstance(name, str) and name else name


def from_cwd(o, cwd: Path | None = None):
    """The override ``o`` with a file's path in it (``reference.file``, a parameter file's
    ``plant.params.file`` / ``controller.model.file``, or such a slot given as a mapping with a
    ``file``; a virtual rig's socket, ``backend.address=unix:PATH``) made absolute from the
    working directory ``cwd``: a path on the command line is the shell's, as a path in a
    config file is from the config's folder."""
    def whole(name):
        return _absolute(name, Path(cwd or Path.cwd()))

    if o.path in _PATHS:
        return _ov.Override(o.op, o.path, whole(o.value), o.text)
    if o.path == ("backend", "address") and isinstance(o.value, str) and o.value.startswith("unix:") \
            and len(o.value) > len("unix:"):  # (a served rig's socket: a stored config then finds it from anywhere)
        return _ov.Override(o.op, o.path, "unix:" + whole(o.value[len("unix:"):]), o.text)
    if o.path + ("file",) in _PATHS and isinstance(o.value, dict) and "file" in o.value:
        return _ov.Override(o.op, o.path, {**o.value, "file": whole(o.value["file"])}, o.text)
    return o


def apply_overrides(raw: dict, overrides: list[str], cwd: Path | None = None) -> dict[tuple, str]:
    """Apply override strings to ``raw`` in place; {key path: override text} of what they set.

    A file's path given as an override (``reference.file``, a parameter file's ``file``, a
    virtual rig's socket) is a path from the working directory (``cwd``), not from the config's
    folder (``from_cwd``).
    """
    try:
        parsed = [_ov.parse(t) for t in overrides]
    except _ov.OverrideError as exc:
        raise ConfigError(str(exc)) from None
    fixed = [from_cwd(o, cwd) for o in parsed]
    try:
        return _ov.apply(SCHEMA, raw, fixed)
    except _ov.OverrideError as exc:
        msg = str(exc)
        for o in fixed:
            if len(o.path) >= 2 and o.path[0] == "controller" and f": controller.{o.path[1]}: unknown key" in msg:
                msg += controller_hint(o.path[1])
                break
        raise ConfigError(msg) from None


def controller_hint(part: str) -> str:
    """What to add to 'unknown key' for a key of ``controller`` that only other controller types
    have (``gains`` on an open-loop config): the types to switch to; "" if no type has it."""
    types = sorted(t for t, c in REGISTRY.items() if part in c.Config.model_fields)
    if not types:
        return ""
    verb = "belong" if part.endswith("s") else "belongs"   # gains belong, adaptation belongs
    if len(types) == 1:
        return f"; {part} {verb} to the {types[0]} controller: set controller.type={types[0]}"
    if set(types) == set(REGISTRY) - {"open_loop"}:
        return f"; {part} {verb} to closed-loop controllers: set controller.type to one of {', '.join(types)}"
    return f"; {part} {verb} to the controllers {', '.join(types)}: set controller.type to one of them"


# ---------------------------------------------------------------- error messages


def _unknown(key: str, allowed, what: str = "key") -> str:
    allowed = sorted(allowed)
    close = difflib.get_close_matches(key, allowed, n=1)
    hint = f"; did you mean {close[0]}?" if close else ""
    return f"unknown {what} {short(key)}{hint} (allowed: {', '.join(allowed)})"


def _models(root: type[BaseModel]) -> dict[str, type[BaseModel]]:
    """Every config section model reachable from ``root``, by class name (pydantic names a
    union branch by its class in an error's location)."""
    from typing import get_args

    out: dict[str, type[BaseModel]] = {}
    todo = [root]
    while todo:
        m = todo.pop()
        if m.__name__ in out:
            continue
        out[m.__name__] = m
        for f in m.model_fields.values():
            stack = [f.annotation]
            while stack:
                a = stack.pop()
                if isinstance(a, type) and issubclass(a, BaseModel):
                    todo.append(a)
                else:
                    stack.extend(get_args(a))
    return out


_MODELS = _models(ExperimentConfig)


def _is_tag(loc: tuple, i: int) -> bool:
    """Is loc[i] a part pydantic adds (a union branch), not a key?"""
    part = loc[i]
    if not isinstance(part, str):
        return False
    if part.startswith("literal[") or part in _MODELS:
        return True
    if i == 1 and loc[0] == "backend" and part in BACKENDS:
        return True
    return i > 0 and loc[i - 1] == "controller" and part in REGISTRY


def _clean(loc: tuple) -> tuple:
    return tuple(p for i, p in enumerate(loc) if not _is_tag(loc, i))


def _model_at(loc: tuple):
    """The model class at the end of an error location (branch tags followed), or None."""
    cur: Any = ExperimentConfig
    for i, part in enumerate(loc):
        if isinstance(part, str) and part in _MODELS and _is_tag(loc, i):
            cur = _MODELS[part]
            continue
        if i > 0 and loc[i - 1] == "controller" and part in REGISTRY:
            cur = REGISTRY[part].Config
            continue
        if i == 1 and loc[0] == "backend" and part in BACKENDS:
            cur = BACKENDS[part]
            continue
        if not (isinstance(cur, type) and issubclass(cur, BaseModel)):
            return None
        f = cur.model_fields.get(part) if isinstance(part, str) else None
        if f is None:
            return None
        b = _ov.branch(f, _ov._MISSING)
        cur = b if isinstance(b, type) else _first_model(f.annotation)
    return cur


def _first_model(ann):
    from typing import get_args

    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for a in get_args(ann):
        m = _first_model(a)
        if m is not None:
            return m
    return None


def _union_prefix(loc: tuple) -> tuple | None:
    """The location of the union field a branch error belongs to (loc up to its branch tag)."""
    for i in range(len(loc)):
        if isinstance(loc[i], str) and (loc[i].startswith("literal[") or loc[i] in _MODELS) and _is_tag(loc, i):
            return loc[:i]
    return None


def _pick(errs: list[dict]) -> dict:
    """The one error to show: a bad controller tag, else an unknown key, else the error inside
    the branch the user meant (a mapping where 'a literal or a mapping' is allowed)."""
    for e in errs:
        if e.get("type") in ("union_tag_invalid", "union_tag_not_found"):
            return e
    keep = []
    for e in errs:
        loc = tuple(e.get("loc", ()))
        pre = _union_prefix(loc)
        if e.get("type") == "literal_error" and pre is not None and isinstance(e.get("input"), dict):
            siblings = [x for x in errs if x is not e and _union_prefix(tuple(x.get("loc", ()))) == pre]
            if siblings:
                continue  # the user gave a mapping: the literal branch is not what they meant
        if e.get("type") in ("model_type", "dict_type") and pre is not None and any(
                x.get("type") == "literal_error" and _union_prefix(tuple(x.get("loc", ()))) == pre for x in errs):
            continue  # a scalar where a literal or a mapping goes: the literal error says both
        keep.append(e)
    keep = keep or errs
    for e in keep:
        if e.get("type") == "extra_forbidden":
            return e
    return keep[0]


def _format_error(err: dict, errs: list[dict]) -> tuple[tuple, str]:
    loc = tuple(err.get("loc", ()))
    typ = err.get("type", "")
    loc_c = _clean(loc)
    ctx = err.get("ctx") or {}
    inp = err.get("input")
    got = short(inp)
    if typ == "extra_forbidden":
        parent = _model_at(loc[:-1])
        allowed = list(parent.model_fields) if parent is not None else []
        hint = controller_hint(str(loc[-1])) if len(loc_c) == 2 and loc_c[0] == "controller" else ""
        return loc_c, _unknown(str(loc[-1]), allowed) + hint
    if typ in ("union_tag_invalid", "union_tag_not_found") and loc[:1] == ("backend",):
        return ("backend", "type"), f"got {ctx.get('tag')!r} (allowed: {', '.join(BACKENDS)})" \
            if typ == "union_tag_invalid" else f"missing (allowed: {', '.join(BACKENDS)})"
    if typ == "union_tag_invalid":
        allowed = ", ".join(sorted(REGISTRY))
        return loc_c + ("type",), f"unknown controller {short(ctx.get('tag'))} (allowed: {allowed})"
    if typ == "union_tag_not_found":
        return loc_c + ("type",), f"missing (allowed: {', '.join(sorted(REGISTRY))})"
    if typ == "literal_error":
        exp = str(ctx.get("expected", "")).replace(chr(39), "")
        pre = _union_prefix(loc)
        branch = next((_MODELS[str(x["loc"][len(pre)])] for x in errs if pre is not None and x is not err
                       and _union_prefix(tuple(x.get("loc", ()))) == pre and str(x["loc"][len(pre)]) in _MODELS),
                      None)
        value = err.get("input")  # (the closest allowed value: a typo of a literal)
        close = difflib.get_close_matches(value, [c.strip() for c in exp.replace(" or ", ",").split(",")], n=1) \
            if isinstance(value, str) else []
        if branch is not None:
            exp += f", or a mapping of {', '.join(branch.model_fields)}"
        hint = f"; did you mean {close[0]}?" if close else ""
        return loc_c, f"got {got}{hint} (allowed: {exp})"
    if typ in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}[typ]
        bound = next(iter(ctx.values()), "")
        return loc_c, f"must be {op} {bound}, got {got}"
    if typ == "missing":
        return loc_c, "required key is missing"
    if typ in ("float_parsing", "float_type", "int_parsing", "int_type", "int_from_float", "bool_parsing",
               "bool_type", "string_type", "dict_type", "model_type", "finite_number", "model_attributes_type",
               "int_parsing_size"):
        want = {"float": "a number", "int": "an integer", "bool": "true or false", "string": "a string",
                "dict": "a mapping", "model": "a mapping", "finite": "a finite number"}[typ.split("_")[0]]
        if typ in ("model_type", "dict_type", "model_attributes_type"):
            m = _model_at(loc)
            if m is not None:
                want = f"a mapping of {', '.join(m.model_fields)}"
        return loc_c, f"expected {want}, got {got}"
    if typ == "string_pattern_mismatch":
        return loc_c, f"got {got}; use letters, digits, '_', '-', '.' (it names the run)"
    if typ == "string_too_long":
        return loc_c, f"got {len(str(inp))} characters (allowed: at most {ctx.get('max_length')})"
    if typ == "value_error":
        return loc_c, short(str(ctx.get("error", err.get("msg", ""))), 300).strip("'\"")
    return loc_c, short(err.get("msg", "invalid"), 200).strip("'\"")


#: the longest message a config error may have [characters]
MAX_MESSAGE = 500



def expand_parameter_files(raw: dict, base_dir: Path | None, source: str, lines: dict | None = None,
                           overridden: dict | None = None) -> None:
    """``plant.params: {file: fit.yaml, k: 2e4}`` and ``controller.model: {file: fit.yaml}``:
    take the mapping at the same path of the parameter file (as ``hydroservo identify`` writes
    it), keys given beside ``file`` win.  The path is relative to the config; the stored
    resolved config holds the values, not the file name.  A message names the override that
    gave the file (``overridden``), else the config's line (``lines``), as ``_where`` does."""
    for cfg_path, file_path in PARAMETER_FILE_SLOTS:
        node = raw
        for key in cfg_path[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
        slot = node.get(cfg_path[-1]) if isinstance(node, dict) else None
        if not (isinstance(slot, dict) and "file" in slot):
            continue
        where = ".".join(cfg_path) + ".file"
        at = _where(source, lines or {}, cfg_path + ("file",), overridden)
        name = slot["file"]
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{at}{where}: expected a path to a parameter file (hydroservo identify writes one)")
        fp = Path(name)
        if not fp.is_absolute() and base_dir is not None:
            fp = base_dir / fp
        try:
            data = yaml.safe_load(fp.read_text())
        except OSError as exc:
            rel = f": {fp} (a relative path is read from the config's folder; give it whole)" \
                if not Path(name).is_absolute() and base_dir is not None else ""
            raise ConfigError(f"{at}{where}: cannot read {name!r} ({exc.strerror}){rel}") from None
        except yaml.YAMLError:
            raise ConfigError(f"{at}{where}: {name!r} is not valid YAML") from None
        values = data
        for key in file_path:
            values = values.get(key) if isinstance(values, dict) else None
        if not isinstance(values, dict):
            raise ConfigError(f"{at}{where}: {name!r} has no mapping {'.'.join(file_path)} "
                              "(a parameter file from hydroservo identify has one)")
        node[cfg_path[-1]] = {**values, **{k: v for k, v in slot.items() if k != "file"}}


def _override_of(loc: tuple, overridden: dict | None) -> str | None:
    """The text of the command-line override that set ``loc``, a key above it or one below it
    (``overridden``: {key path: override text}), or None."""
    key = tuple(map(str, loc))
    for path, text in (overridden or {}).items():
        n = min(len(path), len(key))
        if path[:n] == key[:n]:
            return text
    return None


def _where(source: str, lines: dict, loc: tuple, overridden: dict | None = None) -> str:
    text = _override_of(loc, overridden)
    if text is not None:
        return f"override {short(text)}: "
    for n in range(len(loc), 0, -1):
        if tuple(map(str, loc[:n])) in lines:
            return f"{source}:{lines[tuple(map(str, loc[:n]))]}: "
    return f"{source}: "


def _error(source: str, lines: dict, loc: tuple, msg: str, overridden: dict | None = None) -> ConfigError:
    text = _where(source, lines, loc, overridden) + ".".join(map(str, loc)) + ": " + msg
    text = " ".join(text.split())  # one line, whatever a value held
    return ConfigError(text if len(text) <= MAX_MESSAGE else text[:MAX_MESSAGE - 4] + " ...")


# ---------------------------------------------------------------- validation and loading


def validate_dict(raw: Any, source: str = "<config>", lines: dict | None = None,
                  base_dir: Path | None = None, check_files: bool = True,
                  overridden: dict[tuple, str] | None = None,
                  table: tuple | None = None) -> ExperimentConfig:
    """Validate a config mapping; ConfigError with one line on any problem.

    ``lines`` maps key paths to file lines, ``overridden`` key paths to the command-line
    override that set them, so a message points at where the bad value came from.  A table
    reference's CSV is read (``check_files``) and must cover the run unless
    ``reference.hold``; ``table`` gives its rows instead (a stored run's own table).
    """
    lines = lines or {}
    overridden = overridden or {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: the config must be a YAML mapping of keys (name, duration, plant, ...)")
    expand_parameter_files(raw, base_dir, source, lines, overridden)
    ref = raw.get("reference")
    if isinstance(ref, dict) and ref.get("kind") == "table" and isinstance(ref.get("file"), str) \
            and base_dir is not None:
        fp = Path(ref["file"])
        if not fp.is_absolute():
            ref["file"] = str((base_dir / fp).absolute())
    try:
        cfg = ExperimentConfig.model_validate(raw)
    except ValidationError as exc:
        errs = exc.errors(include_url=False)
        err = _pick(errs)
        loc, msg = _format_error(err, errs)
        e = err.get("ctx", {}).get("error") if err.get("type") == "value_error" else None
        keyed = None  # (the key the check is about, and the keys it was judged against)
        if isinstance(e, (_KeyedError, _Keyed)):
            keyed = tuple(e.loc), tuple(getattr(e, "also", ()))
        elif isinstance(e, FieldError):  # (a section's check on one of its fields, BoolNumberError too)
            keyed = loc + (e.field,), tuple(loc + (a,) for a in e.also)
        if keyed is not None:
            key, also = keyed
            loc, msg = _blamed(key, also, overridden), e.msg
            if loc != key:  # (the override named; the key the check is about said too)
                msg = f"with it, {'.'.join(map(str, key))}: {msg}"
        raise _error(source, lines, loc, msg, overridden) from None
    except RecursionError:
        raise ConfigError(f"{source}: nested too deeply to validate") from None
    if cfg.reference.kind == "table":
        if table is not None:
            rows, sha = tuple(tuple(map(float, r)) for r in table), ""
        elif check_files:
            try:
                rows, sha = read_table(Path(cfg.reference.file))
            except ValueError as exc:
                raise _error(source, lines, ("reference", "file"), str(exc), overridden) from None
        else:
            rows, sha = (), ""
        if rows and not cfg.reference.hold:
            t_last = (cfg.n_ticks - 1) * cfg.T
            tol = 1e-9 * max(1.0, t_last)  # times written as decimal text: k*T to the last digit
            if rows[0][0] > tol or rows[-1][0] < t_last - tol:
                raise _error(source, lines, ("reference", "file"),
                             f"the table covers {rows[0][0]:g} .. {rows[-1][0]:g} s but the run needs 0 .. "
                             f"{t_last:g} s (extend the table, shorten duration, or set reference.hold: true "
                             "to hold its end values)", overridden)
        if rows:
            limits = cfg.plant.parameters()
            lim = {"position": limits.x_max, "pressure": limits.Ps, "force": limits.Ps * limits.A}
            peak = max(abs(v + cfg.reference.offset) for _, v in rows)
            if cfg.reference.quantity in lim and peak > lim[cfg.reference.quantity]:
                raise _error(source, lines, ("reference", "file"),
                             f"the table reaches {peak:g} {QUANTITY_UNITS[cfg.reference.quantity]}, beyond the "
                             f"plant's limit {lim[cfg.reference.quantity]:g}", overridden)
        cfg._table, cfg._table_sha256 = rows, sha
    return cfg


def read_yaml(path: Path) -> tuple[Any, dict[tuple, int]]:
    """(document, {key path: line}) of a config file: a regular file of at most 1 MiB,
    UTF-8, through the bounded loader of hydrocli.core.inputs.  ConfigError on any problem."""
    try:
        text = decode(read_file(path, "config file", MAX_CONFIG_BYTES), path, "YAML config file")
        return load_yaml(text, str(path))
    except InputError as exc:
        raise ConfigError(str(exc)) from None


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def merge_base(raw: Any, path: Path, _seen: tuple = ()) -> Any:
    """``base: other.yaml`` (relative to the file; or a preset's name, ``base: rig_ch4_pressure_tracking``,
    where no such file is there): the other file's keys, then this file's on top (mappings
    merged key by key, anything else replaced).  A base may have its own base.  The paths of
    files a base names (``reference.file``, a parameter file's ``file``) are from the base's
    own folder, as they are when it is loaded itself."""
    if not isinstance(raw, dict) or "base" not in raw:
        return raw
    ref = raw.pop("base")
    if not isinstance(ref, str) or not ref:
        raise ConfigError(f"{path}: base: expected the path of another config file, got {ref!r}")
    bpath = (path.parent / ref).resolve()
    if not bpath.exists() and "/" not in ref and Path(ref).suffix == "":
        found = _presets.find(ref)  # (a preset's name, as the command line takes it)
        if found is not None:
            bpath = Path(found).resolve()
    if bpath in _seen or bpath == path.resolve():
        raise ConfigError(f"{path}: base: {ref!r} is a cycle of base files")
    if not bpath.exists():  # (where it was looked for, from the file that names it: the one to fix)
        preset = " or a preset of that name" if "/" not in ref and Path(ref).suffix == "" else ""
        raise ConfigError(f"{path}: base: {ref}: no such config file{preset} (looked for {bpath}, the path "
                          f"from that file's folder)")
    try:
        braw, _ = read_yaml(bpath)
    except ConfigError as exc:  # (the file that names it first: which one to fix)
        raise ConfigError(f"{path}: base: {ref}{_after_path(str(exc), bpath)}") from None
    if not isinstance(braw, dict):
        raise ConfigError(f"{bpath}: the base config must be a YAML mapping of keys")
    braw = merge_base(braw, bpath, _seen + (path.resolve(),))
    _files_from(braw, bpath.parent)
    return _deep_merge(braw, raw)


def _after_path(text: str, path: Path) -> str:
    """A reader's error about ``path`` from just after the path (``: no such ...``, ``:2: ...``),
    or ``: <text>`` when it does not begin with it."""
    head = str(path)
    return text[len(head):] if text.startswith(head + ":") else f": {text}"


def _files_from(raw: dict, folder: Path) -> None:
    """The relative paths of the files ``raw`` names (``_PATHS``) made absolute from ``folder``."""
    for keys in _PATHS:
        node = raw
        for k in keys[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
        if isinstance(node, dict) and keys[-1] in node:
            node[keys[-1]] = _absolute(node[keys[-1]], folder)


def load_config(path: str | Path, overrides: list[str] | None = None) -> ExperimentConfig:
    """Read, override and validate a YAML experiment file (``base:`` see ``merge_base``).

    ``path`` is a file, or a bare preset name (``ch2_open_loop_sine``: hydrocli.core.presets)."""
    try:
        path = _presets.resolve(path)
    except _presets.PresetError as exc:
        raise ConfigError(str(exc)) from None
    raw, lines = read_yaml(path)
    if raw is None:
        raise ConfigError(f"{path}: the file is empty; a config needs at least 'name'")
    if isinstance(raw, dict) and "config" in raw:  # (as hydrocli.sweep.spec tells a sweep file: no config has it)
        raise ConfigError(f"{path}: a sweep file (config: at its top), not an experiment config: run its points "
                          f"with hydroservo sweep {path}")
    raw = merge_base(raw, path)
    overridden: dict[tuple, str] = {}
    if isinstance(raw, dict):
        overridden = apply_overrides(raw, list(overrides or []))
    return validate_dict(raw, str(path), lines, base_dir=path.parent, overridden=overridden)


def from_yaml_text(text: str, source: str = "<stored config>", table: tuple | None = None) -> ExperimentConfig:
    """Re-validate a stored resolved config (hydroservo show / plot / rerun).

    A table reference's CSV is not re-read: pass the run's stored ``table`` to get it back.
    """
    try:
        raw, _ = load_yaml(text, source)
    except InputError:
        raise ConfigError(f"{source}: the stored config is not valid YAML") from None
    return validate_dict(raw, source, check_files=False, table=table)


__all__ = ["ConfigError", "ExperimentConfig", "load_config", "from_yaml_text", "validate_dict",
           "apply_overrides", "parse_override", "read_yaml", "SCHEMA"]
