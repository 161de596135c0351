"""Command-line overrides in Hydra's grammar, checked against the config schema.

=================  ===========================================================
``key=value``      set a key that exists in the resolved config (the file's
                   keys plus every default of the sections it selects)
``+key=value``     add a key that does not exist yet
``++key=value``    set or add, whichever applies
``~key``           delete a key (its default comes back); ``~key=value``
                   deletes it only if it has that value
=================  ===========================================================

The text is read by Hydra's own override parser (hydra-core; a dotted key set to numbers,
``k=5``, ``k=1,2``, ``k=range(0,10)``, is read without importing it, the same way: ``_plain``),
so a key, its operation and its value (with its type) are exactly what Hydra makes of it: ``5`` int, ``5.0``/``1e3``/
``inf`` float, ``true`` bool, ``null`` None, ``[1, 2]`` list, ``{a: 1}`` dict, ``'a,b'`` or
``a\\,b`` a string, ``int(5.5)``/``float()``/``str()``/``bool()``/``sort()`` evaluated.  Text
Hydra rejects is refused with its reason; so is what Hydra accepts and hydroservo does not
support: interpolation ``${...}``, a package ``key@pkg``, a config group path ``a/b``,
``shuffle()``, and here (``run``, ``validate``, ``analyze``) a sweep (``a,b``, ``choice()``,
``range()``, ``interval()``, ``glob()``; ``hydroservo sweep`` takes those, ``parse(text,
sweep=True)``).

Overrides that switch a section's type (``controller.type``, ``plant.model``) are applied
first, as Hydra applies config-group choices before values: the new type keeps the file's
settings it also has, drops the ones it does not have, and fills the rest with its own
defaults, so later overrides are checked against the new type.

The module walks pydantic models generically; ``config.py`` supplies the root model, the
keys of free mappings (``plant.params``: the parameter names) and what a type switch drops
(``Schema``).
"""

from __future__ import annotations

import copy
import decimal
import difflib
import functools
import math
import re
import threading
from dataclasses import dataclass, field
from typing import Any, Callable, get_args, get_origin

from pydantic import BaseModel

from hydrocli.core.inputs import short

_MISSING = object()
#: the most values a sweep of one override may give
MAX_SWEEP = 100000
_OPS = {"CHANGE": "set", "ADD": "add", "FORCE_ADD": "force", "DEL": "delete"}
PREFIX = {"set": "", "add": "+", "force": "++", "delete": "~"}
_PARSING = threading.Lock()  # (one parse at a time: the functions it called are recorded)


class OverrideError(ValueError):
    """A malformed or inapplicable override: one line, naming the override."""


@dataclass(frozen=True)
class Override:
    op: str            # "set" | "add" | "force" | "delete"
    path: tuple[str, ...]
    value: Any         # the parsed value; _MISSING for a bare ``~key``; for a sweep, its first value
    text: str          # as given
    #: a sweep's values in order (``a,b,c``, ``choice()``, ``range()``); None for one value
    values: tuple | None = None

    @property
    def key(self) -> str:
        return ".".join(self.path)

    @property
    def is_sweep(self) -> bool:
        return self.values is not None


@dataclass
class Schema:
    """What the override engine needs to know about a config tree."""

    root: type[BaseModel]
    #: free mappings (dict fields) -> the names they accept, e.g. ("plant", "params") -> parameter names
    free_keys: dict[tuple, Callable[[], list[str]]] = field(default_factory=dict)
    #: type-switch keys -> f(section_raw, new_value) -> {dropped key paths relative to the section}
    switches: dict[tuple, Callable[[dict, Any], list[tuple]]] = field(default_factory=dict)
    #: sections that also take a ``file`` key beside their own (a parameter file's slot, e.g.
    #: ("plant", "params"): ``plant.params.file=fit.yaml`` as ``plant.params={file: fit.yaml}``)
    file_slots: frozenset = frozenset()


# ---------------------------------------------------------------- Hydra's parser


