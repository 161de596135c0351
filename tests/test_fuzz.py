"""Fuzz: random malformed configs, overrides, CSV tables and corrupted run files thrown at
validate, run, list, show and plot.  Every answer is either success or exactly one
``error:`` line with exit code 2, never a traceback, and a refused run leaves no run folder.

Deterministic (derandomized) so the suite is reproducible; about 20 s on 2 cores.
"""

from __future__ import annotations

import shutil
import string

import h5py
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from conftest import OPEN_LOOP_SINE
from hydrocli import storage
from hydrocli.storage import readers
from hydrocli.cli import app

pytestmark = pytest.mark.slow  # fuzzing: thousands of generated inputs

FUZZ = settings(max_examples=30, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

BASE = {"name": "fuzz", "duration": 0.05, "metrics": {"settle_time": 0}}
KEYS = ["name", "duration", "rate", "substeps", "seed", "command_limit", "backend", "plant", "plant.model",
        "plant.params", "plant.params.k", "plant.params.m", "plant.params.b", "plant.valve", "plant.initial",
        "plant.initial.position", "sensors", "sensors.enabled", "sensors.position.gain", "sensors.position.bits",
        "reference", "reference.kind", "reference.quantity", "reference.amplitude", "reference.frequency",
        "reference.file", "reference.hold", "controller", "controller.type", "controller.gains",
        "controller.gains.Kp", "controller.gains.k3", "controller.model", "controller.model.alpha",
        "controller.velocity.cutoff", "controller.pressure_filter.enabled", "controller.adaptation.gamma0",
        "metrics.settle_time", "nonsense", "plant.nonsense"]

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(10 ** 30), max_value=10 ** 30),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=30),
    st.sampled_from(["detailed", "reduced", "sine", "table", "position_p", "backstepping", "exact", "1e308",
                     "-0", ".nan", "equilibrium", "adaptive_backstepping", "pressure", "force"]))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                        st.dictionaries(st.text(max_size=8), inner, max_size=3)),
                      max_leaves=8)


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=True)


def check(res, allowed=(0, 2)) -> None:
    """Success, or exactly one error line with exit 2; never a traceback."""
    assert res.exit_code in allowed, (res.exit_code, res.output, repr(res.exception))
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output
    if res.exit_code == 2:
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
        assert len(lines[0]) <= 600, len(lines[0])


def _set(doc: dict, path: str, value) -> None:
    node = doc
    parts = path.split(".")
    for p in parts[:-1]:
        if not isinstance(node.get(p), dict):
            node[p] = {}
        node = node[p]
    node[parts[-1]] = value


def _validate_then_run(cfg_path, runs, overrides=()):
    res = invoke("validate", cfg_path, *overrides)
    check(res)
    if res.exit_code == 2:
        # what validate refuses, run refuses the same way, and writes nothing
        res = invoke("run", cfg_path, *overrides, "--runs-dir", runs)
        check(res, allowed=(2,))
        assert not runs.exists()


@FUZZ
@given(edits=st.lists(st.tuples(st.sampled_from(KEYS), values), min_size=1, max_size=4))
def test_fuzz_config_mappings(tmp_path_factory, edits):
    d = tmp_path_factory.mktemp("fz")
    doc = yaml.safe_load(yaml.safe_dump(BASE))
    for key, value in edits:
        _set(doc, key, value)
    p = d / "c.yaml"
    try:
        p.write_text(yaml.safe_dump(doc, allow_unicode=True))
    except (yaml.YAMLError, UnicodeEncodeError):
        return
    _validate_then_run(p, d / "runs")


YAML_BITS = ["name: x\n", "duration: 0.05\n", "plant:\n", "  params:\n", "    k: ", "&a ", "*a ", "<<: ", "? ",
             "[", "]", "{", "}", ", ", ": ", "- ", "!!str ", "!!binary ", "!!python/tuple ", "'", '"', "#", "\t",
             "\n", "  ", "1e999", "99999999999999999999999999999999999999", ".inf", "~", "yes", "controller:\n",
             "  type: ", "backstepping\n", "  model: ", "exact\n", "%YAML 1.1\n", "---\n", "...\n", "\ufeff", "\x00"]


@FUZZ
@given(parts=st.lists(st.sampled_from(YAML_BITS), min_size=1, max_size=25))
def test_fuzz_yaml_text(tmp_path_factory, parts):
    d = tmp_path_factory.mktemp("fy")
    p = d / "c.yaml"
    p.write_text("".join(parts), encoding="utf-8", errors="surrogatepass")
    _validate_then_run(p, d / "runs")


