"""The experiment config language: YAML, validated in full before anything runs.

``load_config(path, overrides)`` reads the file, applies dotted overrides
(``plant.params.k=20000``, ``duration=5``; ``+a.b=v`` is accepted as well),
validates everything with pydantic (unknown keys are errors), and returns an
``ExperimentConfig``.  Any problem raises ``ConfigError`` whose message is one
line: ``file:LINE: key.path: what is wrong (allowed: ...)``.
"""

from __future__ import annotations

import difflib
import hashlib
import math
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

import yaml
from pydantic import Field, ValidationError, field_validator, model_validator

from hydrocli.backends.daq_config import DaqBackendConfig, _Keyed
from hydrocli.controllers import REGISTRY
from hydrocli.params import PARAM_SETS, PlantParams
from hydrocli.references import KINDS, QUANTITY_UNITS, load_table
from hydrocli.schema import BoolNumberError, Strict
from hydrocli.sensors import DEFAULT_CHANNELS, Channel


#: the longest run, in ticks (11.6 days at 1 kHz).  Memory no longer limits it (the engine
#: streams its rows to the run file in blocks, issue 6); the disk does: a tick takes 52 bytes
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


class PlantConfig(Strict):
    model: Literal["reduced", "detailed"] = "detailed"
    param_set: Literal[tuple(PARAM_SETS)] = "thesis_rig"  # type: ignore[valid-type]
    params: dict[str, float] = Field(default_factory=dict, description="overrides of the parameter set, SI")
    valve: Literal["second_order", "first_order"] = Field(
        "second_order", description="detailed only; the reduced model's valve is first order")
    spring: Literal["linear", "contact"] = Field("linear", description="detailed only; reduced is linear")
    initial: Union[Literal["equilibrium", "operating_point"], InitialState] = Field(
        "equilibrium", description="equilibrium: at rest, PL = 0; operating_point: at rest at the reference "
        "offset's operating point (hydrocli.plants.operating_point); or a mapping of the states")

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
        return PARAM_SETS[self.param_set].replace(**self.params)


class ChannelConfig(Strict):
    gain: float = Field(description="SI per volt")
    offset: float = Field(0.0, description="SI value at 0 V")
    noise: float = Field(0.0, ge=0, description="Gaussian noise standard deviation [V]")
    bits: int = Field(12, ge=2, le=24)
    v_range: float = Field(10.0, gt=0, description="bipolar input range [V]")

    @field_validator("gain")
    @classmethod
    def _nonzero(cls, v: float) -> float:
        if v == 0:
            raise ValueError("must be non-zero [SI/V]")
        return v


def _ch(gain: float):
    return Field(default_factory=lambda: ChannelConfig(gain=gain))


_CHANNEL_GAINS = {name: ch.gain for name, ch in DEFAULT_CHANNELS.items()}


#: parameters the reduced model does not use
DETAILED_ONLY = frozenset({"x_s", "F_offset", "x_max", "Q_max", "wn2", "c", "xv_max", "rate_limit", "u_sat",
                           "Fs_pos", "Fs_neg", "Fk_pos", "Fk_neg", "f_str", "v_str", "f_v", "v_stick"})


class SensorsConfig(Strict):
    @model_validator(mode="before")
    @classmethod
    def _default_gains(cls, v):
        # overriding one field of a channel (sensors.load_pressure.noise=0.01) keeps its calibration
        if isinstance(v, dict):
            v = dict(v)
            for name, gain in _CHANNEL_GAINS.items():
                if isinstance(v.get(name), dict) and "gain" not in v[name]:
                    v[name] = {"gain": gain, **v[name]}
        return v

    enabled: bool = Field(False, description="sim: measure through calibration, quantisation and noise")
    position: ChannelConfig = _ch(_CHANNEL_GAINS["position"])
    load_pressure: ChannelConfig = _ch(_CHANNEL_GAINS["load_pressure"])
    valve_position: ChannelConfig = _ch(_CHANNEL_GAINS["valve_position"])

    def channels(self) -> dict[str, Channel]:
        """The three measured channels as sensor-model records (hydrocli.sensors)."""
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

    @model_validator(mode="after")
    def _table_file(self):
        if self.kind == "table" and not self.file:
            raise ValueError("file: required for kind: table (a CSV of time,value)")
        return self


class MetricsConfig(Strict):
    settle_time: float = Field(0.0, ge=0, description="metrics use t >= settle_time [s]")


class AutoSubstepsConfig(Strict):
    """``substeps_auto``: settings of ``substeps: auto`` (hydrocli.plants.adaptive)."""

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


