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


def _outcome(parse, text: str, sweep: bool):
    try:
        o = parse(text, sweep)
    except ov.OverrideError as exc:
        return ("refused", str(exc))
    return ("accepted", o.op, o.path, o.value, o.values, o.text)


_NUMBERS = ["0", "5", "-3", "+7", "0.5", "-0.0", "1e3", "1E-3", "10e0", "2.50", "1.5e+10", "12345678901234567890",
            "007", "1_000", "1.", ".5", "1e", "inf", "-nan", "0x10", "1,2,3", "1,2.5,-3e2", "1, 2", "1,,2", "1,",
            "range(0,10)", "range(10,0,-3)", "range(-5,5,2)", "range(0,10,0)", "range(0,0)", "range(0,300000)",
            "range(0, 10)", "range(0.5,2)", "range(1,2,3,4)", "range(+1,4)", "range(01,4)", "range(5)", "range(0)",
            "range(-3)", "range(+4)", "range(2.5)", "range()", "range(5,)"]
_KEYS = ["k", "a.b", "a_b.c_1", "_x", "A9.b", "a-b", "a..b", "9a", "a.", "$a", "a@pkg", "a/b"]


@pytest.mark.parametrize("sweep", [False, True])
def test_numbers_read_without_hydra_are_what_hydras_parser_makes_of_them(sweep):
    """``overrides._plain`` (a key set to numbers, read without importing hydra-core) gives,
    for every text it takes, the Override of Hydra's parser (op, key, value and values of the
    same types, or the same refusal); it takes the common forms and leaves the rest to Hydra."""
    texts = [c["override"] for c in CASES] + [f"{p}{k}={v}" for p in ("", "+", "++", "~") for k in _KEYS
                                               for v in _NUMBERS]
    taken = 0
    for text in texts:
        try:
            plain = ov._plain(text, sweep)
        except ov.OverrideError as exc:
            got = ("refused", str(exc))
        else:
            if plain is None:  # (left to Hydra's parser)
                continue
            got = ("accepted", plain.op, plain.path, plain.value, plain.values, plain.text)
        taken += 1
        assert same(got, _outcome(ov._parse_hydra, text, sweep)), text
    assert taken >= (60 if sweep else 40)
    assert ov._plain("seed=range(1000,2000)", True).values == tuple(range(1000, 2000))
    assert ov._plain("seed=range(1000)", True).values == tuple(range(1000))
    assert ov._plain("k=1,2", False) is None and ov._plain("k=abc", sweep) is None


def test_a_command_of_numeric_overrides_does_not_import_hydra(tmp_path):
    import os
    import subprocess
    import sys

    code = ("import sys; from hydrocli.config import overrides as ov; from hydrocli.sweep import grammar; "
            "ov.parse('seed=2'); ov.parse('+plant.params.k=2e4'); grammar.parse('seed=range(1,5)'); grammar.parse('seed=range(1000)'); "
            "grammar.parse('controller.gains.k3=250,500'); print('hydra' in sys.modules)")
    root = Path(__file__).resolve().parents[1]
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(root)})
    assert p.returncode == 0 and p.stdout.strip() == "False", p.stderr
