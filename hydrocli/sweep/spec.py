"""A sweep's definition: a base config, its axes, and the points they give.

From the command line (``hydroservo sweep CONFIG k3=250,500 k4='range(500,3000,500)'``) the
axes are the overrides with several values (hydrocli.sweep.grammar) and their grid is
the product.  A sweep file (``sweeps/*.yaml``) says more::

    name: ch4_k3_k4_map                       # the sweep's id (default: the file's stem)
    config: ../configs/rig_ch4_pressure_tracking.yaml   # relative to the sweep file
    set: [duration=10]                        # fixed overrides of every point
    grid:                                     # axes, crossed; a value list or a grammar string
      controller.gains.k3: [250, 500, 1000]
      controller.gains.k4: range(500,4500,500)
    zip:                                      # groups whose values go together (one axis each)
      - {rate: [500, 1000], substeps: [20, 10]}
    points:                                   # explicit points, after the grid
      - {controller.gains.k3: 3000, controller.gains.k4: 500}
    random:                                   # seeded draws, after the points
      n: 10
      seed: 1
      axes: {controller.gains.k3: {log_uniform: [100, 5000]}, seed: {integers: [0, 1000]}}
    metrics: [rms_error_pct, phase_lag]       # columns of the table (default: all)
    plot: {metric: rms_error_pct, x: controller.gains.k4, y: controller.gains.k3}

    keep: none                                # what a point keeps on disk: all | preview | none

The grid is the product of the grid axes and the zip groups, in the order written (the
last axis varies fastest).  Every point is validated in full before anything runs: the
base config file is read and parsed once (``BaseConfig``), and each point is its copy with
the point's overrides applied and validated (about 0.2 ms, against 4 ms for reading the
file again), the same config ``load_config(file, overrides)`` gives.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Union

import numpy as np
import yaml
from pydantic import Field, ValidationError

from hydrocli.config import (NAME_MAX, NAME_PATTERN, SCHEMA, ConfigError, ExperimentConfig, from_cwd, load_config,
                             merge_base, read_yaml, validate_dict)
from hydrocli.config import overrides as _ov
from hydrocli.core import presets as _presets
from hydrocli.core.inputs import MAX_CONFIG_BYTES, InputError, decode, read_file, short
from hydrocli.core.schema import Strict
from hydrocli.judge.metric_names import ALL_METRICS
from hydrocli.sweep import grammar
from hydrocli.sweep import keys as _keys
from hydrocli.sweep.keys import config_key


_SCALARS = (str, int, float, bool, type(None))


def _copy(v):
    """A deep copy of parsed YAML (mappings, lists, scalars; anything else by copy.deepcopy)."""
    t = type(v)
    if t is dict:
        return {k: _copy(x) for k, x in v.items()}
    if t is list:
        return [_copy(x) for x in v]
    if t in _SCALARS:
        return v
    return copy.deepcopy(v)


class BaseConfig:
    """A config file read and parsed once; ``load(fixed, values)`` is ``load_config(path, fixed +
    [point_text(op, key, value) ...])`` without reading the file again, and without parsing the
    text of each point's values: the parsed mapping is copied, the fixed overrides (parsed
    once) and the point's values (already parsed: ``point_text`` round-trips through Hydra's
    parser to the same value, hydrocli.config.overrides.value_text) are applied, and the copy
    is validated by ``validate_dict`` as ``load_config`` does."""

    def __init__(self, path: Path):
        try:
            self.path = _presets.resolve(path)
        except _presets.PresetError as exc:
            raise ConfigError(str(exc)) from None
        raw, self.lines = read_yaml(self.path)
        if raw is None:
            raise ConfigError(f"{self.path}: the file is empty; a config needs at least 'name'")
        self.raw = merge_base(raw, self.path)
        self._parsed: dict[tuple, list] = {}

    def _fixed(self, fixed: list[str]) -> list:
        """The fixed override texts parsed (once per list: Hydra's parser is the costly part
        of a point that has them; each point applies copies of their values)."""
        key = tuple(fixed)
        got = self._parsed.get(key)
        if got is None:
            try:
                got = self._parsed[key] = [_ov.parse(t) for t in fixed]
            except _ov.OverrideError as exc:
                raise ConfigError(str(exc)) from None
        return got

    def load(self, fixed: list[str], values: list[tuple[str, str, Any]] = ()) -> ExperimentConfig:
        """The config with the ``fixed`` override texts and the ``values`` (op, key, value) applied."""
        raw = _copy(self.raw)
        parsed = [_ov.Override(o.op, o.path, _copy(o.value), o.text, o.values) if type(o.value) in (dict, list)
                  else o for o in self._fixed(fixed)]  # (a mapping or list value: a copy per point)
        parsed += [_ov.Override(op, tuple(key.split(".")), value, grammar.point_text(op, key, value))
                   for op, key, value in values]
        parsed = [from_cwd(o) for o in parsed]  # (as apply_overrides: a file given as an override is from the cwd)
        overridden = {}
        if isinstance(raw, dict):
            try:
                overridden = _ov.apply(SCHEMA, raw, parsed)
            except _ov.OverrideError as exc:
                raise ConfigError(str(exc)) from None
        return validate_dict(raw, str(self.path), self.lines, base_dir=self.path.parent, overridden=overridden)


@dataclass(frozen=True)
class Axis:
    """One axis: ``keys`` varied together (one key, or a zip group), ``values`` per step."""

    keys: tuple[str, ...]
    values: tuple[tuple, ...]
    #: each key's operation (set, add, force), as its override was given; () for all "set"
    ops: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        return self.keys[0]


@dataclass
class Point:
    key: str
    overrides: tuple[str, ...]     # the whole override list that makes this point's config
    params: dict[str, Any]         # the swept values, by full key path
    cfg: ExperimentConfig
    text: str = ""                 # cfg.resolved_yaml() if made already ('': the run makes it if it stores it)


@dataclass
class SweepSpec:
    name: str
    config: Path
    fixed: tuple[str, ...] = ()
    axes: tuple[Axis, ...] = ()
    points: tuple[dict, ...] = ()
    metrics: tuple[str, ...] | None = None
    plot: dict = field(default_factory=dict)
    source: str = ""
    keep: str | None = None        # the sweep file's keep: (None: the command's, default none)
    _built: list[Point] | None = None
    _by_index: list[Point] | None = None  # (every combination's point, once ``build`` has made them)
    _base_config: "BaseConfig | None" = None
    _combos: list[dict] | None = None

    def build(self) -> list[Point]:
        """Every point, validated, duplicates (same key) merged; ConfigError with one line."""
        if self._built is not None:
            return self._built
        out, seen = [], set()
        every = [self.point(i) for i in range(self.size)]
        for pt in every:
            if pt.key in seen:
                continue
            seen.add(pt.key)
            out.append(pt)
        if not out:
            raise ConfigError(f"{self.source}: the sweep has no points")
        self._built, self._by_index = out, every
        return out

    @property
    def size(self) -> int:
        """How many combinations the sweep's axes and points give (duplicates not merged)."""
        return len(self._combinations())

    def point(self, i: int) -> Point:
        """Combination ``i`` made into a point: its overrides applied to the base config and
        validated (ConfigError with one line), and keyed; the one ``build`` made, once it has
        (a dry run's definition is made from them, not validated again)."""
        if self._by_index is not None:
            return self._by_index[i]
        params = self._combinations()[i]
        values = self._values(params)
        cfg = self._base().load(list(self.fixed), values)
        return Point(config_key(cfg), self._overrides(values), dict(params), cfg)

    def overrides_of(self, i: int) -> tuple[str, ...]:
        """The override list of combination ``i`` (without validating it)."""
        return self._overrides(self._values(self._combinations()[i]))

    def params_of(self, i: int) -> dict:
        return dict(self._combinations()[i])

    def _values(self, params: dict) -> list[tuple[str, str, Any]]:
        """(op, key, value) of a point's swept settings, each with its axis's operation."""
        ops = {k: op for a in self.axes for k, op in zip(a.keys, a.ops)}
        return [(ops.get(k, "set"), k, v) for k, v in params.items()]

    def _overrides(self, values: list[tuple[str, str, Any]]) -> tuple[str, ...]:
        """The whole override list of a point: the fixed ones, then its swept values'."""
        return tuple(self.fixed) + tuple(grammar.point_text(*x) for x in values)

    def _combinations(self) -> list[dict]:
        if self._combos is not None:
            return self._combos
        combos: list[dict] = []
        if self.axes:
            for steps in itertools.product(*(a.values for a in self.axes)):
                p: dict = {}
                for a, vals in zip(self.axes, steps):
                    p.update(zip(a.keys, vals))
                combos.append(p)
        combos.extend(dict(p) for p in self.points)
        self._combos = combos
        return combos

    def _base(self) -> "BaseConfig":
        if getattr(self, "_base_config", None) is None:
            self._base_config = BaseConfig(self.config)
        return self._base_config

    def fixed_config(self) -> ExperimentConfig:
        """The base config with the fixed overrides: the kind of experiment the points usually are
        (what the workers warm up on)."""
        return self._base().load(list(self.fixed))

    def inputs_key(self) -> str | None:
        """A hash of what defines the points (the base config's parsed mapping, the fixed
        overrides, the axes, the explicit points, the model version), or None when a point's
        config can depend on another file (a ``file:`` key: a parameter file, a reference
        table), whose content only validating reads."""
        base = self._base()
        doc = {"config": str(Path(self.config).absolute()), "base": base.raw, "fixed": list(self.fixed),
               "axes": [[list(a.keys), [list(v) for v in a.values], list(a.ops)] for a in self.axes],
               "points": list(self.points), "model": _keys.model_version(),
               "metrics": list(self.metrics) if self.metrics else None, "plot": self.plot}
        text = json.dumps(doc, sort_keys=True, default=repr)
        # (a file: key as a mapping's, an override's text, or a swept setting's: reference.file,
        # plant.params.file, controller.model.file)
        if '"file"' in text or "file=" in text or '.file"' in text:
            return None
        return hashlib.sha256(text.encode()).hexdigest()

    def base_key(self) -> str:
        """A hash of the base config file as parsed (its ``base:`` merged): what every point starts
        from (a file it names, a parameter file or a table, is not in it; nor are the command's
        fixed overrides, which another command may extend the sweep with)."""
        return hashlib.sha256(json.dumps(self._base().raw, sort_keys=True, default=repr).encode()).hexdigest()

    def remake(self, p: dict) -> Point | None:
        """A stored point (sweep.json's: key, overrides, params) validated again from the base
        config; None if it does not validate, or gives another key or overrides than stored."""
        values = self._values(p.get("params") or {})
        try:
            cfg = self._base().load(list(self.fixed), values)
        except ConfigError:
            return None
        if config_key(cfg) != p["key"] or tuple(p.get("overrides", ())) != self._overrides(values):
            return None
        return Point(p["key"], tuple(p["overrides"]), dict(p.get("params") or {}), cfg)

    @property
    def swept_keys(self) -> list[str]:
        keys: list[str] = []
        for a in self.axes:
            keys.extend(k for k in a.keys if k not in keys)
        for p in self.points:
            keys.extend(k for k in p if k not in keys)
        return keys


