"""The override grammar against Hydra's own parser (a differential test).

Every case of the corpus (each construct of Hydra's override grammar documentation, the
YAML-1.1 traps, malformed text) goes through Hydra's parser (hydra-core, a fresh
``OverridesParser``) and through ``hydrocli.config.overrides.parse`` in both modes: one
value (``run``, ``validate``, ``analyze``) and sweeps allowed (``sweep``, ``analyze
--sweep``).  Each answer is one of

* identical: the same key, operation, value and value type (a sweep: the same values,
  each of the same type, in the same order);
* refused, Hydra rejects it too (our message says "not Hydra's override grammar" and
  carries Hydra's reason);
* refused with a named reason that holds for Hydra's parse (interpolation, a package, a
  config group path, shuffle(), tag(), glob(), interval(), a sweep where one value is
  wanted, an empty or oversized range(), an empty key, ~KEY with a sweep);

and never a mismatch.  A seeded fuzz of random text over the grammar's characters holds
the same.
"""

from __future__ import annotations

import decimal
import functools
import math
from collections import Counter

import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import (ChoiceSweep, Glob, IntervalSweep, OverrideType, RangeSweep,
                                              ValueType)
from hypothesis import given, settings
from hypothesis import strategies as st

from hydrocli.config import overrides as ov

HYDRA = OverridesParser.create()
OPS = {OverrideType.CHANGE: "set", OverrideType.ADD: "add", OverrideType.FORCE_ADD: "force",
       OverrideType.DEL: "delete"}

