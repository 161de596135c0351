"""Runs as data: provenance stored with every run, list --where/--sort/--json over the index,
rerun bit for bit, show --config, rm, tag, note, the runs folder, damaged run files."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import CLOSED_LOOP_SINE, OPEN_LOOP_SINE, ROOT
from hydrocli import storage
from hydrocli.storage import entries
from hydrocli.cli import app


def invoke(*args, input=None):
    return CliRunner().invoke(app, [str(a) for a in args], input=input, catch_exceptions=True)


def one_error(result) -> str:
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, result.output
    return lines[0]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three runs in one folder: a plain open loop, one with overrides, a table reference."""
    root = tmp_path_factory.mktemp("runs_as_data")
    table = root.parent / "ref_table.csv"
    table.write_text("time,value\n0,0\n0.5,0.003\n1.0,-0.002\n1.5,0\n")
    made = {}
    for key, argv in {
        "plain": [OPEN_LOOP_SINE, "duration=0.5", "metrics.settle_time=0"],
        "override": [OPEN_LOOP_SINE, "duration=0.5", "metrics.settle_time=0", "plant.params.k=20000", "++seed=7"],
        "table": [CLOSED_LOOP_SINE, "duration=1.5", "metrics.settle_time=0", "reference.kind=table",
                  f"reference.file={table}"],
    }.items():
        res = invoke("run", *argv, "--runs-dir", root, "--json")
        assert res.exit_code == 0, res.output
        made[key] = json.loads(res.stdout)
    return root, made, table


# ---------------------------------------------------------------- provenance


def test_provenance_is_stored(runs):
    root, made, _ = runs
    with h5py.File(root / made["override"]["run_id"] / "run.h5", "r") as f:
        a = dict(f.attrs)
        k = f["plant_params/k"]
        assert float(k[()]) == 20000.0 and k.attrs["source"] == "override"
        assert f["plant_params/m"].attrs["source"] == "thesis, least squares"
    assert json.loads(a["overrides"]) == ["duration=0.5", "metrics.settle_time=0", "plant.params.k=20000", "++seed=7"]
    assert a["config_path"] == str(OPEN_LOOP_SINE)
    import hashlib

    assert a["config_file_sha256"] == hashlib.sha256(OPEN_LOOP_SINE.read_bytes()).hexdigest()
    assert "plant.params.k=20000" in a["command_line"]
    pk = json.loads(a["packages"])
    import numpy

    assert pk["numpy"] == numpy.__version__ and "h5py" in pk and "pydantic" in pk and "hdf5" in pk
    assert a["python_version"].count(".") == 2 and a["host"]
    assert len(a["signals_sha256"]) == 64
    # this suite runs from a git checkout: the commit is there (absent, not an error, elsewhere)
    if (ROOT / ".git").exists():
        assert len(a["git_commit"]) == 40


def test_no_git_means_no_commit_attribute(monkeypatch):
    from hydrocli.run import provenance

    provenance.git_commit.cache_clear()
    monkeypatch.setenv("PATH", "/nonexistent")
    try:
        assert provenance.git_commit() is None
        cfg = __import__("conftest").short(OPEN_LOOP_SINE, 0.1)
        assert "git_commit" not in provenance.attrs(cfg, None)
    finally:
        provenance.git_commit.cache_clear()


def test_provenance_round_trip(runs):
    """A run made with overrides is found by `list --where` on the overridden parameter, and
    `rerun` of it is bit-identical."""
    root, made, _ = runs
    res = invoke("list", "--where", "plant.k=20000", "--runs-dir", root, "--json")
    assert res.exit_code == 0, res.output
    ids = [r["id"] for r in json.loads(res.stdout)["runs"]]
    assert ids == [made["override"]["run_id"]]
    res = invoke("rerun", ids[0], "--runs-dir", root, "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["identical"] is True and out["rerun_of"] == ids[0]
    a, b = (storage.load_signals(root / i / "run.h5")[0] for i in (ids[0], out["run_id"]))
    assert set(a) == set(b) and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)
    with h5py.File(root / out["run_id"] / "run.h5", "r") as f:
        assert f.attrs["rerun_of"] == ids[0]
        assert json.loads(f.attrs["overrides"])[2] == "plant.params.k=20000"
    # the rerun itself is a run: clean it up for the other tests
    invoke("rm", out["run_id"], "--yes", "--runs-dir", root)


