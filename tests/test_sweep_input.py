"""What a sweep command does with bad input and where it looks for its runs: a one-line
refusal, and nothing left behind in the runs folder; the nearest runs/ folder as every other
command finds it."""

from __future__ import annotations

import json
import os

import pytest

from conftest import CONFIGS, REDUCED_OPEN_LOOP

CH4 = CONFIGS / "rig_ch4_pressure_tracking.yaml"


@pytest.fixture
def cli():
    from typer.testing import CliRunner

    from hydrocli.cli import app

    runner = CliRunner()
    return lambda *args: runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


@pytest.mark.parametrize("name", ["../../escaped", ".", "..", "bad/name", "", "a b", "x" * 81, "ok\n"])
def test_a_sweep_name_that_is_no_plain_folder_name_is_refused_and_nothing_is_written(cli, tmp_path, name):
    runs = tmp_path / "deep" / "er" / "runs"
    r = cli("sweep", REDUCED_OPEN_LOOP, "duration=0.1", "reference.amplitude=0.5,1.0", "--name", name,
            "--runs-dir", runs)
    assert r.exit_code == 2, r.output
    assert r.stderr.startswith("error: --name: got ") and r.stderr.count("\n") == 1
    assert "letters, digits, '_', '.' and '-'" in r.stderr and "Traceback" not in r.output
    assert not runs.exists() and sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_sweep_file_whose_name_would_be_no_folder_name_asks_for_one(cli, tmp_path):
    f = tmp_path / "my sweep.yaml"
    f.write_text(f"config: {REDUCED_OPEN_LOOP}\nset: [duration=0.1]\ngrid: {{reference.amplitude: [0.5, 1.0]}}\n")
    r = cli("sweep", f, "--runs-dir", tmp_path / "runs", "--dry-run")
    assert r.exit_code == 2 and "its id would be the file's name 'my sweep'" in r.stderr
    assert "set name: in the file or give --name" in r.stderr and not (tmp_path / "runs").exists()
    r = cli("sweep", f, "--runs-dir", tmp_path / "runs", "--dry-run", "--name", "mine")
    assert r.exit_code == 0 and "sweep mine: 2 points" in r.stdout


@pytest.mark.parametrize("axis", ["controller.gains.k3=250,abc", "controller.gains.k3=abc,500",
                                  "controller.gains.k3=-1,500", "duration=3,-1"])
def test_a_new_sweep_refused_for_a_point_leaves_no_folder(cli, runs_dir, axis):
    """The sweep's lock is taken before its first points are validated: a refusal then removes
    the folder it made (it held the lock alone)."""
    r = cli("sweep", CH4, axis, "--name", "refused", "--runs-dir", runs_dir, "-j", "1")
    assert r.exit_code == 2 and r.stderr.startswith("error: override ") and r.stderr.count("\n") == 1, r.output
    assert not runs_dir.exists()  # (neither the sweep's folder nor the runs folder it made for it)


def test_a_refused_point_of_a_stored_sweep_leaves_the_sweep_as_it_was(cli, runs_dir):
    ok = cli("sweep", REDUCED_OPEN_LOOP, "duration=0.1", "reference.amplitude=0.5,1.0", "--name", "kept",
             "--runs-dir", runs_dir, "-j", "1")
    assert ok.exit_code == 0, ok.output
    before = sorted(p.name for p in (runs_dir / "sweeps" / "kept").iterdir())
    r = cli("sweep", REDUCED_OPEN_LOOP, "duration=0.1", "reference.amplitude=0.5,abc", "--name", "kept",
            "--runs-dir", runs_dir, "-j", "1")
    assert r.exit_code == 2
    assert sorted(p.name for p in (runs_dir / "sweeps" / "kept").iterdir()) == before
    assert "kept: 2/2 points done (2 stable)" in cli("sweep", "status", "--runs-dir", runs_dir).stdout


def test_dask_not_installed_is_said_before_anything_is_written(cli, runs_dir, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "distributed" else real(n, *a))
    r = cli("sweep", REDUCED_OPEN_LOOP, "duration=0.1", "reference.amplitude=0.5,1.0", "-e", "dask",
            "--runs-dir", runs_dir)
    assert r.exit_code == 2 and r.stderr.count("\n") == 1, r.output
    assert "Dask is not installed" in r.stderr and "pip install -e '.[sweep]'" in r.stderr
    assert not runs_dir.exists()


