"""The reference of every config key, generated from the schema.

    python -m hydrocli.config.reference > docs/reference/config.md

walks the pydantic models of the config language (``hydrocli.config.ExperimentConfig``, each
controller's section from ``hydrocli.model.controllers.REGISTRY``, the rig's
``hydrocli.backends.daq_config``) and the plant parameter sets (``hydrocli.model.params``), and
writes one Markdown table per section: key path, type and bounds, default, meaning.  The
committed file is checked against this output by the test suite, so it cannot drift from the
code.
"""

from __future__ import annotations

import sys
import types
import typing
from typing import Any, Literal, Union

import annotated_types as at
from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from hydrocli.config import ExperimentConfig
from hydrocli.model.params import DERIVED, PARAM_SET_NOTES, PARAM_SETS, PlantParams
from hydrocli.model.plants import PLANTS

#: meanings of the keys whose model field carries no description
#: keys whose values a registry holds, not the annotation (the validator checks the registry)
CHOICES = {"plant.model": lambda: tuple(PLANTS)}

MEANINGS = {
    "name": "names the run (its id is the UTC time and this name)",
    "description": "free text, shown by `hydroservo presets`",
    "duration": "length of the run [s]; ticks t_k = k*T cover [0, duration)",
    "rate": "loop rate [Hz]; the period T = 1/rate",
    "seed": "sensor-noise seed: the same config and seed give the same run, bit for bit",
    "backend": "where the loop runs: `sim` (or `{type: sim}`), or a rig `{type: daq, ...}`",
    "plant.param_set": "the parameter set (MODEL.md §2.4); `hydroservo params NAME` lists one",
    "reference.kind": "the reference signal r(t); each kind takes only its own keys",
    "reference.quantity": "what the controller tracks (its unit: V, m, Pa, N)",
    "reference.offset": "offset of r [SI unit of the quantity]",
    "reference.amplitude": "amplitude of r [SI unit of the quantity]",
    "controller.type": "the control law",
    "controller.pressure_filter.enabled": "filter the measured load pressure before the law",
    "backend.driver": "`virtual`: a simulated rig process; `nidaqmx`: NI boards (`pip install 'hydroservo[daq]'`)",
    "backend.timing.realtime.priority": "SCHED_FIFO priority",
    "backend.virtual.faults.stall": "`{at, duration}`: the rig holds back one answer",
    "backend.virtual.faults.stuck": "`{channel, at, rail}`: a channel sticks at a rail",
    "backend.virtual.faults.stuck.rail": "the rail the channel sticks at",
    "backend.virtual.faults.stuck.channel": "the channel that sticks",
    "sensors.position.bits": "converter resolution [bits]",
    "controller.supervisor.enabled": "run the pre-phase before tracking",
    "controller.gains": "the law's gains",
    "controller.model": "the plant model the controller believes: its values, or `exact` (the plant's own)",
    "backend.channels": "the converter channels and their calibration",
    "backend.channels.command": "the analog output of the valve command",
    "backend.timing": "how the loop is paced",
    "backend.timing.overrun": "what counts as an overrun, and what then happens",
    "backend.virtual": "settings of the virtual rig",
    "backend.virtual.faults": "faults the virtual rig injects, for tests",
    "sensors.position": "the position channel (LVDT)",
    "sensors.load_pressure": "the load-pressure channel",
    "sensors.valve_position": "the valve-position channel",
    "plant.initial": "the state at t = 0",
}


def _doc_meaning(model: type[BaseModel]) -> str:
    """A section's meaning from its model's docstring: the first sentence, without a leading
    ``key.path``: naming the section."""
    doc = model.__doc__ or ""
    if not doc or "Usage docs" in doc or doc is BaseModel.__doc__:
        return ""
    text = " ".join(doc.split())
    if text.startswith("``") and "``:" in text[:80]:
        text = text.split("``:", 1)[1].strip()
    return text.split(". ")[0].rstrip(".").replace("``", "`")

#: the order in which the controllers are documented (others follow, by name)
CONTROLLER_ORDER = ("open_loop", "position_p", "backstepping", "adaptive_backstepping")


def _num(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int) and v >= 2**32 and v & (v - 1) == 0:
        return f"2^{v.bit_length() - 1}"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _value(v: Any) -> str:
    """A default as YAML would spell it."""
    if v is None:
        return "null"
    if isinstance(v, (bool, int, float)):
        return _num(v)
    if isinstance(v, str):
        return v if v else '""'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_value(x)}" for k, x in v.items()) + "}" if v else "{}"
    return str(v)


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _args(tp: Any) -> tuple:
    return typing.get_args(tp)


def _is_union(tp: Any) -> bool:
    return typing.get_origin(tp) in (Union, types.UnionType)


