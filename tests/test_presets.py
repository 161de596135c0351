"""Presets by name, ``hydroservo presets``, ``latest`` as a run id, and the API's unknown sweep."""

from __future__ import annotations

import shutil

import pytest
from typer.testing import CliRunner

from conftest import ROOT
from hydrocli.core import presets
from hydrocli.cli import app
from hydrocli import storage

SHIPPED = sorted(p.stem for p in (ROOT / "configs").glob("*.yaml"))


def test_a_bare_name_finds_the_nearest_configs_folder(tmp_path, monkeypatch):
    (tmp_path / "configs").mkdir()
    mine = tmp_path / "configs" / "ch2_open_loop_sine.yaml"
    mine.write_text("name: mine\n")
    sub = tmp_path / "a" / "b"
    sub.mkdir(parents=True)
    assert presets.resolve("ch2_open_loop_sine", cwd=sub).resolve() == mine.resolve()
    assert presets.resolve("ch2_open_loop_sine.yaml", cwd=sub).resolve() == mine.resolve()
    # a name the nearest folder lacks comes from the package's shipped presets
    assert presets.resolve("sim_ch4_k3_2000", cwd=sub).resolve() == (ROOT / "configs" / "sim_ch4_k3_2000.yaml").resolve()


def test_a_path_that_exists_wins_over_a_preset(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "ch2_open_loop_sine").write_text("name: here\n")
    assert presets.resolve("ch2_open_loop_sine") == presets.Path("ch2_open_loop_sine")


def test_an_unknown_name_suggests_the_closest_presets(tmp_path):
    with pytest.raises(presets.PresetError) as err:
        presets.resolve("ch2_open_loop_sinus", cwd=tmp_path)
    msg = str(err.value)
    assert "\n" not in msg and "did you mean ch2_open_loop_sine" in msg and "hydroservo presets" in msg
    with pytest.raises(presets.PresetError, match="no such config file$"):
        presets.resolve(str(tmp_path / "nothing_like_any.yaml"), cwd=tmp_path)


def test_a_sweep_given_to_run_is_named_a_sweep_and_a_path_is_not_answered_with_presets(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["run", "ch4_k3_k4_map", "--runs-dir", str(tmp_path / "runs")])
    assert res.exit_code == 2 and res.stderr.strip() == (
        f"error: ch4_k3_k4_map: a sweep of that name ({ROOT / 'sweeps' / 'ch4_k3_k4_map.yaml'}), not an experiment "
        "config: run its points with hydroservo sweep ch4_k3_k4_map"), res.output
    sweep = ROOT / "sweeps" / "ch4_k3_k4_map.yaml"
    res = CliRunner().invoke(app, ["validate", str(sweep)])
    assert res.exit_code == 2 and res.stderr.strip() == (
        f"error: {sweep}: a sweep file (config: at its top), not an experiment config: run its points with "
        f"hydroservo sweep {sweep}"), res.output
    res = CliRunner().invoke(app, ["run", "nope_dir/x.yaml", "--runs-dir", str(tmp_path / "runs")])
    assert res.exit_code == 2 and res.stderr.strip() == "error: nope_dir/x.yaml: no such config file (no folder nope_dir)"
    with pytest.raises(presets.PresetError, match="^x.yaml: no such config file$"):  # (no preset holds an 'x')
        presets.resolve("x.yaml", cwd=tmp_path)
    assert not (tmp_path / "runs").exists()


def test_run_and_validate_take_a_preset_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["validate", "reduced_open_loop", "duration=1"])
    assert res.exit_code == 0 and "reduced_open_loop.yaml: ok" in res.stdout, res.output
    res = CliRunner().invoke(app, ["run", "reduced_open_loop", "duration=0.5", "--runs-dir", str(tmp_path / "runs")])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["run", "reduced_open_loo", "--runs-dir", str(tmp_path / "runs")])
    assert res.exit_code == 2 and "did you mean reduced_open_loop" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_presets_lists_every_shipped_preset_with_its_description(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["presets"])
    assert res.exit_code == 0, res.output
    lines = res.stdout.strip().splitlines()
    listed = [ln.split()[0] for ln in lines[:-1]]
    assert listed == SHIPPED
    assert "Open loop, 1 V 1 Hz sine" in next(ln for ln in lines if ln.startswith("ch2_open_loop_sine "))
    assert all(len(ln.split(None, 1)) == 2 for ln in lines[:-1])  # every one has a description
    res = CliRunner().invoke(app, ["presets", "--json"])
    import json

    doc = json.loads(res.stdout)
    assert sorted(doc) == SHIPPED and all(v["description"] for v in doc.values())


def test_presets_lists_a_local_folder_first(tmp_path, monkeypatch):
    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    (tmp_path / "configs" / "zz_mine.yaml").write_text("name: zz_mine\ndescription: my own\n")
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["presets"])
    assert "zz_mine" in res.stdout and "my own" in res.stdout


def test_latest_is_the_newest_run(tmp_path):
    for rid in ("20261201T000000000Z_a", "20261203T000000000Z_c", "20261202T000000000Z_b"):
        (tmp_path / rid).mkdir()
        (tmp_path / rid / "run.h5").write_bytes(b"")
    for other in ("sweeps", "overlays", "analyze", "zz_not_a_run"):  # folders that hold no run
        (tmp_path / other).mkdir()
    assert storage.find_dir(tmp_path, "latest").name == "20261203T000000000Z_c"
    with pytest.raises(storage.StoreError, match="no runs in .* yet"):
        storage.find_dir(tmp_path / "empty", "latest")


def test_plot_latest_and_show_latest(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runs = str(tmp_path / "runs")
    res = CliRunner().invoke(app, ["run", "reduced_open_loop", "duration=0.5", "--runs-dir", runs])
    assert res.exit_code == 0, res.output
    rid = res.stdout.split()[1]
    res = CliRunner().invoke(app, ["show", "latest", "--runs-dir", runs])
    assert res.exit_code == 0 and rid in res.stdout, res.output
    res = CliRunner().invoke(app, ["plot", "latest", "--runs-dir", runs])
    assert res.exit_code == 0, res.output
    pngs = res.stdout.split()
    assert pngs and all(p.endswith(".png") and rid in p and presets.Path(p).is_file() for p in pngs)


def test_load_runs_of_an_unknown_sweep_is_an_error(tmp_path):
    from hydrocli import api

    (tmp_path / "sweeps" / "known_one").mkdir(parents=True)
    with pytest.raises(api.SweepError) as err:
        api.load_runs(tmp_path, sweep="stale_name")
    assert "stale_name" in str(err.value) and "\n" not in str(err.value)