def _base_resolved(config: Path, fixed: list[str]) -> dict:
    return load_config(config, fixed).resolved()


def from_cli(config: Path, overrides: list[str], name: str | None = None) -> SweepSpec:
    """A sweep from a config and command-line overrides (at least one with several values);
    the config file is read once (``BaseConfig``, which the points are then made from).  Its
    id: ``name``, else the config file's stem (a preset's name), else the config's ``name``."""
    parsed = [grammar.parse(o) for o in overrides]
    base = BaseConfig(config)
    plain = base.load([]).resolved()
    fixed = tuple(o.fixed_text(grammar.full_key(o, plain, f"override {short(o.text)}"))
                  for o in parsed if not o.is_axis)
    with_fixed = base.load(list(fixed)) if fixed else None
    resolved = with_fixed.resolved() if with_fixed is not None else plain
    axes, seen = [], set()
    for o in parsed:
        if not o.is_axis:
            continue
        k = grammar.full_key(o, resolved, f"override {short(o.text)}")
        if k in seen:
            raise ConfigError(f"override {short(o.text)}: {k} is swept twice")
        seen.add(k)
        axes.append(Axis((k,), tuple((v,) for v in o.values), (o.op,)))
    if not axes:
        raise ConfigError("no axis to sweep: give at least one override with several values, "
                          "e.g. controller.gains.k3=250,500,1000 or 'controller.gains.k4=range(500,3000,500)'")
    # (the id a sweep file has by default: its file's stem, so that an edited copy of a preset,
    # which keeps the preset's name:, is a sweep of its own; the config's name if the stem is none)
    stem = Path(config).stem
    return SweepSpec(name=name or (stem if good_name(stem) else resolved["name"]), config=config, fixed=fixed,
                     axes=tuple(axes), source=str(config), _base_config=base)