@functools.lru_cache(maxsize=1)
def _hydra():
    """Hydra's override parser, with its functions recording which ones a text calls.

    Imported here, not at the top: hydra-core (with omegaconf and the ANTLR runtime, ~130
    modules) costs about 0.12 s of CPU to import, and only a command given overrides needs
    it (``hydroservo list``, ``show`` and ``--help`` stay fast)."""
    from hydra._internal.grammar.functions import Functions
    from hydra.core.override_parser.overrides_parser import OverridesParser, create_functions
    from hydra.core.override_parser.types import ChoiceSweep, Glob, IntervalSweep, RangeSweep

    class Recording(Functions):
        def eval(self, func):
            self.used.append(func.name)
            return super().eval(func)

    base = create_functions()
    base.functions["sort"] = _sorting_ranges(base.functions["sort"], RangeSweep)
    rec = Recording(definitions=base.definitions, functions=base.functions)
    rec.used = []
    return OverridesParser(functions=rec), rec, (ChoiceSweep, RangeSweep, IntervalSweep, Glob)


def _sorting_ranges(hydra_sort: Callable, RangeSweep: type) -> Callable:
    """Hydra's ``sort()``, except that a sorted ``range()`` holds the range's own values.

    hydra-core 1.3 flips a range by moving its bounds one step, so a range whose last value
    is not ``stop - step`` comes out shifted (``sort(range(0,5,2),reverse=true)`` gives 3, 1,
    -1); Hydra's current parser (its test suite's ``sort:range:non_landing`` cases) gives
    4, 2, 0.  A range is monotonic, so sorting it keeps it or reverses it: the reversed range
    starts at its last value and stops one step beyond its first.  The signature is Hydra's
    (the parser binds the arguments against the registered definition)."""

    def sort(*args, sweep=None, list=None, reverse=False):  # noqa: A002 (Hydra's keyword names)
        r = sweep if sweep is not None else args[0] if len(args) == 1 and list is None else None
        if not isinstance(r, RangeSweep) or r.step == 0:
            return hydra_sort(*args, sweep=sweep, list=list, reverse=reverse)
        start, stop, step = _bounds(r)
        n = sum(1 for _ in _steps(start, stop, step, MAX_SWEEP + 1))
        if n == 0 or n > MAX_SWEEP or (step > 0) != bool(reverse):
            return copy.copy(r)  # empty, refused as too long later, or already in the order asked
        typed = (lambda x: x) if isinstance(start, int) else float  # (a float's repr is its decimal)
        return RangeSweep(start=typed(start + step * (n - 1)), stop=typed(start - step), step=typed(-step),
                          tags=set(r.tags), shuffle=r.shuffle)

    return sort


def _interpolated(v: Any) -> bool:
    if isinstance(v, str):
        return "${" in v
    if isinstance(v, (list, tuple)):
        return any(_interpolated(x) for x in v)
    if isinstance(v, dict):
        return any(_interpolated(k) or _interpolated(x) for k, x in v.items())
    return False


def _bounds(r) -> tuple:
    """A range's start, stop and step: ints when all three are ints, else each as the decimal
    number it is written as (``0.1`` is one tenth, not the binary double nearest to it)."""
    bounds = (r.start, r.stop, r.step)
    if all(isinstance(x, int) for x in bounds):
        return bounds
    return tuple(decimal.Decimal(repr(float(x))) for x in bounds)


def _steps(start, stop, step, cap: int):
    """start, start + step, start + 2 step, ... while short of stop; at most ``cap`` of them."""
    for i in range(cap):
        current = start + step * i
        if not (current < stop if step > 0 else current > stop):
            return
        yield current


def _range_values(quoted: str, r) -> tuple:
    """Hydra's range(start, stop[, step]) values: stop excluded, value i is start + i step in
    decimal arithmetic (Hydra's current ``FloatRange``: ``range(0,1,0.1)`` holds 0.7, where
    hydra-core 1.3's binary arithmetic gives 0.7000000000000001); ints for an int range."""
    if r.step == 0:
        raise OverrideError(f"override {quoted}: range() step must be non-zero")
    start, stop, step = _bounds(r)
    n = max(0, math.ceil((r.stop - r.start) / r.step))
    if n > MAX_SWEEP:
        raise OverrideError(f"override {quoted}: range() gives {n} values (at most {MAX_SWEEP})")
    values = tuple(x if isinstance(x, int) else float(x) for x in _steps(start, stop, step, MAX_SWEEP + 1))
    if not values:
        raise OverrideError(f"override {quoted}: range() is empty ({r.start:g} to {r.stop:g} by {r.step:g})")
    return values


