"""Sweeps: grammar, keys, sweep files, resume and refusal, tables, CLI, maps (hydrocli.sweep)."""

from __future__ import annotations

import json
import re

import h5py
import numpy as np
from pathlib import Path

import pytest

from conftest import CONFIGS, OPEN_LOOP_SINE, REDUCED_OPEN_LOOP, ROOT

from hydrocli.config import ConfigError
from hydrocli.sweep import grammar, keys, spec as sspec
from hydrocli.sweep.keys import canonical, config_key

CH4 = CONFIGS / "rig_ch4_pressure_tracking.yaml"


@pytest.fixture
def cli():
    from typer.testing import CliRunner

    from hydrocli.cli import app

    runner = CliRunner()
    return lambda *args: runner.invoke(app, [str(a) for a in args], catch_exceptions=False)
SWEEPS = sorted((ROOT / "sweeps").glob("*.yaml"))


# ---------------------------------------------------------------- grammar


def test_grammar_forms():
    assert grammar.parse("k3=100,200,500").values == (100, 200, 500)
    assert grammar.parse("a.b=range(250,2500,250)").values == tuple(range(250, 2500, 250))
    assert grammar.parse("a=range(3)").values == (0, 1, 2)
    assert grammar.parse("a=range(0,1,0.25)").values == (0.0, 0.25, 0.5, 0.75)
    assert grammar.parse("a=range(0,0.3,0.1)").values == (0.0, 0.1, 0.2)  # Hydra's decimal arithmetic
    assert grammar.parse("a=range (1,3)").values == (1, 2)  # a space before ( is Hydra's grammar too
    assert grammar.parse("x=choice(lpd,true)").values == ("lpd", True)
    assert grammar.parse("z=1e3,2.5e-7").values == (1000.0, 2.5e-7)  # YAML 1.1 would read 1e3 as text
    assert grammar.parse("s=sort(3,1,2)").values == (1, 2, 3)
    assert grammar.parse("s=sort(3,1,2,reverse=true)").values == (3, 2, 1)
    assert grammar.parse("s=int(1.5),float(2)").values == (1, 2.0)
    o = grammar.parse("+duration=5")
    assert o.key == "duration" and not o.is_axis and o.value == 5 and o.op == "add"
    o = grammar.parse("++reference.amplitude=0.5,1")
    assert o.op == "force" and o.values == (0.5, 1)
    o = grammar.parse("~controller.pressure_filter")
    assert o.op == "delete" and o.fixed_text("controller.pressure_filter") == "~controller.pressure_filter"
    assert grammar.parse("s='a,b'").value == "a,b" and grammar.parse("s=a\\,b").value == "a,b"
    assert grammar.parse("seed=010").value == "010" and grammar.parse("duration=1:30").value == "1:30"


@pytest.mark.parametrize("text, words", [
    ("k3", "expected KEY=VALUE"), ("a=glob(*)", "config groups"), ("a=interval(0,1)", "optimisers"),
    ("a=range(5,1)", "empty"), ("a=range(0,1,0)", "non-zero"), ("a=foo(1)", "Unknown function 'foo'"),
    ("a=1,,2", "not Hydra's override grammar"), ("a=range(x,2)", "mismatch type argument start"),
    ("a=shuffle(1,2)", "shuffle() is not supported"), ("a=tag(t,choice(1,2))", "tag() is not supported"),
    ("~a=1,2", "takes no sweep"), ("a=${b},2", "interpolation"), ("a@pkg=1,2", "package"),
    ("a=range(0,1000000)", "at most 100000")])
def test_grammar_errors(text, words):
    with pytest.raises(ConfigError, match=re.escape(words)):
        grammar.parse(text)


def test_shorthand_keys():
    s = sspec.from_cli(CH4, ["k3=250,500", "k4=1000", "duration=1"])
    assert s.axes[0].keys == ("controller.gains.k3",)
    assert "controller.gains.k4=1000" in s.fixed
    with pytest.raises(ConfigError, match="ambiguous; it names"):
        sspec.from_cli(CH4, ["cutoff=10,20"])  # velocity.cutoff and pressure_filter.cutoff
    with pytest.raises(ConfigError, match="no such setting"):
        sspec.from_cli(CH4, ["k9=1,2"])
    with pytest.raises(ConfigError, match="no axis to sweep"):
        sspec.from_cli(CH4, ["k3=250"])


def test_point_text_round_trips():
    """A point's override reads back (Hydra's parser) as the same value of the same type."""
    for v in (1e-7, 6.4e-7, 1e20, 0.1, 3.0, 5, -3, "lpd", "true", "010", "1:30", "a,b", "it's", "", " x",
              True, False, None, float("inf"), [1, "x y"], {"a": [1, 2.5]}):
        o = grammar.parse(grammar.point_text("set", "k", v))
        assert o.value == v and type(o.value) is type(v) and not o.is_axis
    assert grammar.point_text("force", "a.b", 2) == "++a.b=2"


def test_sweep_keeps_the_operation_of_each_override():
    """~KEY deletes, ++KEY sets or adds, +KEY adds, in every point (not rewritten as KEY=)."""
    s = sspec.from_cli(CH4, ["~controller.pressure_filter", "++k4=1000", "+plant.initial.position=0",
                             "++reference.amplitude=1e5,2e5", "duration=0.2"])
    assert s.fixed == ("~controller.pressure_filter", "++controller.gains.k4=1000", "+plant.initial.position=0",
                       "duration=0.2")
    pts = s.build()
    assert pts[1].overrides[-1] == "++reference.amplitude=200000.0"
    assert pts[0].cfg.controller.pressure_filter.enabled is False  # back to its default (off)
    assert pts[0].cfg.controller.gains.k4 == 1000 and pts[1].cfg.reference.amplitude == 2e5


