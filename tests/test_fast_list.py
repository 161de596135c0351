"""``hydroservo list`` answers from the runs index without numpy or h5py (issue 8: list under
0.3 s whole-process), and falls back to reading the run files (h5py) for stale or missing
entries; its output is the same either way.  The speed itself: benchmarks/bench_startup.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import CONFIGS, OPEN_LOOP_SINE, ROOT
from hydrocli.judge import metric_names, metrics
from hydrocli.cli import output
from hydrocli import storage
from hydrocli.storage import entries, index, readers
from hydrocli.backends import timing_metrics
from hydrocli.cli import app

HEAVY = ("numpy", "h5py", "yaml", "numba", "scipy", "matplotlib",
         "hydra", "omegaconf", "antlr4")  # (hydra-core: loaded only to parse overrides)

LISTS = [("list",), ("list", "-n", "2"), ("list", "--json"), ("list", "--where", "position_p2p>0", "--sort",
                                                                  "-position_p2p"),
         ("list", "--where", "name=sim_ch6_*", "--json"), ("list", "--sort", "name", "-n", "3")]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=True)


def child(*args) -> tuple[str, set[str]]:
    """stdout of ``python -m hydrocli ARGS`` in a fresh process, and the modules it imported
    (from ``-X importtime``: every module, however deep)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "hydrocli", *map(str, args)],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    mods = {line.split("|")[-1].strip() for line in proc.stderr.splitlines() if line.startswith("import time:")}
    assert "hydrocli.cli" in mods  # the parse worked: the check below is not vacuous
    return proc.stdout, {m.split(".")[0] for m in mods}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("fast_list") / "runs"
    for cfg in (OPEN_LOOP_SINE, CONFIGS / "sim_ch6_force_tracking_1hz.yaml", OPEN_LOOP_SINE):
        res = invoke("run", cfg, "duration=0.2", "metrics.settle_time=0", "--runs-dir", root)
        assert res.exit_code == 0, res.output
    assert invoke("tag", storage.run_dirs(root)[-1].name, "who=me", "--runs-dir", root).exit_code == 0
    return root


@pytest.mark.slow
def test_a_fresh_index_lists_without_numpy_or_h5py(runs):
    """Every form of list (plain, -n, --json, --where, --sort), in a fresh process, imports
    none of the heavy packages once the index is fresh, and prints what the in-process CLI prints."""
    invoke("list", "--runs-dir", runs)  # (re)builds the index
    for args in LISTS:
        want = invoke(*args, "--runs-dir", runs)
        assert want.exit_code == 0, want.output
        got, mods = child(*args, "--runs-dir", runs)
        assert got == want.stdout, args
        assert not mods & set(HEAVY), (args, sorted(mods & set(HEAVY)))
    plain = child("list", "--runs-dir", runs)[0]
    assert plain.count("complete") == 3 and "[who=me]" in plain and "force_rms_error_pct=" in plain
    assert len(json.loads(child("list", "--json", "--runs-dir", runs)[0])["runs"]) == 3


@pytest.mark.slow
def test_help_imports_no_numpy():
    out, mods = child("--help")
    assert "Usage" in out and not mods & set(HEAVY)


@pytest.mark.slow
def test_show_of_a_vouched_run_needs_neither_yaml_nor_the_forked_readers(runs):
    """``show`` reads the run with h5py; when the index vouches for it, the entries side of
    the store (yaml, multiprocessing: hydrocli.storage.entries) is not loaded."""
    invoke("list", "--runs-dir", runs)  # (re)builds the index
    run_id = storage.run_dirs(runs)[0].name
    out, mods = child("show", run_id, "--runs-dir", runs)
    assert run_id in out.splitlines()[0]
    assert "h5py" in mods and not mods & {"yaml", "multiprocessing"}, sorted(mods & {"yaml", "multiprocessing"})