def test_a_dask_scheduler_that_cannot_be_reached_leaves_no_sweep(cli, runs_dir, monkeypatch):
    pytest.importorskip("distributed")
    from hydrocli.sweep import executors

    monkeypatch.setattr(executors, "CONNECT_S", 0.5)
    r = cli("sweep", REDUCED_OPEN_LOOP, "duration=0.1", "reference.amplitude=0.5,1.0", "-e", "dask",
            "--scheduler", "tcp://127.0.0.1:1", "--name", "unreached", "--runs-dir", runs_dir)
    assert r.exit_code == 2 and r.stderr.count("\n") == 1, r.output
    assert r.stderr.startswith("error: --scheduler tcp://127.0.0.1:1: cannot connect to the Dask scheduler")
    assert " object at 0x" not in r.stderr
    assert not (runs_dir / "sweeps" / "unreached").exists()


def test_the_sweep_commands_find_the_nearest_runs_folder_as_every_command(cli, tmp_path, monkeypatch):
    (tmp_path / "runs").mkdir()
    (tmp_path / "docs" / "deeper").mkdir(parents=True)
    monkeypatch.delenv("HYDROSERVO_RUNS", raising=False)
    monkeypatch.chdir(tmp_path / "docs" / "deeper")
    r = cli("sweep", REDUCED_OPEN_LOOP, "duration=0.1", "reference.amplitude=0.5,1.0", "--name", "near", "-j", "1")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "runs" / "sweeps" / "near" / "table.csv").is_file()
    assert not (tmp_path / "docs" / "deeper" / "runs").exists()
    assert "near: 2/2 points" in cli("sweep", "status").stdout
    assert json.loads(cli("sweep", "show", "near", "--json").stdout)[0]["verdict"] == "stable"
    monkeypatch.setenv("HYDROSERVO_RUNS", str(tmp_path / "elsewhere"))
    assert "no sweeps in" in cli("sweep", "status").stdout
    assert os.path.basename(os.getcwd()) == "deeper"


def test_a_typo_in_a_shorthand_key_gets_the_closest_setting(cli, runs_dir):
    r = cli("sweep", CH4, "k4x=1000,2000", "--dry-run", "--runs-dir", runs_dir)
    assert r.exit_code == 2 and r.stderr.count("\n") == 1
    assert "k4x: no such setting in the config; did you mean controller.gains.k4?" in r.stderr
    r = cli("sweep", CH4, "zzzq=1,2", "--dry-run", "--runs-dir", runs_dir)
    assert r.exit_code == 2 and "did you mean" not in r.stderr and "allowed top-level keys: " in r.stderr


@pytest.mark.parametrize("body, said", [
    ("grid: {controller.gains.k3: [250, 500]}\nmetrics: [rms_error_pct, nosuch_metric]\n",
     "metrics: 'nosuch_metric' is no metric"),
    ("grid: {controller.gains.k3: [250, 500]}\nplot: {metric: rms_eror_pct}\n",
     "plot.metric: 'rms_eror_pct' is no metric; did you mean rms_error_pct?"),
    ("name: a/b\ngrid: {controller.gains.k3: [250, 500]}\n",
     "name: 'a/b': a sweep's name is a folder's: letters, digits"),
    ("random: {n: 2, axes: {controller.gains.k3: {log_uniform: [100]}}}\n",
     "random.axes.controller.gains.k3.log_uniform: expected [low, high], two numbers"),
    ("random: {n: 2, axes: {controller.gains.k3: {log_unifrom: [100, 500]}}}\n",
     "random.axes.controller.gains.k3.log_unifrom: unknown key; did you mean log_uniform? "
     "(allowed: uniform, log_uniform, integers, choice)"),
    ("grid: {controller.gains.k3: 250}\n",
     "grid.controller.gains.k3: got 250: a list of values, or a grammar string"),
    ("grid: {controller.gains.k3: [250, 500]}\nkeep: everything\n",
     "keep: got 'everything' (allowed: 'all', 'preview' or 'none')"),
    ("gird: {controller.gains.k3: [250, 500]}\n", "gird: unknown key; did you mean grid?"),
])
def test_a_sweep_file_is_checked_whole_before_anything_is_written(cli, tmp_path, runs_dir, body, said):
    f = tmp_path / "s.yaml"
    f.write_text(f"config: {CONFIGS / 'rig_ch4_pressure_tracking.yaml'}\n" + body)
    r = cli("sweep", f, "--runs-dir", runs_dir)
    assert r.exit_code == 2 and said in r.output and "Traceback" not in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1 and not runs_dir.exists()


