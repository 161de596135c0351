"""``hydroservo list --where`` and ``--sort``: a small expression grammar over run entries.

A condition is ``FIELD OP VALUE`` with no spaces needed; several ``--where`` must all hold.

==========  ================================================================================
OP          meaning
==========  ================================================================================
``=``       equal: numbers compare as numbers (``plant.k=20000`` matches 2e4), text as a
            shell pattern (``name=ch2_*``); ``==`` is the same
``!=``      not equal (a run without the field matches)
``<`` ...   ``<``, ``<=``, ``>``, ``>=``: numbers only
``~``       contains, case-insensitive (``note~friction``)
==========  ================================================================================

A number without a unit is SI (``position_p2p>0.01``, in m, as runs are stored); a number with a
display unit (``position_p2p>10mm``, ``load_pressure_max<25bar``, ``valve_position_p2p>5um``,
``force_max>1.2kN``, ``3MPa``, ``rms_error_pct<5%``) is read in it (``hydrocli.core.units.read``).

FIELD is, in this order:

* ``id``, ``name``, ``status`` (complete, failed, interrupted, damaged, unreadable,
  incomplete), ``verdict`` (stable, unstable or unknown), ``sweep``, ``created``,
  ``controller``, ``plant_model``, ``note`` (all notes' text), ``tag.KEY``;
* a metric (``rms_error_pct``, ``position_p2p``, ... as ``hydroservo show`` lists them);
* ``plant.NAME`` or ``plant.params.NAME``: the plant parameter the run used (``plant.k``);
* any key of the resolved config (``controller.gains.Kp``, ``duration``, ``reference.kind``);
* any root attribute of the run file (``seed``, ``git_commit``, ``rerun_of``).

``--sort FIELD`` sorts ascending, ``--sort -FIELD`` descending; runs without the field go last.
"""

from __future__ import annotations

import difflib
import fnmatch
import math
import re
from dataclasses import dataclass
from typing import Any

from hydrocli.core import units
from hydrocli.storage import RunEntry

OPS = ("<=", ">=", "!=", "==", "=", "<", ">", "~")
_SPECIAL = ("id", "run_id", "name", "status", "verdict", "sweep", "created", "controller", "plant_model", "note")
_MISSING = object()


class QueryError(ValueError):
    """A malformed --where or --sort: one line (exit code 2)."""


@dataclass(frozen=True)
class Condition:
    field: str
    op: str
    value: str
    text: str

    def wanted(self) -> tuple[float | None, str | None]:
        """(the number VALUE means, in SI; the SI unit it was given in, None for a bare number)."""
        n = _number(self.value)
        if n is not None:
            return n, None
        q = units.read(self.value)
        return q if q is not None else (None, None)

    def matches(self, e: RunEntry) -> bool:
        have = value_of(e, self.field)
        if have is _MISSING or have is None:
            return self.op == "!="
        want_num, want_unit = self.wanted()
        stored = unit_of(e, self.field)
        if want_unit is not None and stored is not None and stored != want_unit:
            raise QueryError(f"--where {self.text!r}: {self.field} is stored in {stored or 'no unit'}, "
                             f"{self.value!r} is in {want_unit}")
        have_num = _number(have)
        if self.op == "~":
            return self.value.lower() in str(have).lower()
        if self.op in ("=", "==", "!="):
            if want_num is not None and have_num is not None:
                eq = have_num == want_num or math.isclose(have_num, want_num, rel_tol=1e-12)
            else:
                eq = fnmatch.fnmatchcase(_text(have), self.value)
            return eq if self.op != "!=" else not eq
        if want_num is None:
            raise QueryError(f"--where {self.text!r}: {self.op} compares numbers, got {self.value!r}")
        if have_num is None:
            return False
        return {"<": have_num < want_num, "<=": have_num <= want_num, ">": have_num > want_num,
                ">=": have_num >= want_num}[self.op]


def parse(text: str) -> Condition:
    m = re.match(r"^\s*([A-Za-z_][A-Za-z0-9_.\-]*)\s*(<=|>=|!=|==|=|<|>|~)\s*(.*?)\s*$", text)
    if not m:
        raise QueryError(f"--where {text[:80]!r}: expected FIELD OP VALUE, e.g. rms_error_pct<10, plant.k=20000 "
                         f"or status=complete (OP: {' '.join(OPS)})")
    return Condition(m.group(1), m.group(2), m.group(3), text)


def value_of(e: RunEntry, name: str) -> Any:
    """The value of a field for one run (see the module docstring), or _MISSING."""
    a = e.attrs
    if name in ("id", "run_id"):
        return e.run_id
    if name == "name":
        return e.name
    if name == "status":
        return e.status
    if name == "verdict":
        v = str(a.get("stability", "")) or _MISSING
        return v.split(":")[0] if isinstance(v, str) else v
    if name == "sweep":
        return a.get("sweep", e.tags.get("sweep", _MISSING))
    if name == "note":
        return " ".join(str(n.get("text", "")) for n in e.notes) if e.notes else _MISSING
    if name.startswith("tag."):
        return e.tags.get(name[4:], _MISSING)
    if name in a and name in _SPECIAL:
        return a[name]
    if name in e.metrics:
        return e.metrics[name][0]
    for prefix in ("plant.params.", "plant."):
        if name.startswith(prefix) and name[len(prefix):] in e.params:
            return e.params[name[len(prefix):]]
    if name in e.config:
        return e.config[name]
    if name in a:
        return a[name]
    return _MISSING


