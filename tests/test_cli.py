"""The command line through typer's CliRunner, plus one real subprocess run."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from conftest import CLOSED_LOOP_SINE, OPEN_LOOP_SINE, ROOT, SHIPPED_CONFIGS
from hydrocli.cli import app
from hydrocli.model.params import PlantParams

COMMANDS = ("run", "validate", "list", "show", "params", "plot")


@pytest.fixture
def cli():
    runner = CliRunner()

    def invoke(*args):
        return runner.invoke(app, [str(a) for a in args], catch_exceptions=True)

    return invoke


def _one_error_line(result) -> str:
    """The output holds exactly one line starting with 'error:' and no traceback; return it."""
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    lines = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, result.output
    return lines[0]


@pytest.fixture(scope="module")
def stored_run(tmp_path_factory):
    """One short run through the CLI with --json, for list/show."""
    root = tmp_path_factory.mktemp("cli_runs")
    res = CliRunner().invoke(app, ["run", str(OPEN_LOOP_SINE), "duration=2", "metrics.settle_time=0",
                                   "--runs-dir", str(root), "--json"])
    assert res.exit_code == 0, res.output
    return root, json.loads(res.stdout)


# ---------------------------------------------------------------- bad input: exit 2, one line, nothing written


BAD_OVERRIDES = [
    (OPEN_LOOP_SINE, ["durration=3"], "durration", "did you mean duration"),
    (CLOSED_LOOP_SINE, ["controller.gains.Kpx=3"], "controller.gains.Kpx", "did you mean Kp"),
    (OPEN_LOOP_SINE, ["plant.modell=reduced"], "plant.modell", "did you mean model"),
    (OPEN_LOOP_SINE, ["duration=abc"], "duration", "expected a number"),
    (OPEN_LOOP_SINE, ["plant.params.m=0"], "plant.params.m", "must be > 0"),
    (OPEN_LOOP_SINE, ["rate=0"], "rate", "must be > 0"),
    (OPEN_LOOP_SINE, ["rate=-1000"], "rate", "must be > 0"),
    (OPEN_LOOP_SINE, ["duration=0"], "duration", "must be > 0"),
    (OPEN_LOOP_SINE, ["duration=-2"], "duration", "must be > 0"),
    (OPEN_LOOP_SINE, ["substeps=0"], "substeps", "must be >= 1"),
    (OPEN_LOOP_SINE, ["controller.type=foo"], "controller.type", "allowed: "),
    (OPEN_LOOP_SINE, ["duration"], "duration", "expected KEY=VALUE"),
    (OPEN_LOOP_SINE, ["seed=99999999999999999999999"], "seed", "must be <"),
    (OPEN_LOOP_SINE, ["plant.initial=rest"], "plant.initial", "or a mapping of position"),
    (OPEN_LOOP_SINE, ["++plant.initial.posn=0.1"], "plant.initial.posn", "did you mean position?"),
    (OPEN_LOOP_SINE, ["++plant.initial.velocity=abc"], "plant.initial.velocity", "expected a number"),
    (ROOT / "configs" / "reduced_backstepping.yaml", ["plant.spring=contact"], "plant.spring", "allowed: linear"),
    (ROOT / "configs" / "reduced_backstepping.yaml", ["plant.valve=second_order"], "plant.valve",
     "allowed: first_order"),
    (ROOT / "configs" / "reduced_backstepping.yaml", ["plant.params.Fs_pos=100"], "plant.params.Fs_pos",
     "no effect on the reduced model"),
    (ROOT / "configs" / "rig_ch4_pressure_tracking.yaml", ["controller.pressure_filter.cutoff=600"],
     "controller.pressure_filter.cutoff", "below half the loop rate"),
    (OPEN_LOOP_SINE, ["duration=2e6"], "duration", "ticks"),
    # a bare key: the one setting it ends (as sweep expands k3=), of this config or of a controller type
    (ROOT / "configs" / "sim_ch4_k3_2000.yaml", ["k3=abc"], "k3", "unknown key 'k3'; did you mean controller.gains.k3?"
     " (allowed: backend, command_limit, controller, description, duration, metrics, name, plant, rate, reference,"
     " seed, sensors, substeps, substeps_auto)"),
    # a typo of a bare key: the one setting whose last part is closest (as sweep suggests it)
    (ROOT / "configs" / "sim_ch4_k3_2000.yaml", ["k4x=2000"], "k4x", "unknown key 'k4x'; did you mean "
     "controller.gains.k4? (allowed: backend, command_limit, controller, description, duration, metrics, name, plant,"
     " rate, reference, seed, sensors, substeps, substeps_auto)"),
    (OPEN_LOOP_SINE, ["k3=500"], "k3", "; did you mean controller.gains.k3? (a setting of the controller types "
     "adaptive_backstepping, backstepping: set controller.type=adaptive_backstepping)"),
    (ROOT / "configs" / "sim_ch4_k3_2000.yaml", ["controller.adaptation.gamma0=2"], "controller.adaptation",
     "; adaptation belongs to the adaptive_backstepping controller: set controller.type=adaptive_backstepping"),
    (OPEN_LOOP_SINE, ["controller.model.alpha=1"], "controller.model", "; model belongs to the controllers "
     "adaptive_backstepping, backstepping: set controller.type to one of them"),
    (OPEN_LOOP_SINE, ["controller.gains.k3=abc"], "controller.gains", "unknown key 'gains' (allowed: type, "
     "velocity); gains belong to closed-loop controllers: set controller.type to one of adaptive_backstepping, "
     "backstepping, position_p"),
]


@pytest.mark.parametrize("command", ["run", "validate"])
@pytest.mark.parametrize("path, overrides, key, text", BAD_OVERRIDES,
                         ids=[" ".join(o) for _, o, _, _ in BAD_OVERRIDES])
def test_bad_config_exits_2_with_one_line(cli, runs_dir, command, path, overrides, key, text):
    extra = ["--runs-dir", runs_dir] if command == "run" else []
    result = cli(command, path, *overrides, *extra)
    assert result.exit_code == 2, result.output
    line = _one_error_line(result)
    assert key in line and text in line, line
    assert not runs_dir.exists()


def test_a_bare_key_naming_no_or_several_settings_gets_no_guess(cli, runs_dir):
    # a key that ends no setting: no guess; k3 on a position_p config (gains.Kp): the tracking
    # controllers' gains.k3, with the type to set
    line = _one_error_line(cli("validate", OPEN_LOOP_SINE, "nosuchkey=1"))
    assert "unknown key 'nosuchkey'" in line and "did you mean" not in line, line
    line = _one_error_line(cli("validate", CLOSED_LOOP_SINE, "k3=1"))
    assert "did you mean controller.gains.k3? (a setting of the controller types" in line, line


def test_unknown_controller_lists_the_allowed_ones(cli, runs_dir):
    from hydrocli.model.controllers import REGISTRY

    line = _one_error_line(cli("run", OPEN_LOOP_SINE, "controller.type=foo", "--runs-dir", runs_dir))
    assert "unknown controller 'foo'" in line
    for name in REGISTRY:
        assert name in line


def test_unknown_plant_param_exits_2_naming_the_key_path(cli, runs_dir):
    result = cli("run", OPEN_LOOP_SINE, "plant.params.kk=1", "--runs-dir", runs_dir)
    assert result.exit_code == 2
    line = _one_error_line(result)
    assert "did you mean k?" in line
    assert "plant.params.kk" in line, line  # today: "plant.params: unknown parameter 'kk'"
    assert not runs_dir.exists()


@pytest.mark.parametrize("override", ["duration=inf", "duration=1e9", "plant.params.m=true"])
def test_absurd_values_exit_2_without_a_traceback(cli, runs_dir, override):
    """Today: inf raises OverflowError, 1e9 s (1e12 ticks) a numpy MemoryError, and `true`
    is taken as 1 kg; each should be one 'error:' line and exit code 2."""
    result = cli("run", OPEN_LOOP_SINE, override, "metrics.settle_time=0", "--runs-dir", runs_dir)
    assert result.exit_code == 2, (result.exit_code, repr(result.exception))
    line = _one_error_line(result)
    assert override.split("=")[0] in line
    assert not runs_dir.exists()


def test_malformed_yaml(cli, tmp_path, runs_dir):
    p = tmp_path / "broken.yaml"
    p.write_text("name: broken\nduration: 2\nplant:\n  model: [detailed\nseed: 1\n")
    result = cli("run", p, "--runs-dir", runs_dir)
    assert result.exit_code == 2
    line = _one_error_line(result)
    assert "malformed YAML" in line and re.search(re.escape(str(p)) + r":\d+:", line)
    assert not runs_dir.exists()


def test_file_error_has_the_line_number(cli, tmp_path, runs_dir):
    p = tmp_path / "bad.yaml"
    p.write_text("name: bad\n"
                 "duration: 2\n"
                 "rate: 1000\n"
                 "plant:\n"
                 "  params: {k: -5}\n")
    result = cli("run", p, "--runs-dir", runs_dir)
    assert result.exit_code == 2
    line = _one_error_line(result)
    assert "bad.yaml:5:" in line and "plant.params.k" in line and "must be >= 0" in line
    assert not runs_dir.exists()


def test_missing_file(cli, tmp_path, runs_dir):
    result = cli("run", tmp_path / "nope.yaml", "--runs-dir", runs_dir)
    assert result.exit_code == 2
    assert "no such config file" in _one_error_line(result)
    assert not runs_dir.exists()
    assert cli("validate", tmp_path / "nope.yaml").exit_code == 2


@pytest.mark.parametrize("command", ["show", "plot"])
def test_unknown_run_id(cli, runs_dir, command):
    result = cli(command, "19990101T000000000Z_nothing", "--runs-dir", runs_dir)
    assert result.exit_code == 2
    assert "no such run" in _one_error_line(result)
    assert not runs_dir.exists()


@pytest.mark.parametrize("path", SHIPPED_CONFIGS, ids=lambda p: p.name)
def test_validate_every_shipped_config(cli, path):
    result = cli("validate", path)
    assert result.exit_code == 0, result.output
    assert f"{path}: ok" in result.stdout


def test_validate_resolved_prints_yaml(cli):
    import yaml

    result = cli("validate", OPEN_LOOP_SINE, "--resolved")
    assert result.exit_code == 0
    doc = yaml.safe_load(result.stdout)
    assert doc["name"] == "ch2_open_loop_sine" and doc["plant"]["param_set"] == "thesis_rig"


# ---------------------------------------------------------------- run, list, show, params


def test_run_json_with_a_short_duration_override(cli, runs_dir):
    """The issue's example: a preset shortened on the command line.  Today the preset's
    metrics.settle_time (7 s) makes `duration=2` a config error (exit 2)."""
    result = cli("run", OPEN_LOOP_SINE, "duration=2", "--runs-dir", runs_dir, "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["status"] == "complete"


def test_run_json(stored_run):
    root, out = stored_run
    assert set(out) >= {"run_id", "status", "metrics", "path"}
    assert out["status"] == "complete" and out["reason"] == ""
    assert (root / out["run_id"] / "run.h5").is_file()
    m = out["metrics"]
    assert m["position_p2p"]["units"] == "m" and m["position_p2p"]["value"] > 0.005
    assert m["load_pressure_max"]["units"] == "Pa"
    assert all(set(v) == {"value", "units"} for v in m.values())


def test_run_plain_output(cli, runs_dir):
    result = cli("run", OPEN_LOOP_SINE, "duration=0.2", "metrics.settle_time=0", "--runs-dir", runs_dir)
    assert result.exit_code == 0, result.output
    assert re.search(r"^run \S+_ch2_open_loop_sine  status complete$", result.stdout, re.M)
    assert "position_p2p" in result.stdout and " m" in result.stdout


def test_list_shows_the_run(cli, stored_run):
    root, out = stored_run
    result = cli("list", "--runs-dir", root)
    assert result.exit_code == 0
    line = next(ln for ln in result.stdout.splitlines() if ln.startswith(out["run_id"]))
    assert "complete" in line and "2s" in line and "position_p2p=" in line


def test_list_empty(cli, runs_dir):
    result = cli("list", "--runs-dir", runs_dir)
    assert result.exit_code == 0 and "no runs" in result.stdout


def test_show_prints_config_and_metrics(cli, stored_run):
    root, out = stored_run
    result = cli("show", out["run_id"], "--runs-dir", root)
    assert result.exit_code == 0, result.output
    s = result.stdout
    assert out["run_id"] in s and re.search(r"^status +complete$", s, re.M)
    assert "config:" in s and "  name: ch2_open_loop_sine" in s and "duration: 2.0" in s
    assert "metrics:" in s and "position_p2p" in s
    assert re.search(r"^ticks +2000 of 2000$", s, re.M)


def test_show_params_lists_units(cli, stored_run):
    root, out = stored_run
    result = cli("show", out["run_id"][:12], "--runs-dir", root, "--params")
    assert result.exit_code == 0, result.output
    ps = next(ln.split() for ln in result.stdout.splitlines() if ln.split()[:1] == ["Ps"])
    assert float(ps[1]) == 1.0342e7 and ps[2] == "Pa"


def test_show_json(cli, stored_run):
    root, out = stored_run
    result = cli("show", out["run_id"], "--runs-dir", root, "--json", "--params")
    assert result.exit_code == 0
    doc = json.loads(result.stdout)
    assert doc["attrs"]["status"] == "complete" and doc["plant_params"]["Ps"]["units"] == "Pa"


def test_params_lists_every_field_with_its_unit(cli):
    result = cli("params")
    assert result.exit_code == 0
    rows = {ln.split()[0]: ln for ln in result.stdout.splitlines() if ln.strip()}
    for name in PlantParams.names():
        assert name in rows, name
        assert f" {PlantParams.unit(name)} " in rows[name], rows[name]
    doc = json.loads(cli("params", "--json").stdout)
    assert doc["Ps"] == {"value": 1.0342e7, "units": "Pa", "source": "thesis (1500 psi)",
                         "description": "supply pressure"}
    assert set(PlantParams.names()) <= set(doc)


def test_unknown_param_set(cli):
    result = cli("params", "nope")
    assert result.exit_code == 2 and "thesis_rig" in _one_error_line(result)


@pytest.mark.parametrize("command", COMMANDS)
def test_help_has_an_example(cli, command):
    result = cli(command, "--help")
    assert result.exit_code == 0
    assert "Example" in result.stdout, f"'hydroservo {command} --help' shows no example"


def _commands(group, prefix=()):
    # typer's own group class: typer 0.26-0.28 carry their own click, so the tests do not
    # import click (not a dependency of hydroservo[test])
    from typer.core import TyperGroup

    for name, cmd in group.commands.items():
        if isinstance(cmd, TyperGroup):
            yield from _commands(cmd, prefix + (name,))
        else:
            yield prefix + (name,), cmd


def test_help_is_plain_text_that_keeps_brackets_and_names_arguments_in_capitals(cli):
    """Help text is not read as markup: '[default: ...]' in an option's help shows (rich
    markup swallowed it: 'Sweep id .'); every usage line names its arguments in capitals."""
    import typer

    out = cli("sweep", "run", "--help").stdout
    assert "Sweep id [default: the sweep file's name" in " ".join(out.split())
    assert "Worker processes [default: one per core]" in " ".join(out.split())
    assert "Output folder [default: runs/<id>/plots/" in " ".join(cli("plot", "--help").stdout.split())
    paths = [path for path, _ in _commands(typer.main.get_command(app))]
    # the walk goes into the groups (the subcommands of sweep and rig are checked too)
    assert ("run",) in paths and ("sweep", "run") in paths and any(p[0] == "rig" for p in paths)
    for path in paths:
        text = cli(*path, "--help").stdout
        usage = text.splitlines()[0]
        args = usage.split("[OPTIONS]", 1)[1].strip()
        assert args == args.upper(), f"hydroservo {' '.join(path)}: {usage}"
        # an example is never broken in the middle of its command (only where it says \)
        lines = text.splitlines()
        for i, ln in enumerate(lines):
            if ln.lstrip().startswith("hydroservo ") and ln.startswith("    ") and i + 1 < len(lines):
                nxt = lines[i + 1]
                assert not nxt.strip() or ln.rstrip().endswith("\\") or not nxt.startswith("    "), \
                    f"hydroservo {' '.join(path)} --help breaks an example: {ln!r} / {nxt!r}"


def test_a_bare_group_prints_its_help_on_stdout(cli):
    """hydroservo, hydroservo sweep, hydroservo rig alone: the help on stdout (so | less shows
    it), exit 2 (no command given)."""
    for args in ((), ("sweep",), ("rig",)):
        res = cli(*args)
        assert res.exit_code == 2 and res.stdout.startswith("Usage: hydroservo"), (args, res.output)
        assert "Commands:" in res.stdout and not res.stderr
    short = cli().stdout
    assert "Check a config in full without running it (exit 0 if valid, 2 with one line" in " ".join(short.split())


def test_top_level_help_and_version(cli):
    result = cli("--help")
    assert result.exit_code == 0
    for c in COMMANDS:
        assert c in result.stdout
    listed = result.stdout.split("Commands:", 1)[1]
    assert "..." not in listed, listed  # (each command's summary whole, none cut short)
    from hydrocli import __version__

    assert cli("--version").stdout.strip() == f"hydroservo {__version__}"


def _documented_examples():
    """The `hydroservo run|validate configs/...` lines in the commands' docstrings."""
    out = []
    for cmd in app.registered_commands:
        for m in re.finditer(r"hydroservo ((?:run|validate) configs/\S+\.yaml[^\n]*)", cmd.callback.__doc__ or ""):
            out.append(m.group(1).split())
    return out