class ExperimentConfig(Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=80)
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
                              f"{MAX_TICKS:.0e} ticks (a 50-110 GB run file); split the experiment or lower the rate")
        pf = getattr(self.controller, "pressure_filter", None)
        if pf is not None and pf.enabled and not pf.cutoff < self.rate / 2:
            raise _KeyedError(("controller", "pressure_filter", "cutoff"),
                              f"must be below half the loop rate ({self.rate / 2:g} Hz), got {pf.cutoff:g}")
        vel = getattr(self.controller, "velocity", None)
        if vel is not None and vel.cutoff * self.T > 50:
            raise _KeyedError(("controller", "velocity", "cutoff"),
                              f"{vel.cutoff:g} rad/s is far above the loop rate; allowed: cutoff*T <= 50")
        if self.backend.type == "daq":
            # a rig has no true states and runs in wall-clock time at the sampled rate
            if vel is not None and vel.estimator == "true":
                raise _KeyedError(("controller", "velocity", "estimator"),
                                  "true needs the plant's true velocity, which a rig does not have "
                                  "(backend.type: daq) (allowed: lpd, observer)")
            if getattr(self.controller, "timing", "sampled") == "continuous":
                raise _KeyedError(("controller", "timing"), "continuous is a simulation-only idealisation; "
                                  "a rig runs sampled at the loop rate (allowed: sampled)")
        if self.n_ticks < 2:
            raise _KeyedError(("duration",), f"gives {self.n_ticks} ticks at rate {self.rate:g} Hz; need >= 2")
        try:
            self.plant.parameters()
        except ValueError as exc:
            name = str(exc).split(":", 1)[0]
            raise _KeyedError(("plant", "params", name), str(exc).split(":", 1)[1].strip())
        _timing_and_start_checks(self)
        return self

    def resolved_yaml(self) -> str:
        # substeps_auto only where it applies, so a fixed-N config resolves as before auto existed
        return yaml.safe_dump(self.model_dump(mode="json",
                                              exclude={"substeps_auto"} if self.substeps_auto is None else None),
                              sort_keys=False)

    def sha256(self) -> str:
        return hashlib.sha256(self.resolved_yaml().encode()).hexdigest()


def _timing_and_start_checks(cfg: "ExperimentConfig") -> None:
    """Continuous controller timing has no sensors (MODEL.md §5); the operating point needs a
    pressure, force or position reference (hydrocli.plants.operating_point)."""
    from hydrocli.plants.operating_point import operating_point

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
    """A cross-field check failure that knows its key path."""

    def __init__(self, loc: tuple, msg: str):
        super().__init__(msg)
        self.loc = loc
        self.msg = msg


# ---------------------------------------------------------------- loading


def _unknown(key: str, allowed, what: str = "key") -> str:
    allowed = sorted(allowed)
    close = difflib.get_close_matches(key, allowed, n=1)
    hint = f"; did you mean {close[0]}?" if close else ""
    return f"unknown {what} {key!r}{hint} (allowed: {', '.join(allowed)})"