@pytest.mark.slow
def test_stale_or_missing_entries_are_read_from_the_files(runs):
    """A changed run (its sidecar: new mtime and size) and a deleted index fall back to h5py,
    and the output is what a fresh read of every file gives."""
    invoke("list", "--runs-dir", runs)
    newest = storage.run_dirs(runs)[0]
    storage.update_meta(newest, {"fresh": "no"})
    out, mods = child("list", "--runs-dir", runs)
    assert "h5py" in mods and "[fresh=no]" in out.splitlines()[1]
    assert "h5py" not in child("list", "--runs-dir", runs)[1]  # the index caught up
    (runs / storage.INDEX).unlink()
    out2, mods2 = child("list", "--runs-dir", runs)
    assert "h5py" in mods2 and out2 == out
    # -n reads only the newest entries it shows; a stale one beyond them stays unread
    storage.update_meta(storage.run_dirs(runs)[-1], {"fresh": "old"})
    assert "h5py" not in child("list", "-n", "2", "--runs-dir", runs)[1]
    assert "[fresh=old]" in child("list", "--runs-dir", runs)[0]
    storage.update_meta(newest, {"fresh": None})


def test_the_store_face_loads_h5py_only_for_the_names_that_need_it():
    """``import hydrocli.storage`` (the face) imports none of the heavy packages; each of its
    deferred names is its module's own, and asking for one loads that module."""
    code = ("import sys, hydrocli.storage as s; heavy = [m for m in ('numpy', 'h5py', 'yaml') if m in sys.modules]; "
            "s.FILENAME, s.list_runs, s.find_dir, s.update_meta; "
            "print(heavy, [m for m in ('numpy', 'h5py', 'yaml') if m in sys.modules]); "
            "s.load_signals; print('h5py' in sys.modules)")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT,
                         timeout=60).stdout.split("\n")
    assert out[:2] == ["[] []", "True"], out
    for name, loader in storage._DEFERRED.items():
        assert getattr(storage, name) is getattr(loader(), name), name
    assert set(storage._DEFERRED) <= set(storage.__all__) and set(dir(storage)) >= set(storage.__all__)


def test_key_metrics_table_is_what_the_metrics_produce():
    """The light table of list's metrics is hydrocli.judge.metrics' own, and every name in it is a
    metric the metrics modules produce, with the units the table says."""
    assert metrics.KEY_METRICS is metric_names.KEY_METRICS
    res = invoke("run", CONFIGS / "sim_ch6_force_tracking_1hz.yaml", "duration=0.3", "metrics.settle_time=0",
                 "--json")
    assert res.exit_code == 0, res.output
    produced = {k: v["units"] for k, v in json.loads(res.stdout)["metrics"].items()}
    n = 200
    late = np.linspace(0.0, 2e-3, n)
    cfg = SimpleNamespace(T=1e-3, backend=SimpleNamespace(timing=None))
    produced.update({k: u for k, (_, u) in timing_metrics.timing({"tick_lateness": late, "tick_compute": late / 2},
                                                                 np.ones(n, bool), cfg).items()})
    assert {k: produced.get(k) for k in metric_names.KEY_METRICS} == metric_names.KEY_METRICS


def test_clean_still_converts_numpy_values():
    doc = {"a": np.float64(1.5), "b": np.arange(3), "c": [np.int64(2), float("nan")], "d": np.bool_(True)}
    assert output.dumps(doc) == '{"a": 1.5, "b": [0, 1, 2], "c": [2, null], "d": true}'


@pytest.mark.slow
def test_a_run_puts_its_own_entry_in_the_index(tmp_path):
    """``hydroservo run`` (and ``rerun``) record the run in the index as they finish, so the very
    next ``list`` needs no h5py, and prints what a list that reads the file prints."""
    root = tmp_path / "runs"
    res = invoke("run", OPEN_LOOP_SINE, "duration=0.2", "--runs-dir", root, "--json")
    assert res.exit_code == 0, res.output
    rid = json.loads(res.stdout)["run_id"]
    out, mods = child("list", "--runs-dir", root)
    assert not mods & {"h5py", "numpy"} and rid in out
    res = invoke("rerun", rid, "--runs-dir", root, "--json")
    assert res.exit_code == 0, res.output
    out, mods = child("list", "--runs-dir", root)
    assert not mods & {"h5py", "numpy"} and json.loads(res.stdout)["run_id"] in out
    (root / storage.INDEX).unlink()  # read from the files instead: the same rows
    assert invoke("list", "--runs-dir", root).stdout == out