def test_dry_run_lists_the_points_without_running(cli, runs_dir):
    r = cli("sweep", REDUCED_OPEN_LOOP, "duration=0.3", "metrics.settle_time=0", "reference.amplitude=range(1,4)",
            "--dry-run", "--runs-dir", runs_dir)
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines[0] == "sweep reduced_open_loop: 3 points (dry run, nothing run); 0 already stored"
    assert lines[1] == "  every point: duration=0.3 metrics.settle_time=0"
    assert [ln.split()[-2:] for ln in lines[2:]] == [[f"reference.amplitude={v}", "[missing]"] for v in (1, 2, 3)]
    assert not runs_dir.exists()
    r = cli("sweep", "rig_ch4_pressure_tracking", "controller.velocity.median=true,false", "--dry-run",
            "--runs-dir", runs_dir)  # (a value as the grammar spells it, not Python's True)
    assert [ln.split()[-2] for ln in r.stdout.splitlines()[1:]] == ["controller.velocity.median=true",
                                                                     "controller.velocity.median=false"], r.stdout


def test_a_dry_run_says_when_the_command_itself_would_be_refused(cli, runs_dir):
    """On a stored sweep whose definition the command changes, the dry run lists the points and
    says, exit 2, what running it would say; with --extend (which the real run takes) it does not."""
    base = (REDUCED_OPEN_LOOP, "duration=0.3", "metrics.settle_time=0", "--runs-dir", runs_dir)
    assert cli("sweep", *base, "reference.amplitude=1,2").exit_code == 0
    before = sorted(p.name for p in (runs_dir / "sweeps" / "reduced_open_loop").iterdir())
    r = cli("sweep", *base, "reference.amplitude=1,2,3", "--dry-run")
    assert r.exit_code == 2 and "3 points (dry run, nothing run); 2 already stored" in r.stdout, r.output
    assert "error: sweep reduced_open_loop: the definition changed since it was started (1 new point); " \
           "rerun with --extend" in r.stderr and "(without --dry-run this command is refused)" in r.stderr, r.stderr
    assert cli("sweep", *base, "reference.amplitude=1,2,3").exit_code == 2  # (as it said)
    assert cli("sweep", *base, "reference.amplitude=1,2,3", "--dry-run", "--extend").exit_code == 0
    assert cli("sweep", *base, "reference.amplitude=2,1", "--dry-run").exit_code == 0  # (stored points: runs)
    assert sorted(p.name for p in (runs_dir / "sweeps" / "reduced_open_loop").iterdir()) == before


def test_a_sweep_whose_points_all_give_the_same_signals_says_so(cli, runs_dir):
    """Seeds of a simulation without sensors draw no noise: every point is the same run, and the
    command says why (one checksum in the --json too); a seed sweep with sensors, or one that
    changes the plant, says nothing; a setting that changes only the metrics changes no signal."""
    base = ("duration=0.2", "metrics.settle_time=0", "--runs-dir", runs_dir)
    r = cli("sweep", REDUCED_OPEN_LOOP, "seed=1,2,3", *base)
    assert r.exit_code == 0 and r.stderr.strip() == (
        "note: all 3 points gave the same signals, bit for bit: what this sweep varies changes no signal here; "
        "seed draws only the sensors' noise (and a virtual rig's): with the sensors off, or without noise, every "
        "seed is the same run"), r.stderr
    r = cli("sweep", CH4, "seed=1,2", *base, "--name", "noisy", "--json")  # (its sensors' noise)
    assert r.exit_code == 0 and json.loads(r.stdout)["distinct_signals"] == 2 and r.stderr == "", r.output
    r = cli("sweep", REDUCED_OPEN_LOOP, "plant.params.m=20,30", *base, "--name", "m")
    assert r.exit_code == 0 and r.stderr == "", r.stderr
    r = cli("sweep", REDUCED_OPEN_LOOP, "reference.amplitude=1", "metrics.settle_time=0,0.1", "duration=0.2",
            "--runs-dir", runs_dir, "--name", "st")
    assert r.exit_code == 0 and "what this sweep varies changes no signal here" in r.stderr \
        and "seed" not in r.stderr, r.stderr


# ---------------------------------------------------------------- keys


def test_key_canonical_numbers_and_model_version(monkeypatch):
    from conftest import load

    a = load(CH4, "controller.gains.k3=500")
    b = load(CH4, "controller.gains.k3=500.0")
    c = load(CH4, "controller.gains.k3=500.000001")
    d = load(CH4, "description=other words")
    assert config_key(a) == config_key(b) == config_key(d)
    assert config_key(a) != config_key(c)
    assert canonical({"b": 1.0, "a": [2, -0.0, 0.5]}) == {"a": [2, 0, 0.5], "b": 1}
    from hydrocli.sweep import keys

    before = config_key(a)
    monkeypatch.setattr(keys, "model_version", lambda: "0.1.0+000000000000")
    assert config_key(a) != before  # the model version is in the key


def test_duplicate_points_are_merged():
    s = sspec.from_cli(OPEN_LOOP_SINE, ["duration=0.1", "seed=1,1.0,2"])
    assert len(s.build()) == 2


# ---------------------------------------------------------------- sweep files


def _sweep_file(tmp_path, body: str):
    p = tmp_path / "s.yaml"
    p.write_text(f"config: {REDUCED_OPEN_LOOP}\n" + body)
    return p


def test_sweep_file_grid_zip_points_random(tmp_path):
    p = _sweep_file(tmp_path, """
name: demo
set: [duration=0.2]
grid:
  reference.amplitude: [0.5, 1.0]
zip:
  - {rate: [500, 1000], substeps: [20, 10]}
points:
  - {reference.amplitude: 2.0, rate: 1000, substeps: 10}
random:
  n: 3
  seed: 7
  axes: {reference.frequency: {log_uniform: [0.5, 5]}, seed: {integers: [0, 100]}}
""")
    s = sspec.from_file(p)
    pts = s.build()
    assert s.name == "demo" and len(pts) == 2 * 2 + 1 + 3
    assert [(p.params["reference.amplitude"], p.params["rate"]) for p in pts[:4]] == \
        [(0.5, 500), (0.5, 1000), (1.0, 500), (1.0, 1000)]
    assert pts[1].cfg.substeps == 10 and pts[0].cfg.substeps == 20
    draws = [p.params["reference.frequency"] for p in pts[5:]]
    assert all(0.5 <= f <= 5 for f in draws)
    assert draws == [p.params["reference.frequency"] for p in sspec.from_file(p).build()[5:]]  # seeded