def test_table_is_embedded_and_rerun_needs_no_csv(runs, tmp_path):
    root, made, table = runs
    rid = made["table"]["run_id"]
    rows = storage.load_table(root / rid / "run.h5")
    assert rows.tolist() == [[0, 0], [0.5, 0.003], [1.0, -0.002], [1.5, 0]]
    moved = table.with_suffix(".gone")
    table.rename(moved)
    try:
        res = invoke("rerun", rid, "--runs-dir", root)
        assert res.exit_code == 0, res.output
        assert "bit-identical to" in res.stdout and res.stdout.rstrip().endswith("yes")
    finally:
        moved.rename(table)
    new = res.stdout.split()[1]
    invoke("rm", new, "--yes", "--runs-dir", root)


def test_table_percent_error_uses_the_tables_own_amplitude(runs):
    root, made, _ = runs
    m = made["table"]["metrics"]
    # the table spans -0.002 .. 0.003 m: amplitude 0.0025 m, not reference.amplitude (0.0075)
    assert m["rms_error_pct"]["value"] == pytest.approx(100 * m["rms_error"]["value"] / 0.0025, rel=1e-9)


def test_constant_reference_reports_no_percent_error(tmp_path):
    from conftest import short, simulate
    from hydrocli.judge import metrics

    cfg = short(CLOSED_LOOP_SINE, 0.3, "reference.kind=constant", "reference.offset=0.002")
    out = metrics.compute(simulate(cfg).as_dict(), cfg)
    assert "rms_error" in out and "rms_error_pct" not in out and "max_error_pct" not in out


# ---------------------------------------------------------------- list


def test_list_has_a_name_column_and_the_folder_as_id(runs):
    root, made, _ = runs
    res = invoke("list", "--runs-dir", root)
    lines = res.stdout.splitlines()
    assert lines[0].split()[:3] == ["id", "name", "status"]
    row = next(ln for ln in lines if ln.startswith(made["plain"]["run_id"]))
    assert row.split()[1] == "ch2_open_loop_sine" and row.split()[2] == "complete"


@pytest.mark.parametrize("where, keys", [
    (["status=complete"], {"plain", "override", "table"}),
    (["name=ch2_closed*"], {"table"}),
    (["seed>=7"], {"override"}),
    (["controller.type=position_p"], {"table"}),
    (["plant.params.k!=20000", "reference.kind=sine"], {"plain"}),
    (["verdict=stable", "rms_error_pct<1e6"], {"table"}),
])
def test_list_where(runs, where, keys):
    root, made, _ = runs
    args = [a for w in where for a in ("--where", w)]
    res = invoke("list", *args, "--runs-dir", root, "--json")
    assert res.exit_code == 0, res.output
    got = {r["id"] for r in json.loads(res.stdout)["runs"]}
    assert got == {made[k]["run_id"] for k in keys}