def test_there_are_documented_examples():
    assert len(_documented_examples()) >= 3


@pytest.mark.parametrize("argv", _documented_examples(), ids=lambda a: " ".join(a))
def test_documented_examples_work(cli, runs_dir, monkeypatch, argv):
    """What --help tells the user to type must run.  Today `run ... duration=5` trips the
    preset's settle_time (7 s), and `validate ch2_open_loop_sine.yaml controller.gains.Kp=100`
    gives gains to open_loop, which has none."""
    monkeypatch.chdir(ROOT)
    extra = ["--runs-dir", runs_dir] if argv[0] == "run" else []
    result = cli(*argv, *extra)
    assert result.exit_code == 0, result.output


def test_failed_run_exits_1(cli, runs_dir):
    from conftest import REDUCED_OPEN_LOOP

    result = cli("run", REDUCED_OPEN_LOOP, "duration=0.5", "metrics.settle_time=0", "plant.params.m=1e-6",
                 "--runs-dir", runs_dir)
    assert result.exit_code == 1
    assert "status failed" in result.stdout
    assert _one_error_line(result).startswith("error: run failed: diverg")
    assert len(list(runs_dir.glob("*/run.h5"))) == 1  # the failed run is stored


def test_a_run_cut_before_the_settle_time_says_its_verdict_is_inconclusive(cli, runs_dir, interrupt_at):
    interrupt_at(1400)
    result = cli("run", OPEN_LOOP_SINE, "duration=3", "metrics.settle_time=2", "--runs-dir", runs_dir)
    assert result.exit_code == 130, result.output
    line = next(ln for ln in result.stdout.splitlines() if ln.startswith("verdict "))
    assert line.startswith("verdict stable (inconclusive: metrics.settle_time (2 s) is past the end of the run "
                           "(1.4 s): metrics use the whole run): "), line
    shown = cli("show", next(runs_dir.glob("*/run.h5")).parent.name, "--runs-dir", runs_dir).output
    assert "metrics.settle_time (2 s) is past the end of the run (1.4 s)" in shown
    # within the window: the verdict plain, no note
    result = cli("run", OPEN_LOOP_SINE, "duration=3", "metrics.settle_time=1", "--runs-dir", runs_dir)
    assert "\nverdict stable: " in result.stdout and "inconclusive" not in result.output