@pytest.mark.parametrize("body, words", [
    ("grid: {rate: [500]}\nzip:\n  - {rate: [1, 2], substeps: [1]}\n", "one length"),
    ("grid: {k9: [1, 2]}\n", "no such setting"),
    ("gird: {rate: [1]}\n", "unknown key"),
    ("grid: {rate: [-5, 10]}\n", "rate: must be > 0"),
    ("name: x\n", "nothing to sweep"),
])
def test_sweep_file_errors(tmp_path, body, words):
    with pytest.raises(ConfigError, match=words):
        sspec.from_file(_sweep_file(tmp_path, body)).build()


@pytest.mark.parametrize("path", SWEEPS, ids=lambda p: p.stem)
def test_shipped_sweeps_validate(path):
    s = sspec.from_file(path)
    pts = s.build()
    assert len(pts) >= 10 and s.plot.get("metric")
    if path.stem == "ch4_k3_k4_map":
        assert [len(a.values) for a in s.axes] == [8, 8]


# ---------------------------------------------------------------- running (local pool)


@pytest.mark.slow
def test_sweep_cli_runs_resumes_refuses_extends(cli, runs_dir):
    args = ("sweep", REDUCED_OPEN_LOOP, "duration=0.3", "metrics.settle_time=0",
            "reference.amplitude=0.5,1.0", "--runs-dir", runs_dir, "-j", "2", "--keep", "all")
    r = cli(*args)
    assert r.exit_code == 0, r.output
    assert "2 points (2 stable); ran 2, already had 0" in r.stdout
    sd = runs_dir / "sweeps" / "reduced_open_loop"
    rows = [json.loads(line) for line in (sd / "table.jsonl").read_text().splitlines()]
    assert [row["reference.amplitude"] for row in rows] == [0.5, 1.0]
    # each point is an ordinary run that records its sweep, key and overrides
    with h5py.File(rows[1]["path"]) as f:
        assert f.attrs["sweep"] == "reduced_open_loop" and f.attrs["sweep_point"].startswith(rows[1]["point"])
        assert json.loads(f.attrs["overrides"]) == ["duration=0.3", "metrics.settle_time=0", "reference.amplitude=1.0"]
        p2p = f["metrics/position_p2p"][()]
    assert rows[1]["position_p2p"] == p2p and rows[1]["position_p2p"] > 1.5 * rows[0]["position_p2p"]
    header = (sd / "table.csv").read_text().splitlines()[0]
    assert "reference.amplitude [V]" in header and "position_p2p [m]" in header
    schema = json.loads((sd / "table.schema.json").read_text())
    assert {"name": "position_p2p", "type": "float", "unit": "m"} in schema["columns"]
    assert "2 run" not in cli("list", "--runs-dir", runs_dir).stdout and \
        len(cli("list", "--runs-dir", runs_dir).stdout.splitlines()) == 3
    # the same command again: nothing to run
    r = cli(*args)
    assert r.exit_code == 0 and "ran 0, already had 2" in r.stdout
    # a changed definition is refused in one line, unless --extend
    changed = args[:4] + ("reference.amplitude=0.5,1.0,1.5",) + args[5:]
    r = cli(*changed)
    assert r.exit_code == 2 and r.stderr.count("\n") == 1
    assert "definition changed since it was started (1 new point)" in r.stderr and "--extend" in r.stderr
    r = cli(*changed, "--extend")
    assert r.exit_code == 0 and "3 points" in r.stdout and "ran 1, already had 2" in r.stdout
    r = cli(*args)  # the original command is a subset of the extended sweep: its own points, the rest kept
    assert r.exit_code == 0 and "sweep reduced_open_loop: done; 2 points" in r.stdout, r.output
    assert "ran 0, already had 2" in r.stdout and "these 2 and 1 more" in r.stdout
    assert len((sd / "table.jsonl").read_text().splitlines()) == 3  # the table files keep every stored point
    r = cli(*args[:4], "reference.amplitude=1.5,0.5", *args[5:], "--json")
    doc = json.loads(r.stdout)
    assert (doc["points"], doc["stored_points"], doc["ran"]) == (2, 3, 0)
    from hydrocli.sweep import keys

    with pytest.MonkeyPatch.context() as mp:  # a changed model: its results are never mixed in
        mp.setattr(keys, "model_version", lambda: "9.9.9+000000000000")
        r = cli(*changed, "--extend")
        assert r.exit_code == 2 and "from another model version" in r.stderr and "--name NEW" in r.stderr
    assert len(list(runs_dir.glob("*/run.h5"))) == 3
    # status and show
    r = cli("sweep", "status", "reduced_open_loop", "--runs-dir", runs_dir)
    assert r.exit_code == 0 and "3/3 points done (3 stable)" in r.stdout
    r = cli("sweep", "show", "reduced_open_loop", "--runs-dir", runs_dir, "-c", "reference.amplitude,verdict")
    assert r.stdout.splitlines() == ["reference.amplitude [V]  verdict", "0.5                      stable",
                                     "1                        stable", "1.5                      stable"]
    # a swept setting by its short name, as the command line takes it; a typo is one line with the closest
    r = cli("sweep", "show", "reduced_open_loop", "--runs-dir", runs_dir, "-c", "amplitude,verdict")
    assert r.exit_code == 0 and r.stdout.splitlines()[0] == "reference.amplitude [V]  verdict"
    r = cli("sweep", "show", "reduced_open_loop", "--runs-dir", runs_dir, "-c", "verdikt")
    assert r.exit_code == 2 and "'verdikt': no such column; did you mean verdict?" in r.stderr
    r = cli("sweep", "show", "nope", "--runs-dir", runs_dir)
    assert r.exit_code == 2 and "no such sweep" in r.stderr and "reduced_open_loop" in r.stderr
    # in display units; without -c the point, its settings, the verdict and the key metrics, then how many more
    r = cli("sweep", "show", "reduced_open_loop", "--runs-dir", runs_dir, "-c", "position_p2p,load_pressure_max")
    assert r.stdout.splitlines()[0].split() == ["position_p2p", "[mm]", "load_pressure_max", "[bar]"]
    js = json.loads(cli("sweep", "show", "reduced_open_loop", "--runs-dir", runs_dir, "--json").stdout)
    mm = float(r.stdout.splitlines()[1].split()[0])
    assert mm == pytest.approx(1e3 * js[0]["position_p2p"], rel=1e-3)  # (the JSON stays SI)
    lines = cli("sweep", "show", "reduced_open_loop", "--runs-dir", runs_dir).stdout.splitlines()
    assert lines[0].split()[:3] == ["point", "reference.amplitude", "[V]"] and "verdict" in lines[0]
    assert "signals_hash" not in lines[0] and lines[-1].startswith("(") and "more columns" in lines[-1]