# ---------------------------------------------------------------- sweep files


Values = Union[list[Any], str]


class RandomAxis(Strict):
    uniform: tuple[float, float] | None = None
    log_uniform: tuple[float, float] | None = None
    integers: tuple[int, int] | None = Field(None, description="[low, high), like numpy's integers")
    choice: list[Any] | None = None


class RandomSection(Strict):
    n: int = Field(gt=0, le=100000)
    seed: int = Field(0, ge=0)
    axes: dict[str, RandomAxis]


class PlotSection(Strict):
    metric: str = "rms_error_pct"
    x: str | None = None
    y: str | None = None
    kind: Literal["map", "curves"] | None = None
    log_x: bool = False
    log_y: bool = False
    where: dict[str, Any] = Field(default_factory=dict, description="the slice drawn: a value for each other "
                                  "setting that varies (a sweep of more axes than the map's two)")


def name_rule(longest: int = NAME_MAX) -> str:
    """What ``good_name`` allows, in words (for the messages that refuse a name)."""
    return f"letters, digits, '_', '.' and '-', starting with a letter or digit, at most {longest} characters"


class SweepFile(Strict):
    name: str | None = Field(None, pattern=NAME_PATTERN, max_length=NAME_MAX)
    description: str = ""
    config: str
    set: list[str] = Field(default_factory=list)
    grid: dict[str, Values] = Field(default_factory=dict)
    zip: list[dict[str, Values]] = Field(default_factory=list)
    points: list[dict[str, Any]] = Field(default_factory=list)
    random: RandomSection | None = None
    metrics: list[str] | None = None
    plot: PlotSection = Field(default_factory=PlotSection)
    keep: Literal["all", "preview", "none"] | None = Field(
        None, description="what each point keeps on disk: every signal (all), a decimated preview, or none "
                          "(failed and not-stable points keep every signal whatever this says) [default: none]")