def test_list_where_reads_a_value_given_in_its_display_unit(runs):
    root, made, _ = runs

    def ids(*where):
        res = invoke("list", *(a for w in where for a in ("--where", w)), "--runs-dir", root, "--json")
        assert res.exit_code == 0, res.output
        return {r["id"] for r in json.loads(res.stdout)["runs"]}

    p2p = {k: made[k]["metrics"]["position_p2p"]["value"] for k in made}   # m
    cut = sorted(p2p.values())[1]
    above = {made[k]["run_id"] for k, v in p2p.items() if v > cut * 0.999}
    assert 0 < len(above) < len(made)
    assert ids(f"position_p2p>{cut * 0.999 * 1e3}mm") == above == ids(f"position_p2p>{cut * 0.999}")
    assert ids(f"position_p2p>{cut * 0.999 * 1e6}um") == above == ids(f"position_p2p > {cut * 0.999 * 1e6} µm")
    lp = made["plain"]["metrics"]["load_pressure_max"]["value"]   # Pa
    assert made["plain"]["run_id"] in ids(f"load_pressure_max<={lp * 1.001 * 1e-5}bar")
    assert ids(f"load_pressure_max<={lp * 1.001 * 1e-5}bar") == ids(f"load_pressure_max<={lp * 1.001 * 1e-6}MPa")


def test_list_where_matching_nothing_says_bare_values_are_si_and_gives_the_range(runs):
    root, made, _ = runs
    p2p = [made[k]["metrics"]["position_p2p"]["value"] for k in made]
    res = invoke("list", "--where", "position_p2p>10", "--runs-dir", root)
    assert res.exit_code == 0, res.output
    (line,) = res.stdout.splitlines()
    assert line == (f"no run in {root}/ matches position_p2p>10 (values without a unit are SI: position_p2p ranges "
                    f"{min(p2p):.3g} ... {max(p2p):.3g} m ({min(p2p) * 1e3:.3g} ... {max(p2p) * 1e3:.3g} mm) "
                    f"over {len(p2p)} runs)")
    # given in a unit: only the range
    res = invoke("list", "--where", "position_p2p>1000mm", "--runs-dir", root)
    assert "values without a unit" not in res.stdout and "position_p2p ranges" in res.stdout
    # a field stored as shown (seed): a bare number is no surprise
    res = invoke("list", "--where", "seed>100", "--runs-dir", root)
    assert "values without a unit" not in res.stdout and "seed ranges" in res.stdout


def test_list_sort_and_limit(runs):
    root, made, _ = runs
    res = invoke("list", "--sort", "-seed", "-n", "1", "--runs-dir", root, "--json")
    assert [r["id"] for r in json.loads(res.stdout)["runs"]] == [made["override"]["run_id"]]
    res = invoke("list", "--sort", "position_p2p", "--runs-dir", root, "--json")
    vals = [r["metrics"]["position_p2p"]["value"] for r in json.loads(res.stdout)["runs"]]
    assert vals == sorted(vals) and len(vals) == 3


@pytest.mark.parametrize("args, text", [
    (["--where", "rms_eror_pct<1"], "did you mean rms_error_pct"),
    (["--where", "<3"], "expected FIELD OP VALUE"),
    (["--where", "seed<abc"], "compares numbers"),
    (["--where", "position_p2p>10bar"], "position_p2p is stored in m, '10bar' is in Pa"),
    (["--where", "position_p2p>10furlong"], "compares numbers, got '10furlong'"),
    (["--sort", "-nonsense_field"], "no run has a field"),
])
def test_list_bad_queries(runs, args, text):
    root, _, _ = runs
    res = invoke("list", *args, "--runs-dir", root, "--json")
    assert res.exit_code == 2
    assert text in one_error(res)
    assert json.loads(res.stdout)["error"]["exit_code"] == 2


def test_list_reads_only_what_it_shows(tmp_path, monkeypatch):
    """-n N opens at most N run files; the index answers the rest; a changed file is re-read."""
    root = tmp_path / "runs"
    for _ in range(3):
        assert invoke("run", OPEN_LOOP_SINE, "duration=0.1", "metrics.settle_time=0", "--runs-dir", root).exit_code == 0
    (root / storage.INDEX).unlink()  # each run recorded itself (runindex.record): start with no index
    opened = []
    real = entries.read_entries
    monkeypatch.setattr(entries, "read_entries", lambda dirs: opened.extend(d.name for d in dirs) or real(dirs))
    assert len(storage.list_runs(root, limit=2)) == 2 and len(opened) == 2  # no index yet: the 2 newest
    opened.clear()
    assert len(storage.list_runs(root)) == 3 and len(opened) == 1           # the third one only
    opened.clear()
    assert len(storage.list_runs(root)) == 3 and opened == []                # all from the index
    newest = storage.run_dirs(root)[0]
    storage.update_meta(newest, {"k": "v"})
    assert storage.list_runs(root)[0].tags == {"k": "v"} and opened == [newest.name]
    opened.clear()
    assert json.loads((root / storage.INDEX).read_text())["format"] == storage.INDEX_FORMAT
    (root / storage.INDEX).write_text("{ not json")                          # a damaged index is rebuilt
    assert len(storage.list_runs(root)) == 3