CORPUS = [
    # basic override, keys
    "key=value", "a.b.c=1", "a_b=1", "a-b=1", "a.0.b=1", "$a=1", "a.$b=1", "hydra.run.dir=x", "key=",
    "plant.params.k=20000", "controller.gains.k3=250", "x=1", "_x=1", "x1.y_2=3",
    # append +, force-add ++, delete ~
    "+key=value", "+a.b=1", "++key=value", "++a.b=[1,2]", "+key=", "~key", "~a.b", "~key=value", "~key=",
    "~key=1", "+~a=1", "~+a=1", "+++a=1", "+a", "++a", "~", "+=1",
    # primitives: int
    "a=0", "a=10", "a=-20", "a=+5", "a=-0", "a=1_000_000", "a=1__0", "a=10_", "a=010", "a=00", "a=0x10",
    "a=0o17", "a=0b11", "a=123456789012345678901234567890",
    # float
    "a=3.14", "a=-20.0", "a=1e-1", "a=-10e3", "a=1e3", "a=2e4", "a=1E3", "a=1e+20", "a=1e-07", "a=.5",
    "a=5.", "a=1_0.5", "a=1.0_1", "a=1.0.0", "a=1e", "a=e3", "a=1.5e-3.2",
    "a=inf", "a=-inf", "a=+inf", "a=INF", "a=Inf", "a=nan", "a=-nan", "a=NaN", "a=.inf", "a=.nan", "a=infinity",
    # bool, null, YAML 1.1 words
    "a=true", "a=false", "a=True", "a=TrUe", "a=FALSE", "a=null", "a=NULL", "a=NuLL", "a=~", "a=None",
    "a=yes", "a=no", "a=on", "a=off", "a=y", "a=Null",
    # the YAML-1.1 traps
    "duration=1:30", "seed=010", "seed=0x10", "a=1:30:00", "a=12:30", "a=2001-12-14", "a=1e-16", "{a:10}",
    "description=[1,2,3]'", "a=range (1,3)", "a=choice (1, 2)", "a=!!str 5", "a=&x 1", "a=*x", "a=|x",
    "a=>x", "a=#x", "a=%x", "a=@x", "a=?x", "a=- 1", "a=[1, 2", "a={a: 1",
    # unquoted strings, whitespace rules
    "a=foo-bar_10", "a=hello world", "a= b c ", "a=1 2", "a=a  b", "a=\tx\t", "a=/path/to/x", "a=a.b.c",
    "a=x:y", "a=a+b", "a=a*b", "a=a|b", "a=a$b", "a=$", "a=-", "a=\\", "a=%d", "a=x?", "a= 1 ", "a=1 ",
    " a=1", "a =1", "a= ", "a=a=b", "a==b", "a=b c=d", "a=x;y", "a=x&y", "a=x#y", "a=x!y", "a=x^y", "a=é",
    "a=x`y", "a=x<y", "a=x>y",
    # escapes in unquoted strings
    "a=x\\,y", "a=\\,", "a=x\\ y", "a=\\ x\\ ", "a=\\(x\\)", "a=\\[x\\]", "a=\\{x\\}", "a=x\\:y", "a=x\\=y",
    "a=\\\\", "a=x\\\\y", "a=\\t", "a=\\\tx", "a=\\n", "a=x\\", "a=\\${x}",
    # quoted strings with escapes
    "a='hello world'", 'a="hello world"', "a='a,b'", "a=''", 'a=""', "a='It\\'s'", 'a="a\\"b"',
    "a='\\\\'", "a='x\\\\'", "a='x\\\\\\''", "a='\\\\\\''", "a='a\\\\b'", "a='5'", "a='true'", "a='null'",
    "a='[1,2]'", "a='x'y", "a=x'y'", "a='x", "a='x''y'", "a=\"it's\"", "a='say \"hi\"'", "a='a=b'",
    "a=' lead'", "a='${x}'", "a='\\${x}'", "a='range(1,3)'", "a=' '",
    # lists, dicts, nesting
    "a=[]", "a=[1,2,3]", "a=[1, 2, 3]", "a=[ 1 , 2 ]", "a=[a, b , c ]", "a=[1,[2,{b: c}]]", "a=[[]]",
    "a=['a,b', c]", "a=[1,]", "a=[,1]", "a=[1 2]", "a=[x y, z]", "a=[null, true, 1.5, inf]",
    "a={}", "a={a:10}", "a={a: 10, b: 20}", "a={a:1,b:{c:[1,2]}}", "a={a: b:c}", "a={1:2}",
    "a={1:2, null: 3, true: x}", "a={1.5: x}", "a={a-b:1}", "a={a b: 1}", "a={\"a\":1}", "a={'a':1}",
    "a={a}", "a={a:}", "a={:1}", "a={a:1,a:2}", "a={a:1,}", "a={a:[1,{b:2}]}",
    # sweeps: a,b,c
    "a=1,2", "a=1,2,3", "a= 1 , 2 ", "a=x y,z", "a=[1,2],[3]", "a={a:1},{b:2}", "a='a,b',c", "a=1,", "a=,1",
    "a=1,,2", "a=nan,inf", "a=true,null,1,1.5,x", "+a=1,2", "++a=1,2", "~a=1,2", "a=${x},1",
    # choice(), range(), interval(), glob()
    "a=choice(1,2)", "a=choice(a,b,c)", "a=choice()", "a=choice(1)", "a=choice([1,2],[3])",
    "a=choice(list=[1,2])", "a=choice(a=1)", "a=choice(1,'x,y')",
    "a=range(3)", "a=range(1,3)", "a=range(1,10,2)", "a=range(5,1)", "a=range(5,1,-1)", "a=range(1,2,0)",
    "a=range(0,1,0.25)", "a=range(0,0.3,0.1)", "a=range(0,1,0.1)", "a=range(1.0,2)", "a=range(x,2)",
    "a=range(start=1,stop=3)", "a=range(1,3,step=1)", "a=range(0,1000000)", "a=range(1,2,3,4)",
    "a=range()", "a=range(-3,3,2)",
    "a=interval(0,1)", "a=interval(0.1,1.5)", "a=interval(1)", "a=glob(*)", "a=glob([a*,b*])",
    "a=glob(*,exclude=x)", "a=glob(*,exclude=[x,y])",
    # cast functions
    "a=int(1.5)", "a=int('5')", 'a=int("5")', "a=int(x)", "a=int(1,2)", "a=int([1.5,2.5])",
    "a=int({a:1.5})", "a=int(choice(1.5,2.5))", "a=int(range(1,3))", "a=float(1)", "a=float('1e3')",
    "a=float(1,2)", "a=str(1)", "a=str(1,2)", "a=str(true)", "a=str(null)", "a=str([1,2])", "a=str(1.0)",
    "a=bool(1)", "a=bool(0)", "a=bool('true')", "a=bool('yes')", "a=bool(x)", "a=bool(1.5)", "a=int(null)",
    "a=float(inf)", "a=str(range(1,3))", "a=float(interval(0,1))",
    # sort(), shuffle(), tag()
    "a=sort(3,1,2)", "a=sort([3,1,2])", "a=sort(3,1,2,reverse=true)", "a=sort(choice(3,1))",
    "a=sort(range(5,0,-1))", "a=sort(x,1)", "a=sort(reverse=true)", "a=sort([b,a])", "a=shuffle(1,2)",
    "a=shuffle([1,2])", "a=shuffle(choice(1,2))", "a=tag(t,choice(1,2))", "a=tag(t1,t2,range(1,3))",
    # unknown and malformed functions
    "a=foo(1)", "a=choice(1,2", "a=choice 1,2", "a=int()", "a=f()", "a=range(1,3)x",
    "a=x(", "a=()", "a=(1,2)", "a=choice(1)(2)",
    # interpolation
    "a=${x}", "a=${a.b}", "a=${a.b}foo", "a=x${a}", "a=${oc.env:USER}", "a=${oc.env:USER,me}", "a=[${x}]",
    "a={b:${x}}", "a=${x", "a=$x", "a=$ {x}", "a=${}",
    # packages and config groups
    "a@p=1", "a@p.q=1", "a@=1", "a/b=1", "a/b@c=x", "group/sub@pkg=opt", "a@p@q=1", "~a@p", "+a@p=1",
    "@p=1", "=5", "a..b=1", ".a=1", "a.=1", "a.b..c=1",
    # the kinds of case Hydra's own parser tests exercise: element specials, quoting, keys, functions
    "key=c:\\foo\\a-b.txt", "key=a b c\t-\t1 2 3", "key=123abc", "key=10abc", "key=xyz_${a.b.c}",
    "key=${env:USER,root}", "key=10_0", "key=3.1_4", "key=10e0", "key=-10e1", "key=0.0", "key=-3.14",
    "key=/:-\\+.$*", "key=.", "key='foo \\'bar'", 'key="foo \\"bar"', "key='\t []{},=+~'",
    'key="\t []{},=+~"', "key=\"[1,'2',3]\"", "key='שלום'", "key=value-123", "key=value-1.0",
    "key=value-true", "key='foo , bar'", "key=[]aa", "key=[1,2,3]'", "choice=reverse", "range=1", "key=str([1,2])",
    "list.0.bar=1", "0.foo=1", "abc10=1", "key@pkg1:pkg2=value", "key@:pkg2=value", "foo@=1", "foo@abc:=1",
    "key={a:10,b:20}}", "key={a:[true,10]}", "key=['a b']", "key=['[a,b]']", "key=[[[a]]]", "key=[1 ]",
    "key=${a}, ${b}, ${c}", "key=a , b", "key=a,10,3.14", "key=choice( 10 , 20 )", "key=choice(str(10))",
    "key=range(start=1,stop=10,step=2)", "key=range(1.0, 3.14)", "key=range(1.0, 3.14, 0.1)",
    "key=interval(start=2.72,end=3.14)", "key=tag(a,b,interval(0,1))", "key=tag(choice(a,b))",
    "key=tag(tag1,tag2,sweep=range(1,2))", "key=sort(1)", "key=sort({a:10})", "key=sort(list=[])",
    "key=sort(list=[1,2,3], reverse=True)", "key=sort(sweep=choice(1,2,3))", "key=sort(choice(1,2,3), reverse=True)",
    "key=sort(range(1, 10))", "key=sort(range(9,0,-1))", "key=sort(range(1,10),reverse=True)",
    "key=sort(sort(range(1, 10),reverse=true))", "key=sort(range(0,2,0.5))", "key=sort(range(1.5,-0.5,-0.5))",
    "key=sort(range(0,2,0.5),reverse=true)", "key=sort(3,2,str(1))", "key=float(sort(3,2,1))",
    "key=sort(float(3,2,1))", "key=float(float(10))", "key=shuffle(list=[1,2,3])", "key=shuffle(range(1,10))",
    "key=shuffle(float(range(10,1))))", "key=glob(include=*)", "key=glob(include=[*])",
    "key=glob(include=[a*, b*], exclude=c*)", "key= \tvalue \t", "key=value \t 123", "key='  foo,bar\t'",
    "key='foo , \t\t bar'", "key=1 ,  2,\t\t3", "key=choice\t(  1\t\t )", "key=choice(\t\t1,   2, \t 3 )",
    "key=[1  ,\t2\t],[\t3\t   ,4  ]", "key=str(\t  [  1,\t2  ]\t   )", "key=[", "key= ",
] + [f"key={cast}({v})" for cast in ("int", "float", "bool", "str") for v in (
    "10", "0", "10.0", "0.0", "inf", "nan", "1e6", "''", "'10'", "'10.0'", "'true'", "'false'", "'[1,2,3]'",
    "'{a:10}'", "true", "false", "[]", "[0,1,2]", "[1,[2]]", "[a,1]", "{}", "{a:10}", "{a:[0,1,2]}",
    "{a:10,b:xyz}", "choice(0,1)", "2,1,0", "a,'b',1,1.0,true,[a,b],{a:10}", "choice(a,b)", "choice(1,a)",
    "interval(1.0, 2.0)", "range(1,10)", "range(1.0,10.0)")]