def _values(where: str, key: str, v) -> tuple:
    if isinstance(v, list):
        if not v:
            raise ConfigError(f"{where}: {key}: an empty list of values")
        return tuple(v)
    if not isinstance(v, str):
        return (v,)
    o = grammar.parse(f"{key}={v}")
    if not o.is_axis:
        return (o.value,)
    return o.values


def _draw(r: RandomAxis, rng: np.random.Generator, where: str):
    given = [k for k, v in r.model_dump().items() if v is not None]
    if len(given) != 1:
        raise ConfigError(f"{where}: give exactly one of uniform, log_uniform, integers, choice")
    bounds = r.uniform or r.log_uniform or r.integers
    if bounds is not None and not bounds[0] < bounds[1]:
        raise ConfigError(f"{where}: {given[0]}: [low, high] with low < high (got {list(bounds)})")
    if r.choice is not None and not r.choice:
        raise ConfigError(f"{where}: choice: give at least one value")
    if r.uniform is not None:
        return float(rng.uniform(*r.uniform))
    if r.log_uniform is not None:
        lo, hi = r.log_uniform
        if lo <= 0 or hi <= 0:
            raise ConfigError(f"{where}: log_uniform needs positive bounds")
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    if r.integers is not None:
        return int(rng.integers(*r.integers))
    return r.choice[int(rng.integers(len(r.choice)))]


def _unknown_key(loc: tuple) -> str:
    """The message for an unknown key at ``loc`` of a sweep file: the keys allowed there, and the
    closest one."""
    model = {1: SweepFile}.get(len(loc))
    if loc[:1] == ("plot",) and len(loc) == 2:
        model = PlotSection
    elif loc[:1] == ("random",):
        model = {2: RandomSection, 4: RandomAxis}.get(len(loc))
    if model is None:
        return "unknown key"
    allowed = list(model.model_fields)
    close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
    return "unknown key" + (f"; did you mean {close[0]}?" if close else "") + f" (allowed: {', '.join(allowed)})"


def read_text(path: Path, what: str) -> str:
    """The text of a sweep file or config, read as the config loader reads one (a regular file of
    at most ``MAX_CONFIG_BYTES``, UTF-8): a FIFO or a device is refused before it is opened, so
    neither waits for a writer nor reads without end.  InputError otherwise."""
    return decode(read_file(path, what, MAX_CONFIG_BYTES), path, f"YAML {what}")


