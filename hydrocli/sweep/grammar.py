"""The sweep override grammar: Hydra's, where it means something here.

    key=value                  a fixed override, as for ``hydroservo run``
    key=a,b,c                  one axis: the listed values
    key=range(start,stop)      one axis: start, start+1, ... (stop excluded, as in Hydra)
    key=range(start,stop,step) with a step (floats allowed; values rounded to 12 digits)
    key=choice(a,b,c)          the same as a,b,c
    +key=value                 accepted (a key is added when the config lacks it)

Values are YAML scalars (``1e3``, ``2.5e-7``, ``true``, ``lpd``); quote a value that holds
a comma (``key='a,b'``).  ``glob()`` and ``interval()`` are refused with a reason:
hydroservo has no config groups to glob, and an interval is for optimisers, not grids.

A key may be the last parts of a path (``k3`` for ``controller.gains.k3``) when they name
exactly one setting of the config; ``resolve_key`` expands it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import yaml

from hydrocli.config import ConfigError, parse_override

_FUNC = re.compile(r"^\s*([A-Za-z_]+)\((.*)\)\s*$", re.S)


@dataclass(frozen=True)
class Override:
    """``key`` (dotted), and either ``values`` (an axis) or a fixed ``value``."""

    text: str
    key: str
    values: tuple | None
    value: Any = None

    @property
    def is_axis(self) -> bool:
        return self.values is not None


def scalar(text: str) -> Any:
    """A YAML scalar, with ``1e3``-style numbers read as numbers (YAML 1.1 reads them as text)."""
    text = text.strip()
    try:
        v = yaml.safe_load(text) if text else ""
    except yaml.YAMLError:
        return text
    if isinstance(v, str) and not (text[:1] in "'\"" and text[-1:] == text[:1]):
        for conv in (int, float):
            try:
                return conv(v)
            except ValueError:
                pass
    return v


def split_top(text: str) -> list[str]:
    """Split on commas outside quotes and brackets."""
    parts, depth, quote, cur = [], 0, "", []
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return parts


def frange(text: str, args: list[str]) -> tuple:
    """Hydra's range(start, stop[, step]): stop excluded."""
    if not 1 <= len(args) <= 3:
        raise ConfigError(f"override {text!r}: range() takes (stop), (start, stop) or (start, stop, step)")
    nums = []
    for a in args:
        v = scalar(a)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"override {text!r}: range() needs numbers, got {a.strip()!r}")
        nums.append(v)
    start, stop, step = (0, nums[0], 1) if len(nums) == 1 else (nums[0], nums[1], nums[2] if len(nums) == 3 else 1)
    if step == 0:
        raise ConfigError(f"override {text!r}: range() step must be non-zero")
    n = max(0, math.ceil((stop - start) / step - 1e-9))
    if n == 0:
        raise ConfigError(f"override {text!r}: range() is empty ({start:g} to {stop:g} by {step:g})")
    if n > 100000:
        raise ConfigError(f"override {text!r}: range() gives {n} values (at most 100000)")
    if all(isinstance(v, int) for v in (start, stop, step)):
        return tuple(start + i * step for i in range(n))
    return tuple(float(f"{start + i * step:.12g}") for i in range(n))


def parse(text: str) -> Override:
    """One command-line override -> ``Override`` (ConfigError with one line if malformed)."""
    key = ".".join(parse_override(text)[0])  # the key checks of `hydroservo run`
    raw = text.partition("=")[2]
    m = _FUNC.match(raw)
    if m:
        fn, inner = m.group(1), m.group(2)
        args = split_top(inner) if inner.strip() else []
        if fn == "range":
            return Override(text, key, frange(text, args))
        if fn == "choice":
            if not args:
                raise ConfigError(f"override {text!r}: choice() needs at least one value")
            return Override(text, key, tuple(scalar(a) for a in args))
        if fn == "glob":
            raise ConfigError(f"override {text!r}: glob() selects Hydra config groups; hydroservo has none "
                              "(list the values: key=a,b,c)")
        if fn == "interval":
            raise ConfigError(f"override {text!r}: interval() is for optimisers; use range(start,stop,step) "
                              "or a random: section in a sweep file")
        raise ConfigError(f"override {text!r}: unknown sweep function {fn}() (allowed: range, choice)")
    parts = split_top(raw)
    if len(parts) > 1:
        if any(not p.strip() for p in parts):
            raise ConfigError(f"override {text!r}: an empty value in the list")
        return Override(text, key, tuple(scalar(p) for p in parts))
    return Override(text, key, None, scalar(raw))


def leaf_paths(tree: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for k, v in tree.items():
        p = prefix + (str(k),)
        out.extend(leaf_paths(v, p) if isinstance(v, dict) and v else [p])
    return out


def resolve_key(key: str, resolved: dict, where: str) -> str:
    """Expand a shorthand key (``k3``) to its full path in the resolved config."""
    parts = tuple(key.split("."))
    if parts[0] in resolved:
        return key
    hits = sorted({".".join(p) for p in leaf_paths(resolved) if p[-len(parts):] == parts})
    if len(hits) == 1:
        return hits[0]
    if len(hits) > 1:
        raise ConfigError(f"{where}: {key}: ambiguous; it names {', '.join(hits)} (give the full path)")
    raise ConfigError(f"{where}: {key}: no such setting in the config (allowed top-level keys: "
                      f"{', '.join(sorted(resolved))})")


def yaml_value(v: Any) -> str:
    """The override text of a value, read back by the config loader as the same value."""
    if isinstance(v, float):
        text = repr(v)
        if "e" in text or "E" in text:
            mant, _, exp = text.lower().partition("e")
            mant = mant if "." in mant else mant + ".0"
            exp = exp if exp[:1] in "+-" else "+" + exp
            text = f"{mant}e{exp}"
        return text
    if isinstance(v, str):
        return v if scalar(v) == v and "," not in v else "'" + v.replace("'", "''") + "'"
    return yaml.safe_dump(v, default_flow_style=True).strip().removesuffix("...").strip()
