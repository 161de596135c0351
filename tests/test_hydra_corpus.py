"""Hydra's own override-parser test cases, run through hydroservo's two override paths.

``hydra_override_cases.json`` holds, as data, every case of Hydra's parser tests
(``tests/test_overrides_parser.py`` of facebookresearch/hydra; the file names the commit):
the override text and what Hydra's tests expect of it.  Each goes through
``hydrocli.config.overrides.parse`` (``run``, ``validate``, ``analyze``: one value per key) and
``hydrocli.sweep.grammar.parse`` (``sweep``: axes allowed), and must come out as Hydra says:

* Hydra accepts one value: the same operation, key and value, of the same type throughout;
* Hydra accepts a sweep: the sweep path gives its values in order; the one-value path refuses
  it, saying it is a sweep;
* Hydra rejects the text: both paths refuse it as not Hydra's grammar;
* where the case names what hydroservo does instead (``hydroservo``: a feature it does not
  have, with the reason), that: the one-line refusal holds the words given.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from hydrocli.config import ConfigError
from hydrocli.config import overrides as ov
from hydrocli.sweep import grammar
from test_override_grammar import _same as same  # equal, and of the same type all the way down

DATA = json.loads((Path(__file__).parent / "hydra_override_cases.json").read_text(encoding="utf-8"))
CASES = DATA["cases"]


def decode(v):
    if isinstance(v, list):
        return [decode(x) for x in v]
    if isinstance(v, dict):
        if "float" in v:
            return float(v["float"])
        return {decode(k): decode(x) for k, x in v["dict"]}
    return v


def refusal(mode: str, text: str) -> str | None:
    """The one-line refusal of a path, or None if it accepts."""
    try:
        ov.parse(text, sweep=False) if mode == "run" else grammar.parse(text)
    except (ov.OverrideError, ConfigError) as exc:
        return str(exc)
    return None


def check(case: dict, mode: str) -> str:
    """'' if hydroservo's path agrees with Hydra's case (or differs as the case says), else why not."""
    text, h, note = case["override"], case["hydra"], case.get("hydroservo", {})
    why = refusal(mode, text)
    if "refuses" in note:
        if why is None:
            return "accepted; the case says hydroservo refuses it"
        if "\n" in why or not any(w in why for w in note["refuses"]):
            return f"refused without naming {note['refuses']}: {why}"
        return ""
    if not h["accepts"] and "value" not in note:
        if why is None:
            return "accepted what Hydra rejects"
        return "" if "not Hydra's override grammar" in why and "\n" not in why else f"refused otherwise: {why}"
    if "sweep" in h and mode == "run":
        return "" if why is not None and "a sweep" in why else f"a sweep not refused as one: {why}"
    if why is not None:
        return f"refused what Hydra accepts: {why}"
    if mode == "run":
        o = ov.parse(text, sweep=False)
        op, key, value, values = o.op, o.key, (None if o.value is ov._MISSING else o.value), o.values
    else:
        o = grammar.parse(text)
        op, key, value, values = o.op, o.key, o.value, o.values
    if "value" in note:
        return "" if values is None and same(value, note["value"]) else f"value {value!r}, not {note['value']!r}"
    if op != h["op"] or key != h["key"]:
        return f"{op} {key}, not {h['op']} {h['key']}"
    if "sweep" in h:
        want = decode(h["sweep"])
        return "" if values is not None and same(list(values), want) else f"values {values!r}, not {want!r}"
    if values is not None:
        return f"a sweep {values!r} where Hydra has one value"
    want = decode(note.get("value", h.get("value")))
    if h.get("bare"):
        return "" if value is None else f"value {value!r} for a bare ~KEY"
    return "" if same(value, want) else f"value {value!r} ({type(value).__name__}), not {want!r}"


def test_the_data_is_hydras_whole_parser_suite():
    assert DATA["source"]["repository"] == "facebookresearch/hydra"
    assert len(CASES) >= 500 and len({(c["hydra_test"], c["override"]) for c in CASES}) >= 450
    tests = Counter(c["hydra_test"].split("[")[0] for c in CASES)
    assert len(tests) >= 25
    outcomes = Counter("rejects" if not c["hydra"]["accepts"] else "differs" if "hydroservo" in c else
                       "sweep" if "sweep" in c["hydra"] else "value" for c in CASES)
    assert min(outcomes.values()) >= 10, outcomes
    for c in CASES:
        if "hydroservo" in c:
            assert c["hydroservo"]["reason"].strip()


@pytest.mark.parametrize("mode", ["run", "sweep"])
def test_every_case_agrees_with_hydra(mode):
    wrong = {f"{c['hydra_test']} {c['override']!r}": why for c in CASES if (why := check(c, mode))}
    assert not wrong, f"{len(wrong)} of {len(CASES)} cases: " + "; ".join(f"{k}: {v}" for k, v in list(wrong.items())[:20])


@pytest.mark.parametrize("text, values", [
    ("key=sort(range(0,5,2),reverse=True)", (4, 2, 0)),   # the range's own values, reversed
    ("key=sort(range(7,0,-3))", (1, 4, 7)),
    ("key=range(0,1,0.1)", tuple(i / 10 for i in range(10))),   # decimal steps: 0.7, not 0.7000000000000001
    ("key=sort(range(1,0,-0.1))", tuple(i / 10 for i in range(1, 11))),
])
def test_ranges_are_hydras_current_arithmetic(text, values):
    assert grammar.parse(text).values == values