def test_a_sweep_files_missing_config_is_named_with_its_key_and_where_it_was_looked_for(cli, tmp_path, runs_dir):
    f = tmp_path / "s.yaml"
    f.write_text("config: nothere.yaml\ngrid: {controller.gains.k3: [250, 500]}\n")
    r = cli("sweep", f, "--runs-dir", runs_dir)
    assert r.exit_code == 2 and r.stderr.strip() == (
        f"error: {f}: config: nothere.yaml: no such config file (looked for {tmp_path / 'nothere.yaml'}; a relative "
        "path is from the sweep file's folder)"), r.output
    assert not runs_dir.exists()


def test_a_sweep_of_an_edited_base_config_is_told_to_take_a_new_name(cli, tmp_path, runs_dir):
    """Editing the base config makes every point another experiment with
    the same settings: refused with the reason, with or without --extend (which would put both
    in one table); the same base extended with new points still extends."""
    f = tmp_path / "my.yaml"
    f.write_text((CONFIGS / "rig_ch4_pressure_tracking.yaml").read_text())
    assert cli("sweep", f, "k3=250,500", "duration=0.5", "--name", "ed", "--runs-dir", runs_dir).exit_code == 0
    f.write_text(f.read_text().replace("\nseed: 0", "\nseed: 1"))
    for extra in ([], ["--extend"]):
        r = cli("sweep", f, "k3=250,500", "duration=0.5", "--name", "ed", "--runs-dir", runs_dir, *extra)
        assert r.exit_code == 2 and "its base config my.yaml changed since" in r.output, r.output
    f.write_text(f.read_text().replace("\nseed: 1", "\nseed: 0"))
    r = cli("sweep", f, "k3=250,500,750", "duration=0.5", "--name", "ed", "--runs-dir", runs_dir, "--extend")
    assert r.exit_code == 0 and "ran 1, already had 2" in r.output, r.output


def test_a_sweep_is_named_after_its_config_file_so_an_edited_copy_of_a_preset_is_its_own(cli, tmp_path, runs_dir):
    """The default id is the config file's name: a copy of a preset (which keeps the preset's
    ``name:``) edited and swept is a sweep of its own beside the preset's, not a refusal; a file
    whose name is no sweep id falls back to the config's ``name:``."""
    preset = CONFIGS / "rig_ch4_pressure_tracking.yaml"
    args = ("k3=250,500", "duration=0.5", "--runs-dir", runs_dir)
    assert cli("sweep", preset, *args).exit_code == 0
    f = tmp_path / "my_rig.yaml"
    f.write_text(preset.read_text().replace("\nseed: 0", "\nseed: 1"))
    r = cli("sweep", f, *args)
    assert r.exit_code == 0 and "sweep my_rig: done; 2 points" in r.output, r.output
    odd = tmp_path / "my rig.yaml"
    odd.write_text(f.read_text().replace("\nseed: 1", "\nseed: 2"))
    r = cli("sweep", odd, *args)
    assert r.exit_code == 2 and "--name" in r.output, r.output  # (the preset's sweep, another base: told why)
    assert sorted(p.name for p in (runs_dir / "sweeps").iterdir()) == ["my_rig", "rig_ch4_pressure_tracking"]