def _type(tp: Any) -> str:
    """A field's type in words: number, integer, true/false, text, choices, [lo, hi], ..."""
    if tp is float:
        return "number"
    if tp is int:
        return "integer"
    if tp is bool:
        return "true/false"
    if tp is str:
        return "text"
    if tp is type(None):
        return "null"
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(f"`{a}`" for a in _args(tp))
    if _is_union(tp):
        parts = [_type(a) for a in _args(tp) if a is not type(None)]
        if any(a is type(None) for a in _args(tp)):
            parts.append("null")
        return " or ".join(parts)
    if origin is tuple:
        return "[" + ", ".join(_type(a) for a in _args(tp)) + "]"
    if origin is dict:
        return "mapping of " + _type(_args(tp)[1])
    if _is_model(tp):
        return "mapping"
    return getattr(tp, "__name__", str(tp))


#: how the reference writes each constraint a field's metadata may hold (the first that fits)
_BOUNDS = ((at.Gt, lambda m: f"> {_num(m.gt)}"), (at.Ge, lambda m: f"≥ {_num(m.ge)}"),
           (at.Lt, lambda m: f"< {_num(m.lt)}"), (at.Le, lambda m: f"≤ {_num(m.le)}"),
           (at.MinLen, lambda m: f"length ≥ {m.min_length}"), (at.MaxLen, lambda m: f"length ≤ {m.max_length}"))


def _bounds(field) -> str:
    out = []
    for m in field.metadata:
        text = next((write(m) for kind, write in _BOUNDS if isinstance(m, kind)), None)
        if text is None and getattr(m, "pattern", None):
            text = f"matching `{m.pattern}`"
        if text is not None:
            out.append(text)
    return ", ".join(out)


def _models_in(tp: Any) -> list[type[BaseModel]]:
    if _is_model(tp):
        return [tp]
    if _is_union(tp):
        return [a for a in _args(tp) if _is_model(a)]
    return []


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


class _Writer:
    def __init__(self) -> None:
        self.lines: list[str] = []
        #: a section's model -> (key path, section title, its defaults) where it was first documented
        self.documented: dict[type, tuple[str, str, Any]] = {}
        self.title = ""

    def table(self, rows: list[tuple[str, str, str, str]]) -> None:
        self.lines += ["| key | type | default | meaning |", "|---|---|---|---|"]
        self.lines += [f"| `{k}` | {_cell(t)} | {_cell(d)} | {_cell(m)} |" for k, t, d, m in rows]
        self.lines.append("")

    def rows(self, model: type[BaseModel], prefix: str, instance: BaseModel | None,
             skip: frozenset = frozenset()) -> list[tuple[str, str, str, str]]:
        """The rows of a model's fields, nested sections expanded in place (a section already
        documented elsewhere is one row that points there)."""
        out = []
        for name, field in model.model_fields.items():
            if name in skip:
                continue
            key = f"{prefix}{name}"
            tp = field.annotation
            if instance is not None:
                default = getattr(instance, name)
            elif field.default is not PydanticUndefined:
                default = field.default
            elif field.default_factory is not None:
                default = field.default_factory()
            else:
                default = PydanticUndefined
            sub = [m for m in _models_in(tp) if m.model_fields]
            meaning = (field.description or MEANINGS.get(key) or MEANINGS.get(name, "")
                       or (_doc_meaning(sub[0]) if len(sub) == 1 else ""))
            bounds = _bounds(field)
            kind = (" | ".join(f"`{c}`" for c in CHOICES[key]()) if key in CHOICES else _type(tp)) + (
                f", {bounds}" if bounds else "")
            if sub and getattr(field, "discriminator", None) is None and len(sub) == 1:
                section = sub[0]
                dump = default.model_dump(mode="json") if isinstance(default, BaseModel) else default
                seen = self.documented.get(section)
                if seen is not None and seen[:2] != (key, self.title) and seen[2] == dump:
                    where, title = seen[:2]
                    there = f"as `{where}`" if where != key else "as"
                    if title != self.title:
                        there += f" under {title}"
                    out.append((key, kind, "section", (meaning + "; " if meaning else "")
                                + f"the same keys and defaults {there}"))
                    continue
                self.documented.setdefault(section, (key, self.title, dump))
                shown = ("section" if isinstance(default, BaseModel)
                         else _value(default) if default is not PydanticUndefined else "required")
                out.append((key, kind, shown, meaning))
                inst = default if isinstance(default, BaseModel) else None
                if inst is None and not any(f.is_required() for f in section.model_fields.values()):
                    inst = section()
                out += self.rows(section, key + ".", inst)
                continue
            if isinstance(default, BaseModel):
                shown = _value(default.model_dump(mode="json"))
            elif default is PydanticUndefined:
                shown = "required"
            else:
                shown = _value(default)
            out.append((key, kind, shown, meaning))
        return out