def unit_of(e: RunEntry, name: str) -> str | None:
    """The SI unit a field is stored in, where the run says it (a metric's); None otherwise."""
    if name in e.metrics and name not in _SPECIAL:
        return str(e.metrics[name][1])
    return None


def no_match(entries: list[RunEntry], where: list[str]) -> str:
    """Why a --where may have matched nothing, in one clause: "" or, for each word it asks a field
    to equal, the words the field takes (the closest one suggested: ``verdict=stabel``); for each
    numeric condition, the range its field takes over the runs (``position_p2p ranges 0.0163 ... 0.0191 m (16.3
    ... 19.1 mm) over 5 runs``), after "values without a unit are SI" when one was given bare for a
    field shown in another unit than it is stored in."""
    parts, bare = [], False
    for c in (parse(w) for w in where):
        want, unit = c.wanted()
        if want is None and c.op in ("=", "=="):  # (a word: the words the field takes, the closest first)
            words = sorted({_text(v) for e in entries if (v := value_of(e, c.field)) is not _MISSING and v is not None})
            if words and _number(words[0]) is None:
                close = difflib.get_close_matches(c.value, words, n=1)
                listed = (", ".join(words[:8]) + f", ... ({len(words)} in all)" if len(words) > 8 else
                          " or ".join([", ".join(words[:-1]), words[-1]] if len(words) > 1 else words))
                parts.append((f"did you mean {c.field}={close[0]}? " if close else "")
                             + f"{c.field} is {listed} in these runs")
            continue
        if c.op == "~" or want is None:
            continue
        have = [(n, unit_of(e, c.field)) for e in entries if (n := _number(value_of(e, c.field))) is not None
                and value_of(e, c.field) is not _MISSING]
        if not have:
            parts.append(f"no run has a number for {c.field}")
            continue
        lo, hi = min(n for n, _ in have), max(n for n, _ in have)
        si = next((u for _, u in have if u), "")
        text = f"{c.field} ranges {lo:.3g} ... {hi:.3g}" + (f" {si}" if si and si != "1" else "")
        shown, k = units.shown(si, max(abs(lo), abs(hi)), of=c.field) if si else ("", 1.0)
        if shown != si:  # stored in SI, shown in another unit: a bare number was read in SI
            text += f" ({lo * k:.3g} ... {hi * k:.3g} {shown})"
            bare = bare or unit is None
        parts.append(f"{text} over {len(have)} run{'s' * (len(have) != 1)}")
    if not parts:
        return ""
    return ("values without a unit are SI: " if bare else "") + "; ".join(parts)


def bare_numbers(entries: list[RunEntry], where: list[str]) -> str:
    """A note on the conditions of ``where`` that compare a field shown in another unit than
    its SI one with a bare number (``load_pressure_max>40``: 40 Pa, where 40 bar was likely
    meant), or "": said when such a condition kept every run."""
    out = []
    for c in (parse(w) for w in where):
        want, unit = c.wanted()
        if want is None or unit is not None or c.op in ("=", "==", "!=", "~"):
            continue
        si = next((u for e in entries if (u := unit_of(e, c.field))), "")
        if not si or si == "1":
            continue
        shown, k = units.shown(si, abs(want) or 1.0, of=c.field)
        if shown != si:
            out.append(f"{c.text}: a number without a unit is SI, {want:g} {si}; write {want:g}{shown} for {shown}")
    return "; ".join(out)


def fields_of(e: RunEntry) -> set[str]:
    out = set(_SPECIAL) | set(e.metrics) | {f"plant.{k}" for k in e.params} | set(e.config) | set(e.attrs)
    return out | {f"tag.{k}" for k in e.tags}


def check_fields(names: list[str], entries: list[RunEntry], what: str) -> None:
    """QueryError if no run has a field (a typo would otherwise match nothing, silently)."""
    readable = [e for e in entries if e.attrs]
    if not readable:
        return
    known: set[str] = set()
    for e in readable:
        known |= fields_of(e)
    for name in names:
        if name in known or name.startswith("tag.") or name in _SPECIAL:
            continue
        close = difflib.get_close_matches(name, sorted(known), n=1)
        hint = f"; did you mean {close[0]}?" if close else ""
        raise QueryError(f"{what}: no run has a field {name!r}{hint} (fields: id, name, status, verdict, sweep, "
                         "a metric, plant.NAME, a config key, tag.KEY)")


def select(entries: list[RunEntry], where: list[str], sort: str | None) -> list[RunEntry]:
    conds = [parse(w) for w in where]
    check_fields([c.field for c in conds], entries, "--where")
    out = [e for e in entries if all(c.matches(e) for c in conds)]
    if sort:
        desc = sort.startswith("-")
        key = sort.lstrip("-+")
        if not re.match(r"^[A-Za-z_][A-Za-z0-9_.\-]*$", key):
            raise QueryError(f"--sort {sort[:80]!r}: expected FIELD or -FIELD, e.g. --sort -rms_error_pct")
        check_fields([key], entries, "--sort")
        have = [e for e in out if value_of(e, key) not in (_MISSING, None)]
        rest = [e for e in out if value_of(e, key) in (_MISSING, None)]

        def k(e):
            v = value_of(e, key)
            n = _number(v)
            return (0, n, "") if n is not None else (1, 0.0, _text(v))

        out = sorted(have, key=k, reverse=desc) + rest
    return out


def _number(v) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)):
        return float(v)
    try:
        return float(str(v))
    except ValueError:
        return None


def _text(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


__all__ = ["QueryError", "Condition", "parse", "select", "value_of", "unit_of", "no_match", "bare_numbers"]