class _DuplicateKey(Exception):
    def __init__(self, key: str, line: int):
        self.key, self.line = key, line


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (YAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise _DuplicateKey(str(key), key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _line_map(text: str) -> dict[tuple, int]:
    """Map each key path of the YAML document to its 1-based line."""
    out: dict[tuple, int] = {}
    try:
        root = yaml.compose(text)
    except yaml.YAMLError:
        return out

    def walk(node, path):
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                p = path + (str(k.value),)
                out[p] = k.start_mark.line + 1
                walk(v, p)

    if root is not None:
        walk(root, ())
    return out


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b.c=value`` (or ``+a.b.c=value``) -> (["a","b","c"], parsed YAML value)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected KEY=VALUE, e.g. plant.params.k=20000 or duration=5")
    key, _, raw = text.partition("=")
    key = key.strip().lstrip("+")
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"override {text!r}: empty key; expected a dotted path like plant.params.k")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.split("."), value


def apply_overrides(raw: dict, overrides: list[str]) -> dict:
    for text in overrides:
        path, value = parse_override(text)
        node = raw
        for part in path[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[path[-1]] = value
    return raw


def _model_at(model, loc: tuple):
    """Walk pydantic models along loc; returns the model class at the end or None."""
    from pydantic import BaseModel

    cur = model
    for part in loc:
        if not (isinstance(cur, type) and issubclass(cur, BaseModel)):
            return None
        f = cur.model_fields.get(part) if isinstance(part, str) else None
        if f is None:
            # a union branch in the loc: a controller tag ('open_loop') or a class name ('InitialState')
            cand = [c.Config for c in REGISTRY.values() if c.name == part] + \
                [m for m in _BRANCH_MODELS if m.__name__ == part] + \
                ([BACKENDS[part]] if loc[:1] == ("backend",) and part in BACKENDS else [])
            if cand:
                cur = cand[0]
                continue
            return None
        ann = f.annotation
        cur = _first_model(ann)
    return cur


#: models that appear as one branch of a Union field (pydantic names the branch in the loc)
_BRANCH_MODELS = (InitialState,)
_BRANCH_NAMES = {m.__name__ for m in _BRANCH_MODELS}


def _first_model(ann):
    from typing import get_args

    from pydantic import BaseModel

    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for a in get_args(ann):
        m = _first_model(a)
        if m is not None:
            return m
    return None


def _format_error(err: dict, raw: dict) -> tuple[tuple, str]:
    loc = tuple(err.get("loc", ()))
    typ = err.get("type", "")
    # pydantic puts the discriminator tag ('open_loop') and union branch names in loc
    clean: list = []
    for i, part in enumerate(loc):
        if i > 0 and loc[i - 1] == "controller" and part in REGISTRY:
            continue
        if i == 1 and loc[0] == "backend" and part in BACKENDS:
            continue
        if isinstance(part, str) and (part.startswith("literal[") or part in ("InitialState",)):
            continue
        clean.append(part)
    loc_c = tuple(clean)
    ctx = err.get("ctx") or {}
    inp = err.get("input")
    if typ == "extra_forbidden":
        parent = _model_at(ExperimentConfig, loc[:-1])
        allowed = list(parent.model_fields) if parent is not None else []
        return loc_c, _unknown(str(loc[-1]), allowed)
    if typ in ("union_tag_invalid", "union_tag_not_found") and loc[:1] == ("backend",):
        return ("backend", "type"), f"got {ctx.get('tag')!r} (allowed: {', '.join(BACKENDS)})" \
            if typ == "union_tag_invalid" else f"missing (allowed: {', '.join(BACKENDS)})"
    if typ == "union_tag_invalid":
        allowed = ", ".join(sorted(REGISTRY))
        return loc_c + ("type",), f"unknown controller {ctx.get('tag')!r} (allowed: {allowed})"
    if typ == "union_tag_not_found":
        return loc_c + ("type",), f"missing (allowed: {', '.join(sorted(REGISTRY))})"
    if typ == "literal_error":
        exp = ctx.get("expected", "")
        return loc_c, f"got {inp!r} (allowed: {exp.replace(chr(39), '')})"
    if typ in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}[typ]
        bound = next(iter(ctx.values()), "")
        return loc_c, f"must be {op} {bound}, got {inp!r}"
    if typ == "missing":
        return loc_c, "required key is missing"
    if typ in ("float_parsing", "float_type", "int_parsing", "int_type", "int_from_float", "bool_parsing",
               "bool_type", "string_type", "dict_type", "model_type", "finite_number", "model_attributes_type"):
        want = {"float": "a number", "int": "an integer", "bool": "true or false", "string": "a string",
                "dict": "a mapping", "model": "a mapping", "finite": "a finite number"}[typ.split("_")[0]]
        return loc_c, f"expected {want}, got {inp!r}"
    if typ == "string_pattern_mismatch":
        return loc_c, f"got {inp!r}; use letters, digits, '_', '-', '.' (it names the run)"
    if typ == "value_error":
        msg = str(ctx.get("error", err.get("msg", "")))
        return loc_c, msg
    return loc_c, err.get("msg", "invalid")


def validate_dict(raw: Any, source: str = "<config>", lines: dict | None = None,
                  base_dir: Path | None = None, check_files: bool = True,
                  overridden: dict[tuple, str] | None = None) -> ExperimentConfig:
    """Validate a config mapping; ConfigError with one line on any problem.

    ``lines`` maps key paths to file lines, ``overridden`` key paths to the command-line
    override that set them, so a message points at where the bad value came from.
    """
    lines = lines or {}
    overridden = overridden or {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: the config must be a YAML mapping of keys (name, duration, plant, ...)")
    if raw.get("reference", {}) and isinstance(raw.get("reference"), dict):
        ref = raw["reference"]
        if ref.get("kind") == "table" and isinstance(ref.get("file"), str) and base_dir is not None:
            fp = Path(ref["file"])
            if not fp.is_absolute():
                ref["file"] = str((base_dir / fp).resolve())
    try:
        cfg = ExperimentConfig.model_validate(raw)
    except ValidationError as exc:
        errs = exc.errors(include_url=False)
        # prefer the most specific error: a bad controller tag or unknown key first, then an
        # error inside a mapping branch of a union (plant.initial: {...}) over the literal branch
        err = errs[0]
        branch = [e for e in errs if any(str(p) in _BRANCH_NAMES for p in e.get("loc", ()))]
        if branch and not any(str(p) in _BRANCH_NAMES for p in err.get("loc", ())) and \
                err.get("type") == "literal_error" and isinstance(err.get("input"), dict):
            err = branch[0]
        elif branch and err.get("type") == "literal_error":
            # a scalar where "a literal or a mapping" is allowed: say both
            keys = ", ".join(_BRANCH_MODELS[0].model_fields)
            err = dict(err, ctx={"expected": f"{err['ctx']['expected']}, or a mapping of {keys}"})
        for e in errs:
            if e.get("type") in ("union_tag_invalid", "extra_forbidden"):
                err = e
                break
        loc, msg = _format_error(err, raw)
        if err.get("type") == "value_error" and isinstance(err.get("ctx", {}).get("error"), (_KeyedError, _Keyed)):
            ke = err["ctx"]["error"]
            loc, msg = tuple(ke.loc), ke.msg
        elif err.get("type") == "value_error" and isinstance(err.get("ctx", {}).get("error"), BoolNumberError):
            be = err["ctx"]["error"]
            loc, msg = loc + (be.field,), be.msg
        raise ConfigError(_where(source, lines, loc, overridden) + ".".join(map(str, loc)) + ": " + msg) from None
    if cfg.reference.kind == "table" and check_files:
        try:
            load_table(Path(cfg.reference.file))
        except (OSError, ValueError) as exc:
            loc = ("reference", "file")
            msg = str(exc) if isinstance(exc, ValueError) else f"cannot read {cfg.reference.file!r}: {exc.strerror}"
            raise ConfigError(_where(source, lines, loc, overridden) + "reference.file: " + msg) from None
    return cfg


def _where(source: str, lines: dict, loc: tuple, overridden: dict | None = None) -> str:
    key = tuple(map(str, loc))
    for path, text in (overridden or {}).items():
        n = min(len(path), len(key))
        if path[:n] == key[:n]:
            return f"override {text!r}: "
    for n in range(len(loc), 0, -1):
        if tuple(map(str, loc[:n])) in lines:
            return f"{source}:{lines[tuple(map(str, loc[:n]))]}: "
    return f"{source}: "


def _read_yaml(path: Path):
    """One YAML file as Python data (ConfigError with file:line on any problem)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, expected a YAML config file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text; expected a YAML config file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader), text
    except _DuplicateKey as exc:
        raise ConfigError(f"{path}:{exc.line}: {exc.key}: given twice (each key once)") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        problem = getattr(exc, "problem", None) or "malformed YAML"
        raise ConfigError(f"{where}: malformed YAML: {problem}") from None


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def merge_base(raw: Any, path: Path, _seen: tuple = ()) -> Any:
    """``base: other.yaml`` (relative to the file): the other file's keys, then this file's on
    top (mappings merged key by key, anything else replaced).  A base may have its own base."""
    if not isinstance(raw, dict) or "base" not in raw:
        return raw
    ref = raw.pop("base")
    if not isinstance(ref, str) or not ref:
        raise ConfigError(f"{path}: base: expected the path of another config file, got {ref!r}")
    bpath = (path.parent / ref).resolve()
    if bpath in _seen or bpath == path.resolve():
        raise ConfigError(f"{path}: base: {ref!r} is a cycle of base files")
    braw, _ = _read_yaml(bpath)
    if not isinstance(braw, dict):
        raise ConfigError(f"{bpath}: the base config must be a YAML mapping of keys")
    braw = merge_base(braw, bpath, _seen + (path.resolve(),))
    return _deep_merge(braw, raw)


def load_config(path: str | Path, overrides: list[str] | None = None) -> ExperimentConfig:
    """Read, override and validate a YAML experiment file (``base:`` see ``merge_base``)."""
    path = Path(path)
    raw, text = _read_yaml(path)
    if raw is None:
        raise ConfigError(f"{path}: the file is empty; a config needs at least 'name'")
    raw = merge_base(raw, path)
    overridden: dict[tuple, str] = {}
    if isinstance(raw, dict):
        raw = apply_overrides(raw, list(overrides or []))
        overridden = {tuple(parse_override(o)[0]): o for o in overrides or []}
    return validate_dict(raw, str(path), _line_map(text), base_dir=path.parent, overridden=overridden)


def from_yaml_text(text: str, source: str = "<stored config>") -> ExperimentConfig:
    """Re-validate a stored resolved config (hydroservo show / plot).

    A table reference's CSV is not re-read: the stored run holds the reference it used.
    """
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError:
        raise ConfigError(f"{source}: the stored config is not valid YAML") from None
    return validate_dict(raw, source, check_files=False)


__all__ = ["ConfigError", "ExperimentConfig", "load_config", "from_yaml_text", "validate_dict",
           "apply_overrides", "parse_override"]