def from_file(path: Path, extra: list[str] | None = None) -> SweepSpec:
    """A sweep from a sweep file; ``extra`` command-line overrides join its fixed ``set``."""
    try:
        raw = yaml.safe_load(read_text(path, "sweep file"))
    except InputError as exc:  # (no such file, a FIFO, a device, too large, not UTF-8)
        raise ConfigError(str(exc)) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise ConfigError(f"{path}{':' + str(mark.line + 1) if mark else ''}: malformed YAML") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: a sweep file is a mapping (config, grid, ...)")
    try:
        sf = SweepFile.model_validate(raw)
    except ValidationError as exc:
        e = exc.errors(include_url=False)[0]
        loc = ".".join(str(p) for p in e["loc"])
        msg = e["msg"]
        ranged = [i for i, p in enumerate(e["loc"]) if p in ("uniform", "log_uniform", "integers")]
        if e["type"] == "extra_forbidden":
            msg = _unknown_key(e["loc"])
        elif e["type"] == "literal_error":
            msg = f"got {e['input']!r} (allowed: {e['ctx']['expected']})"
        elif e["loc"][:1] in (("grid",), ("zip",)) and "list[any]" in e["loc"]:
            loc = ".".join(str(p) for p in e["loc"][:e["loc"].index("list[any]")])
            msg = f"got {e['input']!r}: a list of values, or a grammar string (250,500 or 'range(250,1000,250)')"
        elif e["loc"][:1] == ("name",) and e["type"] == "string_pattern_mismatch":
            msg = f"{raw.get('name')!r}: a sweep's name is a folder's: {name_rule()}"
        elif ranged:  # (a draw's range: [low, high])
            loc = ".".join(str(p) for p in e["loc"][:ranged[0] + 1])
            msg = f"expected [low, high], two numbers ({e['msg'].lower()})"
        raise ConfigError(f"{path}: {loc}: {msg}") from None
    for i, m in enumerate(list(sf.metrics or []) + ([sf.plot.metric] if "metric" in (raw.get("plot") or {}) else [])):
        if m not in ALL_METRICS:
            close = difflib.get_close_matches(m, sorted(ALL_METRICS), n=1)
            where = "plot.metric" if i == len(sf.metrics or []) else "metrics"
            raise ConfigError(f"{path}: {where}: {m!r} is no metric" + (f"; did you mean {close[0]}?" if close else "")
                              + " (the metrics: hydroservo show RUN, or a sweep's table columns)")
    config = (path.parent / sf.config).resolve() if not Path(sf.config).is_absolute() else Path(sf.config)
    folder = path.parent.resolve()

    def here(k: str, v):
        """A file's path among the sweep file's values, read from the sweep file's folder (as a
        path in a config file is from the config's), as ``from_cwd`` reads the command line's
        from the working directory: the same settings, in either spelling."""
        return from_cwd(_ov.Override("set", tuple(k.split(".")), v, ""), folder).value

    if not config.exists():
        raise ConfigError(f"{path}: config: {sf.config}: no such config file (looked for {config}; a relative "
                          "path is from the sweep file's folder)")
    plain = _base_resolved(config, [])

    def set_here(text: str) -> str:
        o = grammar.parse(text)
        if o.is_axis or o.op != "set":
            return text
        k = grammar.full_key(o, plain, f"{path}: set")
        v = here(k, o.value)
        return text if v is o.value else grammar.point_text("set", k, v)

    fixed_in = [set_here(t) for t in sf.set] + list(extra or [])
    parsed = [grammar.parse(o) for o in fixed_in]
    for o in parsed:
        if o.is_axis:
            raise ConfigError(f"{path}: set: {short(o.text)} has several values; put an axis under grid:")
    fixed = tuple(o.fixed_text(grammar.full_key(o, plain, f"{path}: set")) for o in parsed)
    resolved = _base_resolved(config, list(fixed))

    def full(k: str, where: str) -> str:
        return grammar.resolve_key(k, resolved, where)

    axes = []
    for k, v in sf.grid.items():
        fk = full(k, f"{path}: grid")
        axes.append(Axis((fk,), tuple((here(fk, x),) for x in _values(f"{path}: grid", k, v))))
    for i, group in enumerate(sf.zip):
        where = f"{path}: zip[{i}]"
        keys = tuple(full(k, where) for k in group)
        cols = [[here(fk, x) for x in _values(where, k, v)] for fk, (k, v) in zip(keys, group.items())]
        if len({len(c) for c in cols}) != 1:
            raise ConfigError(f"{where}: the lists must have one length (got {', '.join(str(len(c)) for c in cols)})")
        axes.append(Axis(keys, tuple(zip(*cols))))
    seen: list[str] = []
    for a in axes:
        for k in a.keys:
            if k in seen:
                raise ConfigError(f"{path}: {k} is swept twice")
            seen.append(k)
    points = []
    for i, p in enumerate(sf.points):
        keys = [full(k, f"{path}: points[{i}]") for k in p]
        points.append({fk: here(fk, v) for fk, v in zip(keys, p.values())})
    if sf.random is not None:
        rng = np.random.default_rng(sf.random.seed)
        keys = {k: full(k, f"{path}: random.axes") for k in sf.random.axes}
        for _ in range(sf.random.n):
            points.append({keys[k]: _draw(r, rng, f"{path}: random.axes.{k}") for k, r in sf.random.axes.items()})
    if not axes and not points:
        raise ConfigError(f"{path}: nothing to sweep: give grid, zip, points or random")
    plot = sf.plot.model_dump()
    for ax in ("x", "y"):
        if plot.get(ax):
            plot[ax] = full(plot[ax], f"{path}: plot.{ax}")
    spec = SweepSpec(name=sf.name or path.stem, config=config, fixed=fixed, axes=tuple(axes),
                     points=tuple(points), metrics=tuple(sf.metrics) if sf.metrics else None, plot=plot,
                     source=str(path), keep=sf.keep)
    held = {}
    for k, v in (plot.get("where") or {}).items():
        k = full(str(k), f"{path}: plot.where")
        if k not in spec.swept_keys:
            raise ConfigError(f"{path}: plot.where: {k} is not a setting this sweep varies (it varies: "
                              f"{', '.join(spec.swept_keys)})")
        held[k] = v
    plot["where"] = held  # (the spec's own plot: the keys in full)
    return spec