def test_damaged_runs_are_listed_not_hidden(tmp_path):
    root = tmp_path / "runs"
    assert invoke("run", OPEN_LOOP_SINE, "duration=0.1", "metrics.settle_time=0", "--runs-dir", root).exit_code == 0
    good = storage.run_dirs(root)[0].name  # (not the runs index beside it)
    (root / "20990101T000000000Z_junk").mkdir()
    (root / "20990101T000000000Z_junk" / "run.h5").write_bytes(b"not hdf5 at all")
    (root / "20990101T000000001Z_empty").mkdir()
    (root / "20990101T000000002Z_schema").mkdir()
    with h5py.File(root / "20990101T000000002Z_schema" / "run.h5", "w") as f:
        f.attrs["status"] = 3  # wrong type, no signals
    flip = root / "20990101T000000003Z_flip"
    import shutil

    shutil.copytree(root / good, flip)
    with h5py.File(flip / "run.h5", "r+") as f:
        d = f["signals/position"]
        a = d[()]
        a[3] = np.nextafter(a[3], np.inf)  # one bit
        d[...] = a
    res = invoke("list", "--runs-dir", root)
    assert res.exit_code == 0, res.output
    status = {ln.split()[0]: ln.split()[2] for ln in res.stdout.splitlines()[1:]}
    assert status == {good: "complete", "20990101T000000000Z_junk": "unreadable",
                      "20990101T000000001Z_empty": "incomplete", "20990101T000000002Z_schema": "unreadable",
                      "20990101T000000003Z_flip": "damaged"}
    for rid, cmd in [("20990101T000000000Z_junk", "show"), ("20990101T000000003Z_flip", "show"),
                     ("20990101T000000002Z_schema", "plot"), ("20990101T000000003Z_flip", "plot"),
                     ("20990101T000000001Z_empty", "show")]:
        res = invoke(cmd, rid, "--runs-dir", root)
        assert res.exit_code == 2, (cmd, rid, res.output)
        one_error(res)
    assert "checksum" in one_error(invoke("show", "20990101T000000003Z_flip", "--runs-dir", root))


@pytest.mark.parametrize("n", [300, 5000, 100000])
def test_long_run_ids_give_one_line(tmp_path, n):
    res = invoke("show", "x" * n, "--runs-dir", tmp_path)
    assert res.exit_code == 2
    assert len(one_error(res)) < 200


# ---------------------------------------------------------------- show --config, rm, tag, note


def test_show_config_prints_the_resolved_yaml_alone(runs, tmp_path):
    root, made, _ = runs
    res = invoke("show", made["override"]["run_id"], "--config", "--runs-dir", root)
    assert res.exit_code == 0
    doc = yaml.safe_load(res.stdout)
    assert doc["plant"]["params"] == {"k": 20000.0} and doc["seed"] == 7
    f = tmp_path / "again.yaml"
    f.write_text(res.stdout)
    assert invoke("validate", f).exit_code == 0  # the printed config runs as is