override_text = st.one_of(
    st.builds(lambda pre, k, v: f"{pre}{k}={v}", st.sampled_from(["", "+", "++", "~", "+++", "~~"]),
              st.sampled_from(KEYS + ["", ".", "a..b", "plant.params.", "x y"]),
              st.one_of(st.text(alphabet=string.printable, max_size=20),
                        st.sampled_from(["[", "{a: [", "&a [*a]", "1e400", "-1", "0", "true", "null", "[1, 2]"]))),
    st.text(alphabet="+~=.:[]{}&*!'\" abck0129\n", max_size=20))


@FUZZ
@given(overrides=st.lists(override_text, min_size=1, max_size=3))
def test_fuzz_overrides(tmp_path_factory, overrides):
    d = tmp_path_factory.mktemp("fo")
    overrides = [o for o in overrides if not o.startswith("-")]  # an option, not an override
    if not overrides:
        return
    _validate_then_run(OPEN_LOOP_SINE, d / "runs", ["duration=0.05", "metrics.settle_time=0", *overrides])


csv_rows = st.lists(st.one_of(
    st.builds(lambda a, b: f"{a},{b}", st.floats(allow_nan=True, allow_infinity=True, width=32),
              st.floats(allow_nan=True, allow_infinity=True, width=32)),
    st.sampled_from(["time,value", "t,v,w", "", "#c", "0,0,0", "1", ",", '"0","1"', "\ufeff0,0", "0;1",
                     "0,1e999", "1e-300,0"]),
    st.text(alphabet="0123456789.,-e\"\r", max_size=12)), max_size=8)


@FUZZ
@given(rows=csv_rows, hold=st.booleans())
def test_fuzz_csv_tables(tmp_path_factory, rows, hold):
    d = tmp_path_factory.mktemp("fc")
    (d / "r.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    (d / "c.yaml").write_text(f"name: t\nduration: 0.05\nreference: {{kind: table, file: r.csv, hold: {str(hold).lower()}}}\n")
    _validate_then_run(d / "c.yaml", d / "runs")


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    """A sound run to damage; reads get a 2 s deadline (a damaged heap can hang HDF5)."""
    mp = pytest.MonkeyPatch()
    mp.setattr(readers, "deadline", lambda path: 2.0)
    root = tmp_path_factory.mktemp("fuzz_good")
    res = invoke("run", OPEN_LOOP_SINE, "duration=0.05", "metrics.settle_time=0", "--runs-dir", root)
    assert res.exit_code == 0, res.output
    yield next(d for d in root.iterdir() if d.is_dir())
    mp.undo()


@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(how=st.sampled_from(["flip", "truncate", "zero", "attr", "drop"]), where=st.floats(0, 1),
       n=st.integers(1, 64))
def test_fuzz_corrupted_run_files(tmp_path_factory, good_run, how, where, n):
    root = tmp_path_factory.mktemp("fr")
    d = root / good_run.name
    shutil.copytree(good_run, d)
    f = d / "run.h5"
    data = bytearray(f.read_bytes())
    at = int(where * (len(data) - 1))
    if how == "flip":
        for i in range(n):
            data[(at + 997 * i) % len(data)] ^= 1 << (i % 8)
        f.write_bytes(bytes(data))
    elif how == "truncate":
        f.write_bytes(bytes(data[:at]))
    elif how == "zero":
        data[at:at + 64 * n] = bytes(len(data[at:at + 64 * n]))
        f.write_bytes(bytes(data))
    else:
        with h5py.File(f, "r+") as h:
            if how == "attr":
                h.attrs[["status", "config", "signals_sha256", "ticks", "rate_Hz"][n % 5]] = \
                    [np.arange(3.0), 7, "", b"\xff\xfe", "complete"][(n // 5) % 5]
            else:
                del h[["signals/t", "signals", "metrics", "plant_params", "signals/position"][n % 5]]
    res = invoke("list", "--runs-dir", root)
    check(res, allowed=(0,))
    assert good_run.name in res.stdout  # listed, never hidden
    res = invoke("list", "--runs-dir", root, "--json")
    check(res, allowed=(0,))
    check(invoke("show", d.name, "--runs-dir", root))
    check(invoke("show", d.name, "--runs-dir", root, "--json", "--params"))
    if storage.check_readable(d).status in ("unreadable", "damaged"):
        # plot refuses a damaged run with one line (plotting a sound run is slow, and tested in
        # test_plots)
        check(invoke("plot", d.name, "--runs-dir", root, "--out", root / "plots"), allowed=(2,))
