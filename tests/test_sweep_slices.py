"""A sweep of more settings than a map has: what each point ran with, slices of it, its status.

The table shows the value a point ran with for a swept setting it does not set itself (an
explicit point, a random axis); ``sweep plot --where`` (a sweep file's ``plot.where``) draws
a slice; ``sweep status`` counts interrupted points as left to run; ``sweep show`` gives a
reason only where a point is not stable; the docs' own sweep-file example runs as written.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from conftest import CONFIGS

ROOT = Path(__file__).resolve().parents[1]
TRACKING = CONFIGS / "rig_ch4_pressure_tracking.yaml"


@pytest.fixture
def cli():
    from typer.testing import CliRunner

    from hydrocli.cli import app

    runner = CliRunner()
    return lambda *args: runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def _sweep_file(tmp_path: Path, body: str) -> Path:
    f = tmp_path / "s.yaml"
    f.write_text(f"config: {TRACKING}\nset: [duration=0.5]\n" + body)
    return f


def test_a_point_that_does_not_set_a_swept_setting_shows_what_it_ran_with(cli, runs_dir, tmp_path):
    f = _sweep_file(tmp_path, "name: mixed\ngrid: {controller.gains.k4: [1000, 2000]}\n"
                              "random: {n: 2, seed: 1, axes: {controller.gains.k3: {log_uniform: [100, 5000]}}}\n"
                              "points:\n  - {controller.velocity.estimator: 'true'}\n")
    assert cli("sweep", f, "--runs-dir", runs_dir).exit_code == 0
    rows = json.loads(cli("sweep", "show", "mixed", "--runs-dir", runs_dir, "--json").stdout)
    got = [(r["controller.gains.k3"], r["controller.gains.k4"], r["controller.velocity.estimator"]) for r in rows]
    # the grid's points and the explicit one ran with the base's k3 (500), the random ones with the
    # base's k4 (1000), and all but the explicit one with the base's estimator (whose median the
    # estimator's switch dropped for the explicit one)
    assert got[:3] == [(500, 1000, "lpd"), (500, 2000, "lpd"), (500, 1000, "true")], got
    assert [g[1:] for g in got[3:]] == [(1000, "lpd"), (1000, "lpd")] and all(100 < g[0] < 5000 and g[0] != 500
                                                                               for g in got[3:]), got
    # the map of k4 against k3 has no row "None" and no made-up missing cell
    out = cli("sweep", "plot", "mixed", "--runs-dir", runs_dir, "--x", "k4", "--y", "k3", "--where", "estimator=lpd")
    assert out.exit_code == 0, out.output


def test_a_sweep_of_three_settings_is_plotted_as_a_slice(cli, runs_dir):
    assert cli("sweep", TRACKING, "k3=250,500", "k4=1000,2000", "rate=500,1000", "duration=0.5", "--name", "three",
               "--runs-dir", runs_dir).exit_code == 0
    refused = cli("sweep", "plot", "three", "--runs-dir", runs_dir)
    assert refused.exit_code == 2
    assert "rate also varies" in refused.output and "--where rate=VALUE (its values: 500, 1000)" in refused.output
    ok = cli("sweep", "plot", "three", "--runs-dir", runs_dir, "--where", "rate=500")
    assert ok.exit_code == 0 and ok.stdout.strip().endswith("rms_error_pct_rate=500.png")
    assert Path(ok.stdout.strip()).stat().st_size > 10_000
    curves = cli("sweep", "plot", "three", "--runs-dir", runs_dir, "--x", "k4", "--curves", "-w", "k3=250",
                 "-w", "rate=1000")
    assert curves.exit_code == 0 and curves.stdout.strip().endswith("rms_error_pct_curves_x=k4_k3=250_rate=1000.png")
    for args, said in ((["--where", "rate=700"], "no point of sweep three has it (its values: 500, 1000)"),
                       (["--where", "nope=1"], "'nope': not a swept setting"),
                       (["--where", "rate"], "expected KEY=VALUE"),
                       (["--x", "gains"], "'gains': not a swept setting"),
                       (["-w", "k3=250", "-w", "k4=1000", "-w", "rate=500"],
                        "--where holds every swept setting (controller.gains.k3, controller.gains.k4, rate): one point"),
                       (["--x", "k3", "-w", "k3=250", "-w", "rate=500"], "--x: k3 is held at one value by --where")):
        r = cli("sweep", "plot", "three", "--runs-dir", runs_dir, *args)
        assert r.exit_code == 2 and said in r.output and "Traceback" not in r.output, (args, r.output)


def test_a_slice_is_the_points_that_have_its_values(runs_dir):
    """The slice's cells are the sweep's own points at those values, and its title says which."""
    from hydrocli.sweep import maps
    from hydrocli.sweep import table as _table
    from hydrocli.sweep.run import find

    from hydrocli import api

    api.sweep(TRACKING, ["k3=250,500", "rate=500,1000", "duration=0.5"], name="two", runs_dir=runs_dir)
    sd = find(runs_dir, "two")
    doc = sd.read_spec()
    t = _table.build(sd, doc, sd.rows())
    part, fixed = maps.where(t, doc, ["rate=1000"])
    assert fixed == {"rate"} and [r["point"] for r in part.rows] == [r["point"] for r in t.rows if r["rate"] == 1000]
    fig = maps.figure(part, doc, fixed=fixed)
    assert "two, rate = 1000 Hz" in fig.axes[0].get_title()
    assert maps.where(t, doc, {"rate": 500})[0].rows == [r for r in t.rows if r["rate"] == 500]


def test_status_counts_interrupted_points_as_left_to_run(cli, runs_dir):
    from hydrocli.sweep.manifest import SweepDir

    assert cli("sweep", TRACKING, "k3=250,500,750", "duration=0.5", "--name", "st", "--runs-dir", runs_dir).exit_code == 0
    sd = SweepDir(runs_dir.resolve(), "st")
    rows = sd.rows()
    key = sorted(rows)[0]
    sd.append({"key": key, "state": "interrupted", "class": "interrupted", "reason": "Ctrl-C"})
    out = cli("sweep", "status", "st", "--runs-dir", runs_dir).stdout
    assert "st: 2/3 points done" in out and "1 interrupted" in out
    assert "1 to run: the sweep's command again resumes it" in out
    assert json.loads(cli("sweep", "status", "st", "--runs-dir", runs_dir, "--json").stdout)["done"] == 2


def test_status_says_when_the_sweep_last_had_a_result(cli, runs_dir):
    """``updated`` is the later of the definition's last write and the last result's time (a
    sweep writes its definition when it starts, its rows as they come)."""
    from hydrocli.sweep.manifest import SweepDir

    assert cli("sweep", TRACKING, "k3=250,500", "duration=0.5", "--name", "up", "--runs-dir", runs_dir).exit_code == 0
    sd = SweepDir(runs_dir.resolve(), "up")
    key = sorted(sd.rows())[0]
    sd.append({**sd.rows()[key], "finished": "2099-01-02T03:04:05.678Z"})
    got = json.loads(cli("sweep", "status", "up", "--runs-dir", runs_dir, "--json").stdout)
    assert got["updated"] == "2099-01-02T03:04:05Z"
    assert "updated 2099-01-02T03:04:05Z" in cli("sweep", "status", "up", "--runs-dir", runs_dir).stdout


def test_show_gives_a_reason_only_where_a_point_is_not_stable(cli, runs_dir):
    assert cli("sweep", TRACKING, "k4=1000,5000", "duration=1", "--name", "why", "--runs-dir",
               runs_dir).exit_code == 0
    rows = json.loads(cli("sweep", "show", "why", "--runs-dir", runs_dir, "--json").stdout)
    assert {r["verdict"] for r in rows} > {"stable"}, rows  # (k4 = 5000 is not stable at this rate)
    lines = cli("sweep", "show", "why", "--runs-dir", runs_dir).stdout.splitlines()
    head, body = lines[0], lines[1:1 + len(rows)]
    assert head.rstrip().endswith("reason")
    for line, r in zip(body, rows):
        assert (line.rstrip().endswith(" -") or "no limit reached" not in line) if r["verdict"] == "stable" \
            else len(line) > len(head)
    assert re.match(r"\(\d+ more columns: \w+", lines[-1])
    explicit = cli("sweep", "show", "why", "--runs-dir", runs_dir, "-c", "k4,reason").stdout
    assert "no limit reached" in explicit  # (asked for: every point's)


@pytest.mark.slow
def test_the_docs_sweep_file_example_runs_and_plots_as_written(cli, tmp_path):
    text = (ROOT / "docs" / "sweeps.md").read_text()
    block = re.search(r"\*\*Sweep files\*\*.*?```yaml\n(.*?)```", text, re.S).group(1)
    (tmp_path / "sweeps").mkdir()
    (tmp_path / "configs").symlink_to(CONFIGS)
    f = tmp_path / "sweeps" / "my_sweep.yaml"
    f.write_text(block)
    runs = tmp_path / "runs"
    r = cli("sweep", f, "--runs-dir", runs)
    assert r.exit_code == 0, r.output
    p = cli("sweep", "plot", "my_sweep", "--runs-dir", runs)
    assert p.exit_code == 0 and p.stdout.strip().endswith("rms_error_pct_k3=500_k4=1000.png"), p.output


def test_a_random_points_value_as_printed_names_it(cli, runs_dir, tmp_path):
    """``--where k3=740.576`` and ``regenerate NAME k3=740.6``: a drawn value as show and the
    figures print it (an exact value wins where one exists)."""
    f = _sweep_file(tmp_path, "name: rnd\nrandom: {n: 2, seed: 1, axes: {controller.gains.k3: {log_uniform: [100, 5000]}}}\n"
                              "grid: {controller.gains.k4: [1000, 2000]}\n")
    assert cli("sweep", f, "--runs-dir", runs_dir).exit_code == 0
    rows = json.loads(cli("sweep", "show", "rnd", "--runs-dir", runs_dir, "--json").stdout)
    drawn = sorted({r["controller.gains.k3"] for r in rows} - {500})[0]
    shown = f"{drawn:.4g}"
    assert shown != repr(drawn)
    r = cli("sweep", "plot", "rnd", "--runs-dir", runs_dir, "--where", f"k3={shown}", "--x", "k4", "--curves")
    assert r.exit_code == 0, r.output
    g = cli("sweep", "regenerate", "rnd", f"k3={shown}", "k4=1000", "--runs-dir", runs_dir, "--json")
    assert g.exit_code == 0 and json.loads(g.stdout)["equal"], g.output


def test_a_true_that_the_config_reads_as_text_shows_as_the_text(cli, runs_dir):
    """``estimator=lpd,observer,true``: Hydra reads true as a boolean; the config, and so the
    table, the figures and regenerate, have the estimator's text."""
    assert cli("sweep", TRACKING, "controller.velocity.estimator=lpd,true", "duration=0.5", "--name", "est",
               "--runs-dir", runs_dir).exit_code == 0
    rows = json.loads(cli("sweep", "show", "est", "--runs-dir", runs_dir, "--json").stdout)
    assert [r["controller.velocity.estimator"] for r in rows] == ["lpd", "true"]
    assert cli("sweep", "regenerate", "est", "estimator=true", "--runs-dir", runs_dir).exit_code == 0