def _same(a, b) -> bool:
    """Equal and of the same type, all the way down (nan equals nan)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return (len(a) == len(b) and all(_same(k, l) for k, l in zip(a, b))
                and all(_same(a[k], b[k]) for k in a))
    return a == b


@functools.lru_cache(maxsize=None)  # (the same corpus texts are read by three tests)
def _hydra(text):
    try:
        return HYDRA.parse_override(text)
    except Exception:  # HydraException, or an error of one of its functions
        return None


def _has_interpolation(v) -> bool:
    if isinstance(v, str):
        return "${" in v
    if isinstance(v, (list, tuple)):
        return any(_has_interpolation(x) for x in v)
    if isinstance(v, dict):
        return any(_has_interpolation(k) or _has_interpolation(x) for k, x in v.items())
    return False


def _reason_holds(msg: str, h, text: str, sweep: bool) -> bool:
    """Does our refusal name a feature that Hydra's parse of ``text`` really has?"""
    v = h.value()
    items = [h._convert_value(x) for x in v.list] if isinstance(v, ChoiceSweep) else v
    n = (lambda: len(v.range()) if isinstance(v.range(), range) else len(list(v.range())))
    reasons = {
        "interpolation ${...} is not supported": lambda: _has_interpolation(items),
        "a package (key@": lambda: h.package is not None,
        "a config group path": lambda: "/" in h.key_or_group,
        "shuffle() is not supported": lambda: "shuffle" in text,
        "tag() is not supported": lambda: "tag(" in text,
        "glob() selects Hydra config groups": lambda: isinstance(v, Glob),
        "interval() is for optimisers": lambda: isinstance(v, IntervalSweep),
        "is for hydroservo sweep": lambda: not sweep and h.is_sweep_override(),
        "takes no sweep": lambda: sweep and h.is_delete() and h.is_sweep_override(),
        "empty key": lambda: h.key_or_group == "",
        "range() step must be non-zero": lambda: isinstance(v, RangeSweep) and v.step == 0,
        "range() is empty": lambda: isinstance(v, RangeSweep) and n() == 0,
        "values (at most": lambda: isinstance(v, RangeSweep) and n() > ov.MAX_SWEEP,
    }
    return any(words in msg and holds() for words, holds in reasons.items())