def test_tag_and_note_live_in_a_sidecar(runs):
    root, made, _ = runs
    rid = made["plain"]["run_id"]
    before = (root / rid / "run.h5").stat().st_mtime_ns
    res = invoke("tag", rid, "rig=bench2", "good=yes", "--note", "after the seal change", "--runs-dir", root)
    assert res.exit_code == 0, res.output
    assert invoke("note", rid, "second note", "--runs-dir", root).exit_code == 0
    meta = json.loads((root / rid / "meta.json").read_text())
    assert meta["tags"] == {"rig": "bench2", "good": "yes"}
    assert [n["text"] for n in meta["notes"]] == ["after the seal change", "second note"]
    assert (root / rid / "run.h5").stat().st_mtime_ns == before
    res = invoke("list", "--where", "tag.rig=bench2", "--where", "note~SEAL", "--runs-dir", root, "--json")
    assert [r["id"] for r in json.loads(res.stdout)["runs"]] == [rid]
    assert invoke("tag", rid, "rig=", "--runs-dir", root).exit_code == 0
    assert json.loads((root / rid / "meta.json").read_text())["tags"] == {"good": "yes"}
    assert "second note" in invoke("show", rid, "--runs-dir", root).stdout
    assert invoke("tag", rid, "bad key=1", "--runs-dir", root).exit_code == 2


def test_rm_asks_and_deletes(tmp_path):
    root = tmp_path / "runs"
    for _ in range(2):
        assert invoke("run", OPEN_LOOP_SINE, "duration=0.1", "metrics.settle_time=0", "--runs-dir", root).exit_code == 0
    a, b = sorted(d.name for d in root.iterdir() if not d.name.startswith("."))  # (not the index)
    res = invoke("rm", a, "--runs-dir", root, input="n\n")
    assert res.exit_code == 0 and (root / a).exists() and "nothing deleted" in res.stderr
    res = invoke("rm", a, "--runs-dir", root)  # no answer at all
    assert res.exit_code == 2 and "--yes" in one_error(res) and (root / a).exists()
    res = invoke("rm", a, "nonexistent_run", "--runs-dir", root, "--yes")
    assert res.exit_code == 2 and (root / a).exists()  # nothing deleted when one id is wrong
    index = lambda: json.loads((root / ".hydroservo-index.json").read_text())["runs"]  # noqa: E731
    assert {a, b} <= set(index())
    res = invoke("rm", a, "--runs-dir", root, input="y\n")
    assert res.exit_code == 0 and not (root / a).exists()
    assert a not in index() and b in index()  # its index entry goes with it (not at the next full list)
    assert invoke("rm", b, "--yes", "--runs-dir", root).exit_code == 0
    assert [r.run_id for r in storage.list_runs(root)] == []


def test_rm_by_path_forgets_the_run_in_its_own_folder_s_index(tmp_path):
    """rm of a path into another runs folder drops the entry from that folder's index, and
    leaves the --runs-dir folder's index alone."""
    import shutil

    r1, r2 = tmp_path / "r1", tmp_path / "r2"
    assert invoke("run", OPEN_LOOP_SINE, "duration=0.1", "metrics.settle_time=0", "--runs-dir", r1).exit_code == 0
    (rid,) = [d.name for d in r1.iterdir() if not d.name.startswith(".")]
    r2.mkdir()
    shutil.copytree(r1 / rid, r2 / rid)
    for r in (r1, r2):
        assert invoke("list", "--runs-dir", r).exit_code == 0
    index = lambda r: json.loads((r / ".hydroservo-index.json").read_text())["runs"]  # noqa: E731
    assert rid in index(r1) and rid in index(r2)
    assert invoke("rm", str(r2 / rid), "--yes", "--runs-dir", r1).exit_code == 0
    assert not (r2 / rid).exists() and (r1 / rid).exists()
    assert rid not in index(r2) and rid in index(r1)


# ---------------------------------------------------------------- the runs folder