#: a key of dotted plain names, and a number as Hydra's grammar writes an int or a float
#: (no underscores, no leading zeros, no bare dot, no inf/nan: those go to Hydra's parser)
_KEY_TEXT = r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*"
_INT_TEXT = r"[+-]?(?:0|[1-9][0-9]*)"
_NUM_TEXT = _INT_TEXT + r"(?:\.[0-9]+)?(?:[eE][+-]?[0-9]+)?"
_PLAIN = re.compile(rf"(\+{{0,2}})({_KEY_TEXT})=({_NUM_TEXT}(?:,{_NUM_TEXT})*|range\(({_INT_TEXT})"
                    rf"(?:,({_INT_TEXT})(?:,({_INT_TEXT}))?)?\))")
_INT = re.compile(_INT_TEXT)


@dataclass(frozen=True)
class _Range:
    """range(start, stop, step) of ints, as ``_range_values`` reads Hydra's RangeSweep."""
    start: int
    stop: int
    step: int


def _number(text: str) -> int | float:
    return int(text) if _INT.fullmatch(text) else float(text)


def _plain(text: str, sweep: bool) -> Override | None:
    """The Override of an override that sets a dotted key to numbers (``k=5``, ``+k=1e3``,
    ``k=1,2,3``, ``k=range(0,10,2)``, ``k=range(10)``), which Hydra's parser reads the same (tests/
    test_hydra_corpus.py compares the two on every case of Hydra's own tests and more), without
    importing hydra-core (about 60 ms of a command's start); None for anything else, and for a
    sweep where one value belongs (Hydra's parser then says why)."""
    m = _PLAIN.fullmatch(text)
    if m is None:
        return None
    prefix, key, value, a, b, c = m.groups()
    op = {"": "set", "+": "add", "++": "force"}[prefix]
    path = tuple(key.split("."))
    if a is not None:
        if not sweep:
            return None
        start, stop = (0, int(a)) if b is None else (int(a), int(b))  # (range(stop) starts at 0, as Hydra's)
        values = _range_values(short(text), _Range(start, stop, int(c) if c is not None else 1))
        return Override(op, path, values[0], text, values)
    items = value.split(",")
    if len(items) == 1:
        return Override(op, path, _number(value), text)
    if not sweep:
        return None
    values = tuple(_number(x) for x in items)
    return Override(op, path, values[0], text, values)


@functools.lru_cache(maxsize=4096)
def parse(text: str, sweep: bool = False) -> Override:
    """One override string -> Override, as Hydra's parser reads it; OverrideError (one line)
    if Hydra rejects it or it uses what hydroservo does not support.  ``sweep`` accepts a
    sweep (``a,b,c``, ``choice()``, ``range()``): its values are ``Override.values``.  A key set
    to numbers is read without importing Hydra (``_plain``: the same Override)."""
    got = _plain(text, sweep)
    return got if got is not None else _parse_hydra(text, sweep)