def _variants(model: type[BaseModel], name: str) -> list[type[BaseModel]]:
    return list(_args(model.model_fields[name].annotation))


def _tag(model: type[BaseModel]) -> str:
    return _args(model.model_fields["type"].annotation)[0]


def generate() -> str:
    w = _Writer()
    L = w.lines
    L += ["# Config reference", "",
          "<!-- generated from the config schema by `python -m hydrocli.config.reference > "
          "docs/reference/config.md`; do not edit by hand: tests/test_docs.py checks it against the code -->",
          "",
          "Every key of the config language, with its type, bounds, default and meaning. Values are SI "
          "(m, s, kg, N, Pa, V, m³/s) unless a key says otherwise; names are MODEL.md's. Unknown keys are "
          "errors. `hydroservo validate CONFIG --resolved` prints a config with every default filled in.",
          "",
          "A config file may also have `base: OTHER.yaml` (relative to the file), or a preset's name: that "
          "file's keys first, this file's on top, mappings merged key by key; a base may have its own base, and "
          "the files it names (`reference.file`, a parameter file's `file`) are read from its own folder.",
          ""]
    top = ExperimentConfig
    sections = [n for n, f in top.model_fields.items() if _models_in(f.annotation)]
    L += ["## Top level", ""]
    w.table(w.rows(top, "", None, skip=frozenset(sections)))

    for name in sections:
        field = top.model_fields[name]
        if getattr(field, "discriminator", None):
            variants = _variants(top, name)
            order = {t: i for i, t in enumerate(CONTROLLER_ORDER)}
            default = field.default_factory() if field.default_factory else field.default
            variants.sort(key=lambda m: (m is not type(default), order.get(_tag(m), len(order)), _tag(m)))
            for v in variants:
                tag = _tag(v)
                base = next((b for b in variants if b is not v and issubclass(v, b)), None)
                title = f"## `{name}`, `type: {tag}`" + (" (the default)" if _tag(type(default)) == tag else "")
                L += [title, ""]
                w.title = f"`type: {tag}`"
                if v.__doc__ and v.__doc__ is not BaseModel.__doc__ and "Usage docs" not in v.__doc__:
                    L += [" ".join(v.__doc__.split()), ""]
                skip = frozenset(n for n in v.model_fields if n == "type")
                if base is not None:
                    L += [f"Every key of `type: {_tag(base)}`, and:", ""]
                    skip |= frozenset(base.model_fields)
                rows = w.rows(v, f"{name}.", None, skip=skip)
                if rows:
                    w.table(rows)
                else:
                    L += [f"No other keys (`{name}: {tag}` is short for `{name}: {{type: {tag}}}`).", ""]
            w.title = ""
            continue
        L += [f"## `{name}`", ""]
        tp = field.annotation
        model = _models_in(tp)[0]
        default = field.default_factory() if field.default_factory else field.default
        if default is None:
            L += [f"Optional (null by default); {_doc_meaning(model) or 'a mapping'}", ""]
        rows = w.rows(model, f"{name}.", default if isinstance(default, BaseModel) else model())
        w.table(rows)
        if name == "plant":
            L += _parameters()
    return "\n".join(L).rstrip() + "\n"


def _parameters() -> list[str]:
    """``plant.params.NAME``: every plant parameter with its unit, the sets' values and meaning."""
    sets = list(PARAM_SETS)
    out = ["### `plant.params.NAME`", "",
           "Any parameter of the set can be overridden (`plant.params.k: 20000`); a parameter the chosen "
           "model does not use is refused. `hydroservo params SET` prints a set. The sets: "
           + "; ".join(f"`{k}`: {_cell(v)}" for k, v in PARAM_SET_NOTES.items()) + ".", "",
           "| name | unit | " + " | ".join(f"`{s}`" for s in sets) + " | source | meaning |",
           "|---|---|" + "---|" * len(sets) + "---|---|"]
    for n in PlantParams.names():
        d = PlantParams.describe(n)
        vals = " | ".join(_num(getattr(PARAM_SETS[s], n)) for s in sets)
        out.append(f"| `{n}` | {_cell(d['unit'])} | {vals} | {_cell(d['source'])} | {_cell(d['description'])} |")
    out += ["", "Derived (the design model of eq. 2.3; not settable):", "",
            "| name | unit | `thesis_rig` | meaning |", "|---|---|---|---|"]
    for n, (u, _s, desc) in DERIVED.items():
        out.append(f"| `{n}` | {_cell(u)} | {_num(getattr(PARAM_SETS['thesis_rig'], n))} | {_cell(desc)} |")
    out.append("")
    return out


def main() -> None:
    sys.stdout.write(generate())


if __name__ == "__main__":
    main()