def _is_sweep_file(target: Path) -> bool:
    """``target`` is a sweep file: a YAML mapping with a top-level ``config:`` (an experiment
    config has no such key).  A preset's name, or what the config loader refuses (it says why
    in one line), is not."""
    try:
        head = yaml.safe_load(read_text(target, "config file"))
    except (InputError, yaml.YAMLError):
        return False
    return isinstance(head, dict) and "config" in head


def base_config(target: Path) -> ExperimentConfig:
    """The base config of a sweep's TARGET: a sweep file's config with its fixed overrides, else
    the experiment config itself (a file, or a preset's name)."""
    target = _presets.resolve(_presets.find_sweep(target))
    if _is_sweep_file(target):
        return from_file(target, []).fixed_config()
    return load_config(target)


def load(target: Path, overrides: list[str], name: str | None = None, name_option: str = "--name") -> SweepSpec:
    """A sweep file (it has a top-level ``config:``; a bare name: ``sweeps/NAME.yaml``, found as a
    preset is) or an experiment config plus overrides;
    ``name`` (--name, or the API's ``name=``: ``name_option`` names it in the message) the
    sweep's id instead of the file's or the config's, checked first (``NAME_PATTERN``: a folder
    of runs/sweeps/, never a path)."""
    if name is not None and not good_name(name):
        raise ConfigError(f"{name_option}: got {short(name)} (a sweep's id is its folder's name: {name_rule()})")
    target = _presets.find_sweep(target)  # (a shipped sweep file by its name, from any folder)
    if not target.exists() and _presets.find(str(target)) is None:  # (neither: a misspelt sweep file's name?)
        close = _presets.suggest(str(target), folder=_presets.SWEEPS)
        if close:
            raise ConfigError(f"{target}: no such sweep file, config file or preset; did you mean {close[0]} "
                              f"(sweeps/{close[0]}.yaml)?")
    if _is_sweep_file(target):
        spec = from_file(target, overrides)
        if name:
            spec.name = name
        elif not good_name(spec.name):
            raise ConfigError(f"sweep file {short(str(target))}: its id would be the file's name {short(spec.name)} "
                              f"({name_rule()} are allowed): set name: in the file or give --name")
        return spec
    return from_cli(target, overrides, name)


def good_name(name: str, longest: int = NAME_MAX) -> bool:
    """Whether ``name`` is a sweep's id, the name of its folder under runs/sweeps/: a config's
    name (``hydrocli.config.NAME_PATTERN``), at most ``longest`` characters."""
    return re.fullmatch(NAME_PATTERN, name) is not None and len(name) <= longest