def _parse_hydra(text: str, sweep: bool = False) -> Override:
    """``parse`` by Hydra's parser itself."""
    quoted = short(text)
    parser, rec, (ChoiceSweep, RangeSweep, IntervalSweep, Glob) = _hydra()
    with _PARSING:
        rec.used = []
        try:
            h, error = parser.parse_override(text), None
        except Exception as exc:  # Hydra's parser raises HydraException (and others from its functions)
            h, error = None, exc
        used = list(rec.used)
    if error is not None:
        why = " ".join(str(error).split("\n")[0].split()) or type(error).__name__
        if "(" in text.partition("=")[2]:  # (a function of the grammar, misspelt or given wrong arguments)
            raise OverrideError(f"override {quoted}: not Hydra's override grammar ({why}); a sweep's values "
                                "are a,b,c, range(start,stop[,step]) (stop excluded) or choice(a,b,...), e.g. "
                                "k3=range(100,900,100)") from None
        raise OverrideError(f"override {quoted}: not Hydra's override grammar ({why}); expected KEY=VALUE, "
                            "+KEY=VALUE, ++KEY=VALUE or ~KEY, e.g. plant.params.k=20000 (quote a value with "
                            "special characters: name='a=b')") from None
    op, key = _OPS[h.type.name], h.key_or_group
    if h.package is not None:
        raise OverrideError(f"override {quoted}: a package (key@{h.package}) is not supported; hydroservo "
                            "has no config packages (give the key's dotted path)")
    if "/" in key:
        raise OverrideError(f"override {quoted}: a config group path ({key}) is not supported; hydroservo "
                            "has no config groups (give the key's dotted path, e.g. plant.model=reduced)")
    if not key:
        raise OverrideError(f"override {quoted}: empty key; expected a dotted path like plant.params.k")
    if "shuffle" in used:
        raise OverrideError(f"override {quoted}: shuffle() is not supported: its order is random, and a run "
                            "or a sweep must be the same every time (give the values in the order wanted)")
    path = tuple(key.split("."))
    if h.value_type is None:
        return Override(op, path, _MISSING, text)
    v = h.value()
    if "tag" in used and getattr(v, "tags", True):  # (a tag() without tags is the sweep itself, as in Hydra)
        raise OverrideError(f"override {quoted}: tag() is not supported: it labels a sweep for Hydra's "
                            "sweeper plugins, which hydroservo has none of")
    if isinstance(v, Glob):
        raise OverrideError(f"override {quoted}: glob() selects Hydra config groups; hydroservo has none "
                            "(list the values: key=a,b,c)")
    if isinstance(v, IntervalSweep):
        raise OverrideError(f"override {quoted}: interval() is for optimisers; use range(start,stop,step) "
                            "or a random: section in a sweep file")
    items = [h._convert_value(x) for x in v.list] if isinstance(v, ChoiceSweep) else None  # (unquoted)
    if _interpolated(items if items is not None else v):
        raise OverrideError(f"override {quoted}: interpolation ${{...}} is not supported; give the value "
                            "itself")
    if isinstance(v, (ChoiceSweep, RangeSweep)):
        form = ("range()" if isinstance(v, RangeSweep) else "a,b,c" if v.simple_form else "choice()")
        if not sweep:
            raise OverrideError(f"override {quoted}: a sweep ({form}) is for hydroservo sweep; here a key "
                                "takes one value (a list is [a,b]; quote a string with a comma: 'a,b')")
        if op == "delete":
            raise OverrideError(f"override {quoted}: ~KEY deletes a key; it takes no sweep ({form})")
        values = _range_values(quoted, v) if isinstance(v, RangeSweep) else tuple(items)
        return Override(op, path, values[0], text, values)
    return Override(op, path, v, text)


def value_text(v: Any) -> str:
    """The override text of a value, read back by ``parse`` as the same value of the same
    type (a string that would read as something else is quoted)."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if isinstance(v, int) or math.isfinite(v) else str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(value_text(x) for x in v) + "]"
    if isinstance(v, dict):
        items = []
        for k, x in v.items():
            if not isinstance(k, str) or not _bare(k):
                raise OverrideError(f"the key {short(k)} of {short(v)} cannot be written as an override")
            items.append(f"{k}:{value_text(x)}")
        return "{" + ",".join(items) + "}"
    s = str(v)
    if _bare(s):
        return s
    from hydra.core.override_parser.types import Quote, QuotedString

    return QuotedString(s, Quote.single).with_quotes()


def _bare(s: str) -> bool:
    """Does ``s`` read back from ``key=s`` as the string ``s`` itself?"""
    if not s or s != s.strip():
        return False
    try:
        o = parse(f"k={s}")
    except OverrideError:
        return False
    return o.values is None and type(o.value) is str and o.value == s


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
        if last and part == "file" and tuple(path[:i]) in schema.file_slots:
            return _Found(True, current=sub)
        extra = {"file"} if tuple(path[:i]) in schema.file_slots else set()
        if cls == "free":
            names = set(schema.free_keys.get(tuple(path[:i]), lambda: [])()) | (
                set(node) if isinstance(node, dict) else set()) | extra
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
            return _Found(False, _unknown(part, set(cls.model_fields) | extra), depth=i + 1)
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
            _set(raw, o.path, copy.deepcopy(o.value))  # (parse caches its results)
        elif o.op == "add":
            if found.exists:
                now = "a setting the config has already, at its default" if found.current is _MISSING else \
                    f"already in the config (value {short(found.current)})"
                raise OverrideError(f"override {quoted}: {o.key}: {now}; use {o.text[1:]} or +{o.text}")
            _set(raw, o.path, copy.deepcopy(o.value))
        elif o.op == "force":
            _set(raw, o.path, copy.deepcopy(o.value))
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


__all__ = ["Override", "OverrideError", "Schema", "parse", "value_text", "apply", "lookup", "prune_to_model",
           "PREFIX", "MAX_SWEEP"]
