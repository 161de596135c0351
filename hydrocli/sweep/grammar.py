"""The sweep override grammar: Hydra's own (hydrocli.config.overrides reads it with Hydra's
parser), with sweeps allowed.

    key=value                  a fixed override, as for ``hydroservo run``
    +key=value, ++key=value    add, or set-or-add, a fixed key; ``~key`` deletes one
    key=a,b,c                  one axis: the listed values (``+``/``++`` apply to each point)
    key=choice(a,b,c)          the same as a,b,c
    key=range(start,stop)      one axis: start, start+1, ... (stop excluded, as in Hydra)
    key=range(start,stop,step) with a step (floats allowed, Hydra's arithmetic)
    key=sort(a,b,c)            the values sorted (``reverse=true`` for descending)

Values are typed as Hydra types them (``1e3`` and ``inf`` floats, ``true`` a bool, ``010``
and ``1:30`` strings); quote a value that holds a comma (``key='a,b'``) or escape it
(``key=a\\,b``).  ``glob()``, ``interval()``, ``shuffle()``, ``tag()``, interpolation and
packages are refused with a reason.

A key may be the last parts of a path (``k3`` for ``controller.gains.k3``) when they name
exactly one setting of the config; ``resolve_key`` expands it.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any

from hydrocli.config import ConfigError
from hydrocli.config import overrides as _ov


@dataclass(frozen=True)
class Override:
    """``key`` (dotted), ``op`` (set, add, force, delete), and either ``values`` (an axis) or
    a fixed ``value`` (``None`` for a bare ``~key``)."""

    text: str
    key: str
    values: tuple | None
    value: Any = None
    op: str = "set"

    @property
    def is_axis(self) -> bool:
        return self.values is not None

    @property
    def prefix(self) -> str:
        return _ov.PREFIX[self.op]

    def fixed_text(self, key: str) -> str:
        """This fixed override with its key written as ``key`` (the value as given)."""
        eq, raw = self.text.partition("=")[1:]
        return f"{self.prefix}{key}{eq}{raw}"


def parse(text: str) -> Override:
    """One command-line override -> ``Override`` (ConfigError with one line if malformed)."""
    try:
        o = _ov.parse(text, sweep=True)
    except _ov.OverrideError as exc:
        raise ConfigError(str(exc)) from None
    value = None if o.value is _ov._MISSING else o.value
    return Override(text, o.key, o.values, value, o.op)


def point_text(op: str, key: str, value: Any) -> str:
    """The override of one point's value of an axis (``op`` as the axis was given)."""
    try:
        return f"{_ov.PREFIX[op]}{key}={_ov.value_text(value)}"
    except _ov.OverrideError as exc:
        raise ConfigError(f"{key}: {exc}") from None


def leaf_paths(tree: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for k, v in tree.items():
        p = prefix + (str(k),)
        out.extend(leaf_paths(v, p) if isinstance(v, dict) and v else [p])
    return out


def closest_setting(key: str, resolved: dict) -> str | None:
    """A typo of a shorthand key: the one setting of ``resolved`` whose last parts are closest to
    ``key`` ("k4x" -> controller.gains.k4), or None."""
    parts = key.split(".")
    tails: dict[str, set] = {}
    for p in leaf_paths(resolved):
        if len(p) >= len(parts):
            tails.setdefault(".".join(p[-len(parts):]), set()).add(".".join(p))
    close = [c for c in difflib.get_close_matches(key, sorted(tails), n=3) if len(tails[c]) == 1]
    return next(iter(tails[close[0]])) if close else None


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
    near = closest_setting(key, resolved)
    hint = f"; did you mean {near}?" if near else ""
    raise ConfigError(f"{where}: {key}: no such setting in the config{hint} (allowed top-level keys: "
                      f"{', '.join(sorted(resolved))})")


def full_key(o: Override, resolved: dict, where: str) -> str:
    """The full path of an override's key: ``+key`` adds a key, so it is taken as given;
    ``++key`` is expanded when it names one existing setting, else taken as given."""
    if o.op == "add":
        return o.key
    try:
        return resolve_key(o.key, resolved, where)
    except ConfigError:
        if o.op == "force":
            return o.key
        raise
