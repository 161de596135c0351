"""Command-line overrides in Hydra's grammar, checked against the config schema.

=================  ===========================================================
``key=value``      set a key that exists in the resolved config (the file's
                   keys plus every default of the sections it selects)
``+key=value``     add a key that does not exist yet
``++key=value``    set or add, whichever applies
``~key``           delete a key (its default comes back); ``~key=value``
                   deletes it only if it has that value
=================  ===========================================================

Keys are dotted paths (``plant.params.k``); values are YAML (``5``, ``true``,
``[1, 2]``, ``{a: 1}``).  Overrides that switch a section's type
(``controller.type``, ``plant.model``) are applied first, as Hydra applies
config-group choices before values: the new type keeps the file's settings it
also has, drops the ones it does not have, and fills the rest with its own
defaults, so later overrides are checked against the new type.

The module walks pydantic models generically; ``config.py`` supplies the root
model, the keys of free mappings (``plant.params``: the parameter names) and what
a type switch drops (``Schema``).
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass, field
from typing import Any, Callable, get_args, get_origin

from pydantic import BaseModel

from hydrocli.config.inputs import InputError, load_yaml, short

_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_MISSING = object()


class OverrideError(ValueError):
    """A malformed or inapplicable override: one line, naming the override."""


@dataclass(frozen=True)
class Override:
    op: str            # "set" | "add" | "force" | "delete"
    path: tuple[str, ...]
    value: Any         # parsed YAML; _MISSING for a bare ``~key``
    text: str          # as given

    @property
    def key(self) -> str:
        return ".".join(self.path)


@dataclass
class Schema:
    """What the override engine needs to know about a config tree."""

    root: type[BaseModel]
    #: free mappings (dict fields) -> the names they accept, e.g. ("plant", "params") -> parameter names
    free_keys: dict[tuple, Callable[[], list[str]]] = field(default_factory=dict)
    #: type-switch keys -> f(section_raw, new_value) -> {dropped key paths relative to the section}
    switches: dict[tuple, Callable[[dict, Any], list[tuple]]] = field(default_factory=dict)


def parse(text: str) -> Override:
    """One override string -> Override; OverrideError if it is malformed."""
    quoted = short(text)
    op = "set"
    body = text
    if body.startswith("++"):
        op, body = "force", body[2:]
    elif body.startswith("+"):
        op, body = "add", body[1:]
    elif body.startswith("~"):
        op, body = "delete", body[1:]
    key, eq, raw = body.partition("=")
    key = key.strip()
    if not eq and op != "delete":
        raise OverrideError(f"override {quoted}: expected KEY=VALUE, e.g. plant.params.k=20000 or duration=5 "
                            "(or +KEY=VALUE, ++KEY=VALUE, ~KEY)")
    if not key or any(not part for part in key.split(".")):
        raise OverrideError(f"override {quoted}: empty key; expected a dotted path like plant.params.k")
    bad = next((p for p in key.split(".") if not _KEY.match(p)), None)
    if bad is not None:
        raise OverrideError(f"override {quoted}: {short(bad)} is not a key name "
                            "(letters, digits and '_'; prefixes +, ++ or ~ only at the start)")
    if not eq:
        return Override(op, tuple(key.split(".")), _MISSING, text)
    return Override(op, tuple(key.split(".")), parse_value(raw, quoted), text)


def parse_value(raw: str, quoted: str) -> Any:
    if not raw.strip():
        return ""
    try:
        value, _ = load_yaml(raw, f"override {quoted}")
    except InputError as exc:
        if getattr(exc, "malformed", False) or "malformed YAML" in str(exc):
            return raw  # not YAML: the text itself, as Hydra takes an unquoted string
        raise OverrideError(str(exc)) from None
    return value


# ---------------------------------------------------------------- the schema walk


def _unknown(key: str, allowed) -> str:
    allowed = sorted(allowed)
    close = difflib.get_close_matches(key, allowed, n=1)
    hint = f"; did you mean {close[0]}?" if close else ""
    return f"unknown key {key!r}{hint} (allowed: {', '.join(allowed)})"


def _default(finfo) -> Any:
    if finfo.default_factory is not None:
        return finfo.default_factory()
    return finfo.default


def branch(finfo, raw_value) -> type[BaseModel] | None | str:
    """The model a field's value is validated against, given its raw value; "free" for a
    dict field, None for a scalar (or a union branch that is not a mapping)."""
    ann = finfo.annotation
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    if get_origin(ann) is dict:
        return "free"
    models = [a for a in get_args(ann) if isinstance(a, type) and issubclass(a, BaseModel)]
    if not models:
        return None
    disc = finfo.discriminator
    if disc:
        tag = raw_value.get(disc) if isinstance(raw_value, dict) else _MISSING
        if tag is _MISSING:
            dflt = _default(finfo)
            tag = getattr(dflt, disc, None)
        for m in models:
            lit = m.model_fields[disc].annotation
            if tag in get_args(lit):
                return m
        return None
    if isinstance(raw_value, dict):
        return models[0]
    if raw_value is _MISSING and isinstance(_default(finfo), BaseModel):
        return type(_default(finfo))
    if (raw_value is None or raw_value is _MISSING) and type(None) in get_args(ann) and len(models) == 1:
        # an optional section that is off (``substeps_auto: null``): its keys exist, with the
        # section's defaults, so ``substeps_auto.tol=1e-5`` is a plain set (the config then
        # judges whether the section applies)
        return models[0]
    return None


@dataclass
class _Found:
    exists: bool
    problem: str = ""          # why a plain set cannot apply
    current: Any = _MISSING    # the value (raw or default) when it exists
    depth: int = 0             # how many parts of the path the problem concerns


def lookup(schema: Schema, raw: dict, path: tuple) -> _Found:
    """Does ``path`` exist in the resolved config (the raw tree plus the schema's defaults)?"""
    cls: Any = schema.root
    node: Any = raw
    for i, part in enumerate(path):
        last = i == len(path) - 1
        here = ".".join(path[:i]) or "the config"
        sub = node.get(part, _MISSING) if isinstance(node, dict) else _MISSING
        if cls == "free":
            names = set(schema.free_keys.get(tuple(path[:i]), lambda: [])()) | (
                set(node) if isinstance(node, dict) else set())
            if part not in names:
                return _Found(False, _unknown(part, names) if names else f"{here} has no keys yet", depth=i + 1)
            if last:
                return _Found(True, current=sub)
            return _Found(False, f"{'.'.join(path[:i + 1])} is a single value, not a mapping", depth=i + 1)
        if cls is None:
            return _Found(False, f"{here} is {short(node)}, not a mapping; make it one with ++{'.'.join(path)}=...",
                          depth=len(path))
        finfo = cls.model_fields.get(part)
        if finfo is None:
            return _Found(False, _unknown(part, cls.model_fields), depth=i + 1)
        if last:
            if sub is _MISSING:
                dflt = _default(finfo)
                sub = dflt.model_dump(mode="json") if isinstance(dflt, BaseModel) else dflt
            return _Found(True, current=sub)
        cls = branch(finfo, sub)
        if sub is _MISSING:
            dflt = _default(finfo)
            sub = dflt.model_dump(mode="json") if isinstance(dflt, BaseModel) else dflt
        if sub is None and isinstance(cls, type):  # an optional section that is off
            sub = {}
        node = sub
    return _Found(True, current=node)


def _set(raw: dict, path: tuple, value: Any) -> None:
    node = raw
    for part in path[:-1]:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    node[path[-1]] = value


def _delete(raw: dict, path: tuple) -> None:
    node = raw
    for part in path[:-1]:
        node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            return
    if isinstance(node, dict):
        node.pop(path[-1], None)


def _get(raw: dict, path: tuple) -> Any:
    node: Any = raw
    for part in path:
        if not isinstance(node, dict) or part not in node:
            return _MISSING
        node = node[part]
    return node


def apply(schema: Schema, raw: dict, overrides: list[Override]) -> dict[tuple, str]:
    """Apply overrides to ``raw`` in place (type switches first); returns {key path: override text}
    of every key set, for messages.  OverrideError with one line if one cannot apply."""
    switches = [o for o in overrides if o.path in schema.switches]
    ordered = switches + [o for o in overrides if o.path not in schema.switches]
    touched: dict[tuple, str] = {}
    for o in ordered:
        quoted = short(o.text)
        found = lookup(schema, raw, o.path)
        before = found.current if found.exists else _MISSING
        if o.op == "set":
            if not found.exists:
                hint = (f"; add it with +{o.key}=..." if found.problem.endswith("has no keys yet") else "")
                at = ".".join(o.path[:found.depth or len(o.path)])
                raise OverrideError(f"override {quoted}: {at}: {found.problem}{hint}")
            _set(raw, o.path, o.value)
        elif o.op == "add":
            if found.exists:
                raise OverrideError(f"override {quoted}: {o.key}: already in the config (value "
                                    f"{short(found.current)}); use {o.text[1:]} or +{o.text}")
            _set(raw, o.path, o.value)
        elif o.op == "force":
            _set(raw, o.path, o.value)
        else:  # delete
            if not found.exists:
                raise OverrideError(f"override {quoted}: {o.key}: nothing to delete ({found.problem})")
            if o.value is not _MISSING and o.value != found.current:
                raise OverrideError(f"override {quoted}: {o.key}: is {short(found.current)}, not "
                                    f"{short(o.value)}; nothing deleted")
            _delete(raw, o.path)
        touched[o.path] = o.text
        if o.path in schema.switches:
            after = lookup(schema, raw, o.path)
            new = after.current if after.exists else _MISSING
            if new != before:
                section = _get(raw, o.path[:-1])
                if isinstance(section, dict):
                    for rel in schema.switches[o.path](section, new):
                        _delete(raw, o.path[:-1] + rel)
    return touched


def prune_to_model(section: dict, model: type[BaseModel] | None) -> list[tuple]:
    """Key paths of ``section`` (relative) that ``model`` does not have, recursively."""
    if model is None:
        return []
    out: list[tuple] = []
    for key, value in section.items():
        finfo = model.model_fields.get(key)
        if finfo is None:
            out.append((key,))
            continue
        sub = branch(finfo, value)
        if isinstance(value, dict) and isinstance(sub, type):
            out.extend((key,) + p for p in prune_to_model(value, sub))
    return out


__all__ = ["Override", "OverrideError", "Schema", "parse", "apply", "lookup", "prune_to_model"]