def test_runs_folder_is_found_like_git(tmp_path, monkeypatch):
    monkeypatch.delenv("HYDROSERVO_RUNS")
    (tmp_path / "runs").mkdir()
    deep = tmp_path / "a" / "b"
    deep.mkdir(parents=True)
    assert storage.resolve_root(None, cwd=deep) == tmp_path / "runs"
    assert storage.resolve_root(tmp_path / "x", cwd=deep) == tmp_path / "x"
    monkeypatch.setenv("HYDROSERVO_RUNS", str(tmp_path / "env"))
    assert storage.resolve_root(None, cwd=deep) == tmp_path / "env"
    monkeypatch.delenv("HYDROSERVO_RUNS")
    monkeypatch.chdir(deep)
    res = invoke("run", OPEN_LOOP_SINE, "duration=0.1", "metrics.settle_time=0", "--json")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "runs" / json.loads(res.stdout)["run_id"] / "run.h5").is_file()
    res = invoke("list")
    assert json.loads(invoke("list", "--json").stdout)["runs_dir"] == str(tmp_path / "runs")


# ---------------------------------------------------------------- --json never lies, errors too


def test_json_config_error_is_json_on_stdout(tmp_path):
    res = invoke("run", OPEN_LOOP_SINE, "durration=1", "--runs-dir", tmp_path / "r", "--json")
    assert res.exit_code == 2
    line = one_error(res)
    doc = json.loads(res.stdout)
    assert doc["error"]["message"] == line[len("error: "):] and doc["error"]["exit_code"] == 2
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("args", [
    ("sweep", "nosuch", "k3=1,2"), ("sweep", "rig_ch4_pressure_tracking", "k33=1,2"),
    ("sweep", "rig_ch4_pressure_tracking", "k3=1,2", "--keep", "bogus"), ("sweep", "status", "nosuch"),
    ("sweep", "show", "nosuch"), ("sweep", "regenerate", "nosuch", "zzzz"), ("compare", "latest", "nope"),
    ("identify", "nope"), ("bode", "nope")], ids=" ".join)
def test_every_json_command_says_its_error_as_json_too(args, tmp_path):
    (tmp_path / "r").mkdir()
    res = invoke(*args, "--runs-dir", tmp_path / "r", "--json")
    assert res.exit_code == 2, res.output
    line = one_error(res)
    doc = json.loads(res.stdout)
    assert doc == {"error": {"message": line[len("error: "):], "exit_code": 2}}


def test_validate_says_its_verdict_and_its_error_as_json():
    ok = invoke("validate", OPEN_LOOP_SINE, "duration=2", "--json")
    doc = json.loads(ok.stdout)
    assert ok.exit_code == 0 and doc["valid"] is True and doc["name"] == "ch2_open_loop_sine", ok.output
    assert doc["resolved"]["duration"] == 2.0 and doc["config"] == str(OPEN_LOOP_SINE)
    bad = invoke("validate", OPEN_LOOP_SINE, "durration=1", "--json")
    assert bad.exit_code == 2
    assert json.loads(bad.stdout) == {"error": {"message": one_error(bad)[len("error: "):], "exit_code": 2}}


def test_json_has_no_nan():
    from hydrocli.cli.output import dumps

    text = dumps({"a": float("nan"), "b": [np.float64("inf"), 1.5], "c": np.float32(2)})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": 2.0}


@pytest.mark.slow
def test_stdout_to_a_full_device(tmp_path):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "hydrocli", "params"], stdout=full, stderr=subprocess.PIPE,
                              text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr == "error: cannot write the output: No space left on device\n"


@pytest.mark.slow
def test_a_reader_that_closes_the_pipe_early_is_no_error():
    """``hydroservo params | head -1``: the reader took what it wanted; exit 0, nothing on
    stderr (a pipefail script goes on)."""
    r, w = os.pipe()
    proc = subprocess.Popen([sys.executable, "-m", "hydrocli", "params"], stdout=w, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT)
    os.close(w)
    os.close(r)  # (closed before it writes: its first write meets EPIPE, as under '| head -0')
    assert proc.wait(timeout=120) == 0 and proc.stderr.read() == ""