def _sweep(target, overrides, runs_dir, keep=None, workers=1):
    """run_sweep with a keep policy (api.sweep's table, its result attached)."""
    from hydrocli.sweep.executors import LocalPool
    from hydrocli.sweep.run import run_sweep

    res = run_sweep(sspec.load(Path(target), list(overrides)), runs_dir, LocalPool(workers), keep=keep)
    res.table.result, res.table.exit_code = res, res.exit_code
    return res.table


def test_rebuild_and_adoption(cli, runs_dir):
    t = _sweep(REDUCED_OPEN_LOOP, ["duration=0.2", "reference.amplitude=0.5,1.0,2.0"], runs_dir, keep="all")
    sd = runs_dir / "sweeps" / "reduced_open_loop"
    before = (sd / "table.jsonl").read_text()
    # lose the journal's last row (a kill between the run file's commit and its row)
    lines = (sd / "journal.jsonl").read_text().splitlines()
    (sd / "journal.jsonl").write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:17])  # and tear it
    t2 = _sweep(REDUCED_OPEN_LOOP, ["duration=0.2", "reference.amplitude=0.5,1.0,2.0"], runs_dir)
    assert t2.result.adopted == 1 and t2.result.ran == 0 and t2.exit_code == 0
    assert (sd / "table.jsonl").read_text() == before
    (sd / "journal.jsonl").unlink()
    (sd / "table.jsonl").unlink()
    r = cli("sweep", "show", "reduced_open_loop", "--rebuild", "--runs-dir", runs_dir)
    assert r.exit_code == 0
    assert (sd / "table.jsonl").read_text() == before
    assert len(list(runs_dir.glob("*/run.h5"))) == 3 == len(t.rows)


def test_a_point_stores_the_config_text_its_parent_made(runs_dir):
    """The parent validates each point from the base config read once; the run stores the
    point's own resolved config, as load_config gives it (its config_sha256 is that config's)."""
    from hydrocli import storage
    from hydrocli.config import load_config

    _sweep(REDUCED_OPEN_LOOP, ["duration=0.2", "reference.amplitude=0.5,2.0"], runs_dir, keep="all")
    infos = [storage.info(runs_dir, f.parent.name) for f in runs_dir.glob("*/run.h5")]
    runs = {i.attrs["overrides"]: i for i in infos}
    assert len(runs) == 2
    for ov, info in runs.items():
        cfg = load_config(REDUCED_OPEN_LOOP, json.loads(ov))
        assert info.attrs["config"] == cfg.resolved_yaml()
        assert info.attrs["config_sha256"] == cfg.sha256()


def test_the_journal_is_synced_per_table_refresh_not_per_row(runs_dir, monkeypatch):
    """A row is written through at once (a killed parent loses none), fsynced with the tables."""
    import os

    from hydrocli import api

    synced = []
    real = os.fsync

    def fsync(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}") if os.path.exists(f"/proc/self/fd/{fd}") else fd)
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    t = api.sweep(REDUCED_OPEN_LOOP, ["duration=0.1", "reference.amplitude=0.5,1.0,1.5,2.0,2.5"], runs_dir,
                  workers=1)
    assert len(t.rows) == 5
    journal = [f for f in synced if str(f).endswith("journal.jsonl")]
    assert 1 <= len(journal) <= 3  # the refreshes (at the start, at most once a second, at the end), not 5 rows
    rows = (runs_dir / "sweeps" / "reduced_open_loop" / "journal.jsonl").read_text().splitlines()
    assert len(rows) == 5 and all(json.loads(r)["state"] == "done" for r in rows)


def test_the_journal_syncs_through_a_writable_descriptor(runs_dir, monkeypatch):
    """Windows cannot fsync a read-only descriptor (EBADF); a sweep syncs its journal through a
    writable one, and an fsync that fails anyway does not end the sweep."""
    import errno
    import fcntl
    import os

    from hydrocli import api

    real = os.fsync
    synced = []

    def windows_like(fd):
        if fcntl.fcntl(fd, fcntl.F_GETFL) & os.O_ACCMODE == os.O_RDONLY:
            raise OSError(errno.EBADF, "Bad file descriptor")
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        return real(fd)

    monkeypatch.setattr(os, "fsync", windows_like)
    t = api.sweep(REDUCED_OPEN_LOOP, ["duration=0.1", "reference.amplitude=0.5,1.0"], runs_dir, workers=1)
    assert len(t.rows) == 2 and t.exit_code == 0
    assert any(f.endswith("journal.jsonl") for f in synced)  # it was synced, not skipped
    monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(OSError(errno.EINVAL, "no fsync here")))
    t = api.sweep(REDUCED_OPEN_LOOP, ["duration=0.1", "reference.amplitude=0.5,1.0,1.5"], runs_dir, workers=1,
                  extend=True)
    assert len(t.rows) == 3 and t.exit_code == 0
    assert (runs_dir / "sweeps" / "reduced_open_loop" / "table.csv").is_file()