def classify(text: str, sweep: bool) -> str:
    h = _hydra(text)
    try:
        o = ov.parse(text, sweep=sweep)
    except ov.OverrideError as exc:
        msg = str(exc)
        if "\n" in msg:
            return f"mismatch: a refusal of more than one line: {msg!r}"
        if h is None:
            return "refused: Hydra rejects it" if "not Hydra's override grammar" in msg else \
                f"mismatch: Hydra rejects it, we say {msg!r}"
        if _reason_holds(msg, h, text, sweep):
            return "refused: unsupported, named"
        return f"mismatch: Hydra accepts it ({h.value()!r}), we refuse it: {msg!r}"
    if h is None:
        return f"mismatch: Hydra rejects it, we take {o!r}"
    if o.key != h.key_or_group or o.op != OPS[h.type]:
        return f"mismatch: key/op {o.key!r} {o.op} vs {h.key_or_group!r} {OPS[h.type]}"
    if h.value_type is None:
        return "identical" if o.value is ov._MISSING and o.values is None else f"mismatch: {o!r} vs no value"
    if h.value_type == ValueType.ELEMENT:
        return "identical" if o.values is None and _same(o.value, h.value()) else \
            f"mismatch: value {o.value!r} ({type(o.value).__name__}) vs {h.value()!r} ({type(h.value()).__name__})"
    want = [h._convert_value(x) for x in h.sweep_iterator()]
    if o.values is not None and _same(list(o.values), want):
        return "identical"
    v = h.value()
    if isinstance(v, RangeSweep) and o.values is not None and _same(list(o.values), _decimal_range(v)):
        return "identical to Hydra's current range arithmetic"
    return f"mismatch: sweep {o.values!r} vs {want!r}"