def test_interrupted_run_exits_130(cli, runs_dir, interrupt_at):
    interrupt_at(100)
    result = cli("run", OPEN_LOOP_SINE, "duration=1", "metrics.settle_time=0", "--runs-dir", runs_dir, "--json")
    assert result.exit_code == 130
    out = json.loads(result.stdout)
    assert out["status"] == "interrupted"


# ---------------------------------------------------------------- the real entry points


@pytest.mark.slow
def test_python_m_hydrocli_runs(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "hydrocli", "run", "configs/ch2_open_loop_sine.yaml", "duration=1",
         "metrics.settle_time=0", "--runs-dir", str(tmp_path), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["status"] == "complete"
    assert (tmp_path / out["run_id"] / "run.h5").is_file()


@pytest.mark.slow
def test_python_m_hydrocli_bad_input(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "hydrocli", "validate", "configs/ch2_open_loop_sine.yaml",
                           "substeps=0"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stdout == ""
    # a bad value from the command line names the override, not the file line
    assert proc.stderr == "error: override 'substeps=0': substeps: must be >= 1, got 0\n"
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_console_script_is_installed():
    exe = shutil.which("hydroservo")
    if exe is None:
        pytest.skip("the hydroservo console script is not on PATH (package not installed)")
    proc = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.startswith("hydroservo ")


# ---------------------------------------------------------------- file and store errors (review)


def test_duplicate_yaml_key_is_an_error(cli, runs_dir, tmp_path):
    f = tmp_path / "dup.yaml"
    f.write_text("name: a\nduration: 1\nname: b\n")
    line = _one_error_line(cli("run", f, "--runs-dir", runs_dir))
    assert line == f"error: {f}:3: name: given twice (each key once)"
    assert not runs_dir.exists()


def test_non_utf8_config_is_an_error(cli, runs_dir, tmp_path):
    f = tmp_path / "bin.yaml"
    f.write_bytes(b"\xff\xfename: x\n")
    result = cli("validate", f)
    assert result.exit_code == 2 and "not UTF-8" in _one_error_line(result)


def test_table_with_nan_is_an_error(cli, runs_dir, tmp_path):
    (tmp_path / "ref.csv").write_text("time,value\n0,0\n0.5,nan\n1,1\n")
    f = tmp_path / "t.yaml"
    f.write_text("name: t\nduration: 1\nreference: {kind: table, quantity: voltage, file: ref.csv}\n")
    result = cli("run", f, "--runs-dir", runs_dir)
    assert result.exit_code == 2
    assert "ref.csv:3: time and value must be finite" in _one_error_line(result)
    assert not runs_dir.exists()


def test_runs_dir_that_is_a_file_is_an_error(cli, tmp_path):
    f = tmp_path / "afile"
    f.write_text("")
    result = cli("run", OPEN_LOOP_SINE, "duration=0.1", "--runs-dir", f)
    assert result.exit_code == 2 and "not a directory" in _one_error_line(result)


@pytest.mark.parametrize("run_id", ["*", "**", "../x", "a/b"])
def test_run_ids_are_not_patterns_or_paths(cli, stored_run, run_id):
    runs, _ = stored_run
    result = cli("show", run_id, "--runs-dir", runs)
    assert result.exit_code == 2
    assert "run id" in _one_error_line(result)


def test_list_limit_must_be_positive(cli, tmp_path):
    result = cli("list", "-n", "0", "--runs-dir", tmp_path)
    assert result.exit_code == 2


@pytest.mark.parametrize("args, says, where", [
    (("run", "configs/reduced_open_loop.yaml", "--bogus"), "No such option: --bogus", "hydroservo run"),
    (("run",), "Missing argument 'CONFIG'.", "hydroservo run"),
    (("sweep", "configs/reduced_open_loop.yaml", "k3=1,2", "-j", "0"),
     "Invalid value for '--workers' / '-j': 0 is not in the range x>=1.", "hydroservo sweep run"),
    (("sweep", "run", "x.yaml", "--timeout", "0"), "Invalid value for '--timeout'", "hydroservo sweep run"),
    (("bogus",), "No such command 'bogus'.", "hydroservo"),
])
def test_what_the_parser_refuses_is_one_line_naming_the_help_to_read(cli, args, says, where):
    r = cli(*args)
    assert r.exit_code == 2 and r.stdout == "" and r.stderr.count("\n") == 1, r.output
    assert r.stderr.startswith(f"error: {says}") and r.stderr.rstrip().endswith(f"(see '{where} -h')")


def test_a_misspelt_signal_to_export_gets_the_closest_name(cli, stored_run, tmp_path):
    root, doc = stored_run
    r = cli("export", doc["run_id"], "--signal", "positon", "--runs-dir", root, "--out", tmp_path)
    assert r.exit_code == 2 and r.stderr.count("\n") == 1, r.output
    assert r.stderr.startswith("error: --signal: 'positon' is not in run ") and "did you mean position?" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_an_export_of_a_part_of_a_run_never_overwrites_the_whole(cli, tmp_path):
    import shutil
    from pathlib import Path

    root = tmp_path / "runs"
    r = cli("run", OPEN_LOOP_SINE, "duration=2", "metrics.settle_time=0", "--runs-dir", root, "--json")
    rid = json.loads(r.stdout)["run_id"]
    whole = cli("export", rid, "--format", "csv", "--runs-dir", root).stdout.strip()
    part = cli("export", rid, "--format", "csv", "--window", "1:2", "--signal", "position", "--runs-dir", root)
    assert part.exit_code == 0, part.output
    part = part.stdout.strip()
    assert whole.endswith(f"{rid}.csv") and part.endswith(f"{rid}_t1-2_position.csv")
    assert len(Path(whole).read_text().splitlines()) > 2 * len(Path(part).read_text().splitlines()) - 10
    shutil.rmtree(root)