def test_table_loads_in_one_line_with_pandas(runs_dir):
    pd = pytest.importorskip("pandas")
    from hydrocli import api

    t = api.sweep(REDUCED_OPEN_LOOP, ["duration=0.2", "reference.amplitude=0.5,1.0"], runs_dir, workers=1)
    schema = json.loads((runs_dir / "sweeps" / "reduced_open_loop" / "table.schema.json").read_text())
    df = pd.read_json(runs_dir / "sweeps" / "reduced_open_loop" / "table.jsonl", lines=True, precise_float=True,
                      dtype=schema["dtype"])
    assert list(df.columns) == t.columns and len(df) == 2
    assert df["reference.amplitude"].tolist() == [0.5, 1.0] and df["position_p2p"].dtype == "float64"
    assert t.to_pandas()["position_p2p"].tolist() == df["position_p2p"].tolist()


def test_float_columns_stay_float_in_the_csv_json_and_schema(tmp_path):
    """A float column's whole numbers are written as floats (1.0), and the schema names the
    dtypes a reader must force (pandas.read_json makes integral floats int64 otherwise)."""
    from types import SimpleNamespace

    from hydrocli.sweep import table as stable

    doc = {"swept": ["reference.amplitude"], "metrics": ["stable", "position_p2p"],
           "units": {"reference.amplitude": "V"},
           "points": [{"key": "a" * 64, "params": {"reference.amplitude": 1}},
                      {"key": "b" * 64, "params": {"reference.amplitude": 2.5}}]}
    rows = {"a" * 64: {"class": "stable", "metrics": {"stable": [1, "1"], "position_p2p": [2, "m"]}},
            "b" * 64: {"class": "stable", "metrics": {"stable": [0, "1"], "position_p2p": [0.5, "m"]}}}
    sd = SimpleNamespace(name="floats", path=tmp_path)
    t = stable.build(sd, doc, rows)
    assert t.types["reference.amplitude"] == t.types["stable"] == "float"
    stable.write(sd, t)
    lines = (tmp_path / "table.jsonl").read_text().splitlines()
    first = json.loads(lines[0])
    assert '"stable": 1.0' in lines[0] and '"reference.amplitude": 1.0' in lines[0] and '"position_p2p": 2.0' in lines[0]
    assert all(isinstance(first[c], float) for c in ("reference.amplitude", "stable", "position_p2p"))
    csv_row = (tmp_path / "table.csv").read_text().splitlines()[1].split(",")
    assert csv_row[1:5] == ["1.0", "stable", "1.0", "2.0"]
    schema = json.loads((tmp_path / "table.schema.json").read_text())
    assert schema["dtype"] == {"reference.amplitude": "float64", "stable": "float64", "position_p2p": "float64"}
    assert "dtype=schema['dtype']" in schema["load"]
    # a table written before: its whole numbers read back as floats too
    (tmp_path / "table.jsonl").write_text(lines[0].replace("1.0", "1") + "\n" + lines[1] + "\n")
    back = stable.read(sd)
    assert isinstance(back.rows[0]["stable"], float) and isinstance(back.rows[0]["reference.amplitude"], float)


@pytest.mark.parametrize("listed", [False, True])
def test_tables_written_from_kept_lines_are_the_same_bytes(tmp_path, listed):
    """``table.Lines`` keeps each row's lines between rewrites (made when its result comes):
    the four files are the same bytes as tables made from nothing, at every rewrite, as results
    come in any order, with failed points (no metrics), a metric that only a later point has
    (the columns change), whole numbers in float columns and a string among them."""
    from types import SimpleNamespace

    from hydrocli.sweep import table as stable

    keys = [f"{i:064x}" for i in range(12)]
    doc = {"swept": ["controller.k3", "seed"], "metrics": ["rms_error", "stable"] if listed else None,
           "units": {"controller.k3": "1/s", "seed": ""},
           "points": [{"key": k, "params": {"controller.k3": (250 if i % 3 else 312.5), "seed": 1000 + i}}
                      for i, k in enumerate(keys)]}

    def result(i):
        if i == 4:
            return {"class": "error", "state": "failed", "reason": "boom", "kept": "none"}
        mets = {"rms_error": [0.1 * i if i % 2 else i, "Pa"], "stable": [1, "1"], "command_rms": [float(i), "V"]}
        if i == 9:
            mets["gamma_hat_final"] = [5e-8, "Pa^0.5/(m s)"]
        if i == 6:
            mets["rms_error"] = [float("nan"), "Pa"]
        return {"class": "stable", "state": "done", "metrics": mets, "run_status": "complete", "kept": "none",
                "signals_hash": f"h{i}", "run_id": "", "path": ""}

    kept, plain = tmp_path / "kept", tmp_path / "plain"
    kept.mkdir(), plain.mkdir()
    lines, rows = stable.Lines(), {}
    written = 0
    for n, i in enumerate([3, 0, 7, 4, 1, 9, 2, 11, 6, 5, 8, 10]):
        rows[keys[i]] = result(i)
        lines.add(doc, keys[i], rows[keys[i]])
        if n % 3 == 0 or n == 11:
            sd = SimpleNamespace(name="kept", path=kept)
            stable.write(sd, stable.build(sd, doc, rows, lines), lines)
            sd = SimpleNamespace(name="kept", path=plain)
            stable.write(sd, stable.build(sd, doc, {k: json.loads(json.dumps(r)) for k, r in rows.items()}))
            for f in ("table.csv", "table.jsonl", "table.schema.json", "table.parquet"):
                if (plain / f).exists():
                    assert (kept / f).read_bytes() == (plain / f).read_bytes(), (n, f)
            written += 1
    assert written == 5
    header = (kept / "table.csv").read_text().splitlines()[0]
    assert ("gamma_hat_final" in header) is not listed and "controller.k3 [1/s]" in header