def test_a_plot_where_of_a_sweep_file_is_checked_with_it(cli, runs_dir, tmp_path):
    f = _sweep_file(tmp_path, "name: pw\ngrid: {controller.gains.k3: [250, 500]}\nplot: {where: {k4: 1000}}\n")
    r = cli("sweep", f, "--runs-dir", runs_dir)
    assert r.exit_code == 2 and "plot.where: controller.gains.k4 is not a setting this sweep varies (it varies: " \
                                 "controller.gains.k3)" in r.output, r.output
    assert not runs_dir.exists()


@pytest.mark.parametrize("draw", ["uniform: [5000, 100]", "log_uniform: [5000, 100]", "integers: [3, 3]"])
def test_a_draws_range_must_rise(cli, runs_dir, tmp_path, draw):
    f = _sweep_file(tmp_path, "random: {n: 2, seed: 1, axes: {controller.gains.k3: {%s}}}\n" % draw)
    r = cli("sweep", f, "--runs-dir", runs_dir)
    assert r.exit_code == 2 and "[low, high] with low < high" in r.output and "Traceback" not in r.output, r.output


def test_a_swept_parameter_file_that_changes_changes_its_points(cli, runs_dir, tmp_path):
    """The points of a sweep over parameter files are keyed by the files' values: an edited file
    is a changed definition, never the stored results again."""
    for n in ("a", "b"):
        (tmp_path / f"{n}.yaml").write_text(f"plant:\n  params: {{m: {30 if n == 'a' else 35}}}\n")
    args = ("sweep", TRACKING, f"plant.params.file={tmp_path / 'a.yaml'},{tmp_path / 'b.yaml'}", "duration=0.5",
            "--name", "pf", "--runs-dir", runs_dir)
    assert cli(*args).exit_code == 0
    assert "ran 0, already had 2" in cli(*args).output
    (tmp_path / "a.yaml").write_text("plant:\n  params: {m: 40}\n")
    r = cli(*args)
    assert r.exit_code == 2 and "the definition changed since it was started (1 new point, 1 stored point not " \
                                 "in it)" in r.output, r.output
    rows = json.loads(cli("sweep", "show", "pf", "--runs-dir", runs_dir, "--json").stdout)
    assert [Path(r["plant.params.file"]).name for r in rows] == ["a.yaml", "b.yaml"]