@pytest.mark.parametrize("name", ["ch2_open_loop_sine", "rig_ch6_force_tracking_1hz", "reduced_backstepping"])
def test_the_entry_a_run_records_is_the_one_its_file_gives(tmp_path, name, monkeypatch):
    """``storage.record`` makes the entry from what the writer has just stored (no read-back):
    it equals, field by field, the entry ``list`` makes from the file."""
    from conftest import short
    from hydrocli.run import runner

    out = runner.execute(short(CONFIGS / f"{name}.yaml", 0.3, "metrics.settle_time=0"), tmp_path)
    with monkeypatch.context() as m:
        m.setattr(readers, "read_file", lambda *a, **k: 1 / 0)  # the file is not read
        storage.record(out.path.parent, out.attrs, out.metrics, out.params)
    recorded = index.load(tmp_path)[out.run_id]
    assert recorded["stamp"] == index.stamp(out.path.parent)
    assert recorded["entry"] == json.loads(json.dumps(entries.entry(out.path.parent).as_json()))


@pytest.mark.parametrize("preset", sorted(p.name for p in CONFIGS.glob("*.yaml")))
def test_every_metric_a_preset_has_is_one_a_sweep_file_may_name(preset, tmp_path):
    """``ALL_METRICS`` (what a sweep file's ``metrics:`` is checked against, without numpy) holds
    every metric of every shipped preset (a rig's run on the sim backend, its timing metrics from
    a paced run's signals), and its state names are the metrics' own."""
    from hydrocli.config import load_config
    from hydrocli.run import runner

    assert metric_names.STATE_NAMES == tuple(n for n, _ in metrics.STATES)
    cfg = load_config(CONFIGS / preset, ["duration=1", "metrics.settle_time=0.2"])
    if type(cfg.backend).__name__ != "SimBackendConfig":
        cfg = load_config(CONFIGS / preset, ["duration=1", "metrics.settle_time=0.2", "backend=sim"])
    out = runner.execute(cfg, tmp_path, keep=lambda attrs: False)
    assert set(out.metrics) <= metric_names.ALL_METRICS, sorted(set(out.metrics) - metric_names.ALL_METRICS)
    n = 200
    late = np.linspace(0.0, 2e-3, n)
    paced = SimpleNamespace(T=1e-3, backend=SimpleNamespace(timing=None))
    assert set(timing_metrics.timing({"tick_lateness": late, "tick_compute": late / 2}, np.ones(n, bool),
                                     paced)) <= metric_names.ALL_METRICS


def test_a_list_cut_short_by_n_says_so(runs):
    newest = invoke("list", "-n", "2", "--runs-dir", runs)
    assert newest.exit_code == 0 and newest.output.splitlines()[-1] == "(1 older run not shown: -n 3 lists them all)", \
        newest.output
    assert len(newest.output.splitlines()) == 4  # (the header, two runs, the note)
    every = invoke("list", "-n", "3", "--runs-dir", runs)
    assert "not shown" not in every.output and len(every.output.splitlines()) == 4, every.output
    matched = invoke("list", "--where", "name=ch2_*", "-n", "1", "--runs-dir", runs)
    assert matched.output.splitlines()[-1] == "(1 more match: -n 2 lists them all)", matched.output
    assert json.loads(invoke("list", "-n", "2", "--json", "--runs-dir", runs).output)["truncated"] is True
    assert json.loads(invoke("list", "--json", "--runs-dir", runs).output)["truncated"] is False


def test_a_word_that_matches_no_run_is_answered_with_the_words_its_field_takes(runs):
    out = invoke("list", "--where", "name=ch2_open_loop_sin", "--runs-dir", runs).output
    assert out.strip() == (f"no run in {runs}/ matches name=ch2_open_loop_sin (did you mean name=ch2_open_loop_sine? "
                           "name is ch2_open_loop_sine or sim_ch6_force_tracking_1hz in these runs)"), out
    out = invoke("list", "--where", "status=done", "--runs-dir", runs).output
    assert out.strip().endswith("(status is complete in these runs)"), out


def test_a_bare_number_that_keeps_every_run_is_said_to_be_si(runs):
    out = invoke("list", "--where", "load_pressure_max>40", "--runs-dir", runs).output
    assert out.splitlines()[-1] == ("(every run matches: load_pressure_max>40: a number without a unit is SI, "
                                    "40 Pa; write 40bar for bar)"), out
    assert "every run matches" not in invoke("list", "--where", "load_pressure_max>40bar", "--runs-dir", runs).output