def _decimal_range(r) -> list:
    """A range's values as Hydra's current parser makes them (its ``FloatRange``): value i is
    start + i step, each bound the decimal number it is written as; hydra-core 1.3 adds the
    binary doubles (``range(0,1,0.1)``: 0.7000000000000001 where the current parser has 0.7)."""
    if all(isinstance(x, int) for x in (r.start, r.stop, r.step)):
        return list(range(r.start, r.stop, r.step))
    start, stop, step = (decimal.Decimal(str(x)) for x in (r.start, r.stop, r.step))
    out: list = []
    while (start + step * len(out) < stop) if step > 0 else (start + step * len(out) > stop):
        out.append(float(start + step * len(out)))
    return out


def tally(texts) -> dict[str, Counter]:
    out = {}
    for mode, sweep in (("run", False), ("sweep", True)):
        c = Counter()
        for t in texts:
            c[classify(t, sweep)] += 1
        out[mode] = c
    return out


def test_the_corpus_covers_the_grammar():
    assert len(CORPUS) >= 500 and len(set(CORPUS)) == len(CORPUS)
    kinds = Counter()
    for t in CORPUS:
        h = _hydra(t)
        kinds["rejected" if h is None else (h.value_type.name if h.value_type else "DEL")] += 1
    # every kind of value Hydra makes, and text it rejects
    assert set(kinds) == {"rejected", "DEL", *(v.name for v in ValueType)}, kinds


@pytest.mark.parametrize("mode", ["run", "sweep"])
def test_every_case_is_identical_or_refused_with_a_reason(mode):
    sweep = mode == "sweep"
    results = {t: classify(t, sweep) for t in CORPUS}
    bad = {t: r for t, r in results.items() if r.startswith("mismatch")}
    counts = Counter(r for r in results.values())
    print(f"\n{mode}: {len(CORPUS)} cases: " + ", ".join(f"{n} {k}" for k, n in sorted(counts.items())))
    assert not bad, bad
    assert counts["identical"] > 300 and counts["refused: Hydra rejects it"] > 80


def test_what_the_brief_names():
    """The traps that the YAML-based parser got wrong, now as Hydra reads them."""
    assert ov.parse("duration=1:30").value == "1:30"   # a string (the schema refuses it), not 90 s
    assert ov.parse("seed=010").value == "010"         # not 8 (octal)
    assert ov.parse("seed=0x10").value == "0x10"       # not 16
    assert ov.parse("a={a:10}").value == {"a": 10}     # not a key 'a:10'
    assert ov.parse("a=1e3").value == 1000.0 and type(ov.parse("a=1e3").value) is float
    assert ov.parse("a=range (1,3)", sweep=True).values == (1, 2)
    for bad in ("description=[1,2,3]'", "{a:10}", "a=b=c"):
        with pytest.raises(ov.OverrideError, match="not Hydra's override grammar"):
            ov.parse(bad)


ALPHABET = "ab1.0e_-+~=,:()[]{}'\"\\ $@/"


@pytest.mark.slow  # a fuzz: 600 texts through both parsers
@settings(max_examples=600, deadline=None, derandomize=True, database=None)
@given(st.text(alphabet=ALPHABET, max_size=14), st.sampled_from(["", "a=", "+a.b=", "~a=", "a=choice(", "a=["]))
def test_fuzz_never_mismatches(tail, head):
    text = head + tail
    for sweep in (False, True):
        r = classify(text, sweep)
        assert not r.startswith("mismatch"), (text, sweep, r)


@pytest.mark.parametrize("command, override, words", [
    ("run", "duration=choice(1,2)", "a sweep (choice()) is for hydroservo sweep"),
    ("run", "seed=${oc.env:SEED}", "interpolation ${...} is not supported"),
    ("validate", "plant@pkg.model=reduced", "a package (key@pkg.model) is not supported"),
    ("validate", "seed=shuffle([1,2])", "shuffle() is not supported"),
    ("validate", "reference.amplitude=1:30", "reference.amplitude: expected a number, got '1:30'"),
    ("sweep", "duration=glob(*)", "glob() selects Hydra config groups"),
    ("sweep", "seed=interval(0,1)", "interval() is for optimisers"),
    ("sweep", "~seed=1,2", "it takes no sweep"),
])
def test_commands_refuse_in_one_line(runs_dir, command, override, words):
    from typer.testing import CliRunner

    from conftest import OPEN_LOOP_SINE
    from hydrocli.cli import app

    extra = ["--runs-dir", str(runs_dir)] if command in ("run", "sweep") else []
    res = CliRunner().invoke(app, [command, str(OPEN_LOOP_SINE), override, *extra])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and words in res.stderr, res.output
    assert not runs_dir.exists()