def test_a_keep_that_the_stored_points_did_not_have_is_noted(cli, runs_dir):
    args = ("sweep", CONFIGS / "rig_ch4_pressure_tracking.yaml", "k3=250,500", "duration=0.5", "--name", "kp",
            "--runs-dir", runs_dir)
    assert cli(*args).exit_code == 0
    r = cli(*args, "--keep", "all")
    assert r.exit_code == 0 and "ran 0, already had 2" in r.output
    assert "note: 2 stored point(s) kept less than --keep all" in r.output and "sweep regenerate kp POINT" in r.output
    assert "note:" not in cli(*args, "--keep", "none").output


@pytest.mark.parametrize("value", ["range(100:500:100)", "range(100,)", "rang(1,3)"])
def test_a_bad_sweep_function_is_taught_the_grammar(cli, runs_dir, value):
    r = cli("sweep", CONFIGS / "rig_ch4_pressure_tracking.yaml", f"k3={value}", "--runs-dir", runs_dir)
    assert r.exit_code == 2 and "range(start,stop[,step]) (stop excluded) or choice(a,b,...)" in r.output
    assert not runs_dir.exists()


def test_the_runs_folder_may_be_given_before_the_command(cli, tmp_path, monkeypatch):
    """``hydroservo --runs-dir DIR sweep ...`` (and any command): as $HYDROSERVO_RUNS, a
    command's own --runs-dir winning."""
    monkeypatch.setenv("HYDROSERVO_RUNS", "")  # (unset, as a shell's empty variable; restored after the test)
    monkeypatch.chdir(tmp_path)
    here = tmp_path / "here"
    r = cli("--runs-dir", here, "sweep", CONFIGS / "rig_ch4_pressure_tracking.yaml", "k3=250,500", "duration=0.5",
            "--name", "rd")
    assert r.exit_code == 0 and (here / "sweeps" / "rd" / "table.csv").is_file(), r.output
    assert "rd: 2/2 points done" in cli("--runs-dir", here, "sweep", "status").stdout
    assert "no sweeps" in cli("--runs-dir", here, "sweep", "status", "--runs-dir", tmp_path / "other").stdout


def test_the_runs_folder_may_be_given_to_the_sweep_group_before_its_command(cli, tmp_path):
    here = tmp_path / "here"
    assert cli("sweep", "--runs-dir", here, CONFIGS / "rig_ch4_pressure_tracking.yaml", "k3=250,500", "duration=0.5",
               "--name", "g").exit_code == 0
    assert "g: 2/2 points done" in cli("sweep", "--runs-dir", here, "status").stdout
    assert "g: 2/2 points done" in cli("sweep", f"--runs-dir={here}", "status", "g").stdout
    assert cli("sweep", "--runs-dir", here, "show", "g", "-c", "k3").stdout.splitlines()[1].strip() == "250"


def test_a_misspelt_sweep_command_is_named_as_one(cli, runs_dir):
    r = cli("sweep", "stauts", "--runs-dir", runs_dir)
    assert r.exit_code == 2 and "did you mean 'hydroservo sweep status'?" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1 and not runs_dir.exists()


def test_a_shipped_sweep_file_is_found_by_its_name_from_any_folder(cli, runs_dir, tmp_path, monkeypatch):
    """``hydroservo sweep ch4_rate_estimator`` outside the checkout runs the shipped
    sweeps/ch4_rate_estimator.yaml (as a preset's name runs its config); a misspelt one is told
    the name meant."""
    monkeypatch.chdir(tmp_path)
    r = cli("sweep", "ch4_rate_estimator", "duration=0.2", "metrics.settle_time=0", "--runs-dir", runs_dir)
    assert r.exit_code in (0, 3) and "sweep ch4_rate_estimator: done; 15 points" in r.output, r.output
    r = cli("sweep", "ch4_rate_estimatr", "--runs-dir", runs_dir)
    assert r.exit_code == 2 and "did you mean ch4_rate_estimator (sweeps/ch4_rate_estimator.yaml)?" in r.output


@pytest.mark.parametrize("args", [("list",), ("sweep", "status"), ("show", "latest")])
def test_a_runs_folder_that_is_a_file_is_refused_by_every_command(cli, tmp_path, args):
    f = tmp_path / "notes.txt"
    f.write_text("not a runs folder\n")
    r = cli(*args, "--runs-dir", f)
    assert r.exit_code == 2 and f"--runs-dir {f}: not a directory" in r.output, r.output