def test_api_run_and_load(runs_dir):
    from hydrocli import api

    run = api.run(REDUCED_OPEN_LOOP, ["duration=0.2"], runs_dir)
    assert run.status == "complete" and run.signal("position").shape == (200,)
    assert run.unit("load_pressure") == "Pa"
    again = api.load_run(run.run_id[:20], runs_dir)
    assert again.path == run.path and again.metrics == run.metrics
    assert [r.run_id for r in api.load_runs(runs_dir)] == [run.run_id]
    with pytest.raises(api.SweepError, match="sweep 'x': no such sweep"):
        api.load_runs(runs_dir, sweep="x")  # an unknown sweep is an error, not an empty list


# ---------------------------------------------------------------- maps


def test_map_and_curves(cli, runs_dir, tmp_path):
    from hydrocli.sweep import maps
    from hydrocli.sweep import table as stable
    from hydrocli.sweep.manifest import SweepDir

    r = cli("sweep", REDUCED_OPEN_LOOP, "duration=0.2", "metrics.settle_time=0", "reference.amplitude=0.5,1.0",
            "plant.params.m=24,1e-6,48", "--runs-dir", runs_dir, "--name", "m2", "-j", "1")
    assert r.exit_code == 3, r.output  # m = 1e-6 diverges: those runs failed
    assert "6 points (2 diverged, 4 stable)" in r.stdout and "2 point(s) failed" in r.stderr
    out = tmp_path / "map.png"
    r = cli("sweep", "plot", "m2", "--metric", "position_p2p", "--runs-dir", runs_dir, "-o", out)
    assert r.exit_code == 0 and out.stat().st_size > 10000
    sd = SweepDir(runs_dir.resolve(), "m2")
    doc = sd.read_spec()
    rows = sd.rows()
    rows.pop(doc["points"][0]["key"])  # one point without a result: drawn as missing
    t = stable.build(sd, doc, rows)
    fig = maps.figure(t, doc, metric="position_p2p")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "reference amplitude [V]" and ax.get_ylabel() == "m [kg]"
    assert "position peak-to-peak [mm]" in ax.get_title()   # the metric by its name, in mm
    assert [x.get_text() for x in ax.get_xticklabels()] == ["0.5", "1"]
    assert [x.get_text() for x in ax.get_yticklabels()] == ["$10^{-6}$", "24", "48"]
    assert [x.get_text() for x in fig.legends[0].get_texts()] == ["diverged", "missing"]   # under the axes
    assert "?" in [x.get_text() for x in ax.texts]
    fig = maps.figure(t, doc, metric="position_p2p", curves=True)
    labels = [x.get_text() for x in fig.axes[0].get_legend().get_texts()]
    assert fig.axes[0].get_ylabel() == "position peak-to-peak [mm]" and labels[:3] == ["m = $10^{-6}$ kg",
                                                                                     "m = 24 kg", "m = 48 kg"]
    # a third varying axis: (x, y) no longer pick one point
    doc3 = dict(doc, axes=doc["axes"] + [{"keys": ["seed"], "values": [[0], [1]]}], swept=doc["swept"] + ["seed"])
    for i, row in enumerate(t.rows):
        row["seed"] = i % 2
    t.columns.append("seed")
    with pytest.raises(maps.MapError, match="seed also varies"):
        maps.figure(t, doc3, metric="position_p2p")
    r = cli("sweep", "plot", "m2", "--metric", "nope", "--runs-dir", runs_dir)
    assert r.exit_code == 2 and "not a column" in r.stderr


RHO, G0 = "controller.adaptation.rho_gamma_over_rho3", "controller.adaptation.gamma0"


def _adaptation_map():
    """A 3 x 2 table shaped like sweeps/ch6_adaptation_speed.yaml: three stable cells (16 to 105 %)
    and three that are not, one of them (224 %) beyond the stable range, two within it."""
    from hydrocli.sweep.table import Table

    cells = {(6.45e-9, 0.5): ("hit_limit", 68.5), (6.45e-9, 2.0): ("limit_cycle", 67.9),
             (6.45e-7, 0.5): ("stable", 16.0), (6.45e-7, 2.0): ("stable", 17.2),
             (6.45e-5, 0.5): ("hit_limit", 224.0), (6.45e-5, 2.0): ("stable", 105.0)}
    rows = [{"point": f"p{i}", RHO: r, G0: g, "verdict": v, "rms_error_pct": e}
            for i, ((r, g), (v, e)) in enumerate(cells.items())]
    t = Table("adapt", ["point", RHO, G0, "verdict", "rms_error_pct"], {"rms_error_pct": "%"}, {}, rows)
    doc = {"axes": [{"keys": [RHO]}, {"keys": [G0]}], "swept": [RHO, G0],
           "units": {RHO: "Pa m^2 s^2", G0: "x gamma"}}
    return t, doc, cells


