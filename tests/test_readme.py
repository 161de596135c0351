"""The README and the CLI agree: its commands run, its printed errors are what the CLI
prints, every key of its config reference exists in the config language, and every
documented `list --where` example parses."""

from __future__ import annotations

import re
import shlex

import pytest
from typer.testing import CliRunner

from conftest import ROOT
from hydrocli.cli import app

README = (ROOT / "README.md").read_text(encoding="utf-8")


def _blocks() -> list[str]:
    # fenced blocks, any language tag, also indented inside a list item
    return re.findall(r"^[ \t]*```[a-z]*\n(.*?)^[ \t]*```", README, re.S | re.M)


def _transcripts() -> list[tuple[list[str], str]]:
    """(argv, expected first line of output) of each `$ hydroservo validate|run configs/...`
    line in the README followed by an output line."""
    out = []
    for block in _blocks():
        lines = block.splitlines()
        for i, line in enumerate(lines[:-1]):
            m = re.match(r"\$ hydroservo ((?:validate|run) configs/\S+\.yaml.*)$", line)
            if m and not lines[i + 1].startswith("$"):
                out.append((shlex.split(m.group(1)), lines[i + 1]))
    return out


def test_readme_has_transcripts():
    assert len(_transcripts()) >= 3


@pytest.mark.parametrize("argv, expected", _transcripts(), ids=lambda x: " ".join(x) if isinstance(x, list) else "")
def test_readme_transcripts_are_what_the_cli_prints(monkeypatch, tmp_path, argv, expected):
    monkeypatch.chdir(ROOT)
    if argv[0] == "run":
        argv = argv + ["--runs-dir", str(tmp_path)]
    res = CliRunner().invoke(app, argv)
    if expected.startswith("error:"):
        assert res.exit_code == 2 and res.stderr.strip() == expected
    else:
        assert res.exit_code == 0, res.output
        assert res.stdout.split()[:1] == expected.split()[:1]


def test_the_first_command_makes_a_venv_and_runs_a_shipped_preset(monkeypatch, tmp_path):
    setup = README.split("## Set up and run", 1)[1].split("```")[1].strip()
    assert setup.startswith("python3 -m venv .venv && . .venv/bin/activate && pip install -e . && ")
    cmd = shlex.split(setup.rsplit("&& ", 1)[1])
    assert cmd[:2] == ["hydroservo", "run"] and (ROOT / cmd[2]).is_file()
    monkeypatch.chdir(ROOT)
    res = CliRunner().invoke(app, ["validate", *cmd[2:]])
    assert res.exit_code == 0, res.output


def _reference_keys() -> list[str]:
    """The keys of the README's config reference table, expanded ({a, b} and a.NAME forms)."""
    section = README.split("## The config language", 1)[1].split("\n## ", 1)[0]
    keys = []
    for row in re.findall(r"^\| `([^`]+)`", section, re.M):
        for part in re.findall(r"`([^`]+)`", "`" + row + "`"):
            m = re.match(r"^(.*)\{(.*)\}$", part)
            expanded = [m.group(1) + k.strip() for k in m.group(2).split(",")] if m else [part]
            keys += [k.replace("CHANNEL", "position").replace("NAME", "k") for k in expanded]
    return keys


#: file-level directives of the loader (config.merge_base), not keys of the language
DIRECTIVES = {"base"}


@pytest.mark.parametrize("key", [k for k in _reference_keys() if k not in DIRECTIVES])
def test_every_documented_key_exists(key):
    from hydrocli.config import overrides
    from hydrocli.config import SCHEMA

    raw = {"name": "x", "controller": {"type": "adaptive_backstepping"}, "plant": {"initial": {}},
           "reference": {"kind": "chirp"}}
    if key.startswith("reference.") and key.split(".")[1] in ("file", "hold"):
        raw["reference"] = {"kind": "table"}
    if key.startswith("substeps_auto"):
        raw.update(substeps="auto", substeps_auto={})  # the section exists with substeps: auto
    if key.startswith("controller.gains.Kp") or key == "controller.gains":
        raw["controller"] = {"type": "position_p"}
    found = overrides.lookup(SCHEMA, raw, tuple(key.split(".")))
    assert found.exists, (key, found.problem)


def test_the_reference_table_names_the_keys_of_the_language():
    """Every top-level key and section of the config language appears in the README table."""
    from hydrocli.config import ExperimentConfig

    documented = {k.split(".")[0] for k in _reference_keys()}
    assert set(ExperimentConfig.model_fields) <= documented


def _where_examples() -> list[list[str]]:
    out = []
    for block in _blocks():
        for line in block.splitlines():
            line = line.strip()
            if line.startswith("hydroservo list") and "--where" in line:
                out.append(shlex.split(line)[1:])
    return out


@pytest.mark.parametrize("argv", _where_examples(), ids=lambda a: " ".join(a))
def test_documented_list_examples_work(tmp_path, argv):
    res = CliRunner().invoke(app, [*argv, "--runs-dir", str(tmp_path)])
    assert res.exit_code == 0, res.output


def test_there_are_documented_list_examples():
    assert len(_where_examples()) >= 3