def test_a_files_path_in_a_sweep_file_is_read_from_its_folder(cli, tmp_path, monkeypatch):
    """``grid: {plant.params.file: [a.yaml, b.yaml]}`` and ``set: [plant.params.file=a.yaml]`` are
    the sweep file's neighbours, whatever the working directory (as ``config:`` is), so the
    same sweep resumes from anywhere; on the command line such a path is the shell's."""
    (tmp_path / "sub").mkdir()
    (tmp_path / "elsewhere").mkdir()
    for n, m in (("a", 30), ("b", 35)):
        (tmp_path / "sub" / f"{n}.yaml").write_text(f"plant:\n  params: {{m: {m}}}\n")
    f = tmp_path / "sub" / "s.yaml"
    f.write_text(f"name: rel\nconfig: {TRACKING}\nset: [duration=0.5]\ngrid: {{plant.params.file: [a.yaml, b.yaml]}}\n")
    g = tmp_path / "sub" / "t.yaml"
    g.write_text(f"name: relset\nconfig: {TRACKING}\nset: [duration=0.5, plant.params.file=b.yaml]\n"
                 "grid: {controller.gains.k3: [250, 500]}\n")
    runs = tmp_path / "runs"
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert cli("sweep", f, "--runs-dir", runs).exit_code == 0
    rows = json.loads(cli("sweep", "show", "rel", "--runs-dir", runs, "--json").stdout)
    assert [r["plant.params.file"] for r in rows] == [str(tmp_path.resolve() / "sub" / n) for n in ("a.yaml", "b.yaml")]
    monkeypatch.chdir(tmp_path)
    assert "ran 0, already had 2" in cli("sweep", f, "--runs-dir", runs).output
    r = cli("sweep", g, "--runs-dir", runs)
    assert r.exit_code == 0, r.output
    from hydrocli.sweep import spec as sspec

    assert sspec.from_file(g).point(0).cfg.plant.parameters().m == 35.0
    h = tmp_path / "sub" / "u.yaml"  # (the mapping spelling of the same setting, from the same folder)
    h.write_text(f"name: relmap\nconfig: {TRACKING}\nset: [duration=0.5]\n"
                 "grid: {plant.params: [{file: a.yaml}, {file: b.yaml}]}\n")
    assert [sspec.from_file(h).point(i).cfg.plant.parameters().m for i in range(2)] == [30.0, 35.0]