def test_a_map_colours_only_its_stable_cells_and_names_its_axes():
    from matplotlib.colors import to_rgba

    from hydrocli.sweep import maps

    t, doc, cells = _adaptation_map()
    fig = maps.figure(t, doc)
    ax = fig.axes[0]
    face = {(round(p.get_x() + 0.5), round(p.get_y() + 0.5)): p.get_facecolor() for p in ax.patches if not p.get_hatch()}
    hatched = {(round(p.get_x() + 0.5), round(p.get_y() + 0.5)): p.get_hatch() for p in ax.patches if p.get_hatch()}
    xs, ys = sorted({r for r, _ in cells}), sorted({g for _, g in cells})
    for (r, g), (verdict, _) in cells.items():
        at = (xs.index(r), ys.index(g))
        if verdict == "stable":
            assert face[at] != to_rgba(maps.NOT_STABLE) and at not in hatched
        else:   # within the stable range (68 %) or beyond it (224 %): the same grey, its class hatched
            assert face[at] == to_rgba(maps.NOT_STABLE) and hatched[at] == maps.HATCH[verdict], (at, verdict)
    # the colour bar spans the stable cells, no arrow for the others
    assert fig.axes[1].get_ylim() == pytest.approx((16.0, 105.0))
    assert "stable cells only" in fig.axes[1].get_ylabel()
    # readable names, units with superscripts, powers of ten as such
    assert ax.get_xlabel() == r"adaptation weight $\rho_\gamma/\rho_3$ [Pa m$^{2}$ s$^{2}$]"
    assert ax.get_ylabel() == r"initial estimate $\hat\gamma(0)/\gamma$"   # a multiple of gamma: no "[x gamma]"
    assert [x.get_text() for x in ax.get_xticklabels()] == [r"$6.45\times10^{-9}$", r"$6.45\times10^{-7}$",
                                                            r"$6.45\times10^{-5}$"]
    assert [x.get_text() for x in ax.get_yticklabels()] == ["0.5", "2"]
    assert [x.get_text() for x in fig.legends[0].get_texts()] == ["limit cycle", "hit limit"]
    # all stable, 16 to 224 %: a log colour scale, its ticks plain numbers
    for r in t.rows:
        r["verdict"] = "stable"
    fig = maps.figure(t, doc)
    cax = fig.axes[1]
    assert cax.get_yscale() == "log" and not fig.legends
    ticks = [x.get_text() for x in cax.get_yticklabels() + cax.get_yticklabels(minor=True) if x.get_text()]
    assert "100" in ticks and not [x for x in ticks if "times" in x or "^" in x], ticks


def test_a_predicted_map_keeps_its_legends_under_the_axes_without_a_blank_strip():
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from hydrocli.analysis.stability import MapCell, SweepPrediction
    from hydrocli.sweep import maps

    t, doc, _ = _adaptation_map()
    pcells = {r["point"]: MapCell({}, 0.99 if r["verdict"] == "stable" else 1.01,
                                  "stable" if r["verdict"] == "stable" else "unstable") for r in t.rows}
    pred = SweepPrediction(pcells, [(r, "stable" if r["verdict"] == "stable" else "unstable", pcells[r["point"]])
                                    for r in t.rows])
    fig = maps.figure(t, doc, predicted=pred)
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    inch = fig.dpi
    axes_bottom = min(a.get_tightbbox(renderer).y0 for a in fig.axes)   # the tick labels and axis label
    classes, prediction = (leg.get_window_extent(renderer) for leg in fig.legends)
    assert axes_bottom > classes.y1 > classes.y0 > prediction.y1   # stacked, nothing overlaps
    assert (axes_bottom - classes.y1) / inch < 0.2   # the classes right under the axis label
    assert prediction.y0 / inch < 0.15               # and the prediction's legend ends the figure
    assert "6 of 6 cells agree" in fig.legends[1].get_title().get_text()


def test_the_predicted_boundary_runs_along_the_cell_edges():
    from hydrocli.sweep import maps

    # rows: y = 0, 1, 2; columns: x = 0, 1; unstable (rho > 1) at (0, 1), (0, 2), (1, 2); no prediction at (1, 0)
    Z = np.array([[0.9, np.nan], [1.1, 0.95], [1.2, 1.3]])
    edges = sorted(maps._boundary(Z))
    assert edges == sorted([([0.5, 0.5], [0.5, 1.5]),        # between (0, 1) unstable and (1, 1) stable
                            ([-0.5, 0.5], [0.5, 0.5]),       # between (0, 0) stable and (0, 1) unstable
                            ([0.5, 1.5], [1.5, 1.5])])       # between (1, 1) stable and (1, 2) unstable
    assert maps._boundary(np.full((2, 2), 0.9)) == []


@pytest.mark.parametrize("path", sorted((ROOT / "sweeps").glob("*.yaml")), ids=lambda p: p.stem)
def test_every_axis_of_every_shipped_sweep_has_a_unit(path):
    """Issue 7: maps and curves have their axes labelled with units (hydrocli.sweep.table.param_unit)."""
    from hydrocli.config import load_config
    from hydrocli.sweep.table import param_unit

    s = sspec.from_file(path)
    cfg = load_config(s.config)
    # (an axis is labelled by its first key; a categorical one, e.g. the estimator, has no unit)
    numeric = [a.label for a in s.axes
               if all(isinstance(v[0], (int, float)) and not isinstance(v[0], bool) for v in a.values)]
    units = {k: param_unit(k, cfg) for k in numeric}
    assert units and all(units.values()), units


def test_the_adaptation_weights_units():
    from hydrocli.sweep.table import param_unit

    # rho_gamma*(gamma_hat - gamma)^2 and rho3*e3^2 (e3 in Pa) are terms of one Lyapunov function (MODEL.md
    # §5), gamma in Pa^0.5/(m s): rho_gamma/rho3 = Pa^2 / (Pa/(m^2 s^2)) = Pa m^2 s^2
    assert param_unit("controller.adaptation.rho_gamma_over_rho3") == "Pa m^2 s^2"
    assert param_unit("controller.adaptation.gamma0") == "x gamma"


def test_the_presentation_files_the_model_version_leaves_out_exist():
    """The model version hashes the computing sources only; its list of presentation files
    names paths of the package as it is laid out (a stale name would silently hash the CLI,
    so any edit of a figure or a help text would refuse to resume every sweep)."""
    pkg = Path(keys.__file__).resolve().parents[1]
    assert all((pkg / s).exists() for s in keys.PRESENTATION), [s for s in keys.PRESENTATION if not (pkg / s).exists()]
    hashed = [f.relative_to(pkg).as_posix() for f in sorted(pkg.rglob("*.py"))
              if not any(f.relative_to(pkg).as_posix() == s or f.relative_to(pkg).as_posix().startswith(s + "/")
                         for s in keys.PRESENTATION)]
    assert "model/plants/detailed.py" in hashed and "run/engine.py" in hashed
    assert not [h for h in hashed if h.startswith(("cli/", "sweep/"))]


def test_workers_started_early_are_stopped_when_the_points_are_refused(runs_dir):
    """A new sweep starts its local pool's workers (loading the kernels) while it validates the
    points; a point that does not validate stops them again: no worker outlives the refusal."""
    import multiprocessing as mp

    from hydrocli.sweep.executors import LocalPool
    from hydrocli.sweep.run import run_sweep

    pool = LocalPool(2)
    spec = sspec.from_cli(REDUCED_OPEN_LOOP, ["duration=0.2,-1", "metrics.settle_time=0"], name="refused")
    with pytest.raises(ConfigError, match="duration"):
        run_sweep(spec, runs_dir, pool)
    assert pool._started is None and mp.active_children() == []
    ok = sspec.from_cli(REDUCED_OPEN_LOOP, ["duration=0.2,0.3", "metrics.settle_time=0"], name="fine")
    assert run_sweep(ok, runs_dir, pool).counts == {"stable": 2} and mp.active_children() == []


def test_points_with_fixed_overrides_are_the_configs_load_config_gives():
    """The fixed overrides are parsed once for all points; each point is still the config
    load_config(file, its overrides) gives, and a mapping value is not shared between points."""
    import copy

    from hydrocli.config import load_config

    s = sspec.from_cli(CH4, ["controller.pressure_filter={enabled: true, cutoff: 25.0}", "duration=0.2",
                             "~plant.initial", "seed=1,2,3"])
    raw = copy.deepcopy(s._base().raw)
    pts = s.build()
    assert len(pts) == 3
    for p in pts:
        assert p.cfg == load_config(CH4, list(p.overrides))
    assert pts[0].cfg.controller.pressure_filter.cutoff == 25.0
    assert s._base().raw == raw  # (the base mapping as read: each point changed its own copy)
    parsed = s._base()._fixed(list(s.fixed))
    values = [p.value for p in parsed if isinstance(p.value, dict)]
    assert values == [{"enabled": True, "cutoff": 25.0}]  # (the parsed value itself never applied)


SPECIAL_TARGET = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))  # (were it read to its end: MemoryError, not the OOM killer)
from pathlib import Path
from hydrocli.config import ConfigError
from hydrocli.sweep import spec
for load in (lambda p: spec.load(p, ["seed=1,2"]), lambda p: spec.from_file(p)):
    try:
        load(Path(sys.argv[1]))
    except ConfigError as exc:
        print(exc)
from hydrocli.sweep import preload, executors
try:
    preload.warm_target(sys.argv[1])
except Exception as exc:
    print(type(exc).__name__, exc)
print("WARM", sorted(executors.WARM))
"""


@pytest.mark.parametrize("special", ["fifo", "/dev/zero"])
@pytest.mark.slow
def test_a_sweep_target_that_is_no_regular_file_is_refused_before_it_is_read(tmp_path, special):
    """A FIFO (open would wait for a writer) or a device (/dev/zero: read without end) as the
    sweep's TARGET: the one-line error at once, from the sweep's reading of its head and a sweep
    file's, and from the fork server's warm-up (hydrocli.sweep.preload)."""
    import os
    import subprocess
    import sys

    path = special
    if special == "fifo":
        path = str(tmp_path / "f.yaml")
        os.mkfifo(path)
    p = subprocess.run([sys.executable, "-c", SPECIAL_TARGET, path], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    want = "is a FIFO" if special == "fifo" else "is a device"
    lines = p.stdout.splitlines()
    assert p.returncode == 0 and len(lines) == 4 and all(want in line for line in lines[:3]), p.stdout + p.stderr
    assert lines[3] == "WARM []"


def test_the_tables_are_rewritten_no_more_often_than_200_times_their_cost():
    """A rewrite is spaced by 200 times the last one's cost (at least ``least``); after a sweep's
    first tables, written before any result, by 200 times what the next one will cost with the
    metrics' columns too (``grows``)."""
    import time

    from hydrocli.sweep.run import _Pace

    p = _Pace(1.0, first=3.0)
    assert p.every == 3.0 and not p.due(time.perf_counter()) and p.due(time.perf_counter(), force=True)
    p.took(time.perf_counter() - 0.01)  # a rewrite of 10 ms
    assert 2.0 <= p.every < 2.2 and abs(p.cost - 0.01) < 0.005
    p.grows(5.0)  # the next one will hold five times the cells
    assert 10.0 <= p.every < 11.0
    p.grows(0.5)  # (never closer than the last cost says)
    assert 10.0 <= p.every < 11.0
    q = _Pace(1.0)
    q.took(time.perf_counter())  # (a rewrite of nothing: the least spacing)
    assert q.every == 1.0


def test_options_of_sweep_run_may_come_before_its_target(cli, runs_dir):
    """``hydroservo sweep -j 1 CONFIG ...`` is ``sweep run -j 1 CONFIG ...`` (the group took the
    option for its own: "No such option"); ``sweep --help`` stays the group's help."""
    r = cli("sweep", "-j", "1", REDUCED_OPEN_LOOP, "duration=0.2,0.3", "metrics.settle_time=0", "--runs-dir", runs_dir)
    assert r.exit_code == 0 and "2 points (2 stable)" in r.stdout, r.output
    assert "COMMAND [ARGS]" in cli("sweep", "--help").stdout
