"""The README and the CLI agree: its printed errors are what the CLI prints, its set-up,
test and quick-start lines are what they should be, its one-page config validates, and every
documented `list --where` example parses.  (tests/test_docs.py runs every command of the README
and of docs/, and checks the generated config reference.)"""

from __future__ import annotations

import re
import shlex

import pytest
from typer.testing import CliRunner

from conftest import ROOT
from hydrocli.cli import app

README = (ROOT / "README.md").read_text(encoding="utf-8")
DOCS = "\n".join(p.read_text(encoding="utf-8") for p in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))])


def _blocks() -> list[str]:
    # fenced blocks of the README and docs/, any language tag, also indented inside a list item
    return re.findall(r"^[ \t]*```[a-z]*\n(.*?)^[ \t]*```", DOCS, re.S | re.M)


def _transcripts() -> list[tuple[list[str], str]]:
    """(argv, expected first line of output) of each `$ hydroservo validate|run CONFIG ...`
    line of the docs followed by an output line."""
    out = []
    for block in _blocks():
        lines = block.splitlines()
        for i, line in enumerate(lines[:-1]):
            m = re.match(r"\$ hydroservo ((?:validate|run) \S+.*)$", line)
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


def test_the_readme_is_a_guide_of_a_few_hundred_lines():
    assert len(README.splitlines()) <= 300
    for heading in ("## Set up and run", "## Run the tests", "## Quick start", "## Presets", "## The config in one page",
                    "## Sweeps", "## Running on a rig", "## Analysis", "## The Python API", "## Where to read more"):
        assert heading in README, heading


def test_the_tests_are_run_by_one_documented_line():
    section = README.split("## Run the tests", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"^```\n(.*?)^```", section, re.S | re.M)
    assert len(blocks) == 2 and all(len(b.strip().splitlines()) == 1 for b in blocks)
    full, fast = blocks[0].strip(), blocks[1].strip()
    assert full == ('pip install -c constraints.txt -e ".[test]" && python -m pytest -q -m "not realtime" -n auto '
                    '&& python -m pytest -q -m realtime')
    assert fast == 'python -m pytest -q -m "not slow" -n auto'
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert ci[-1] == full, "the last line of .ci/run is the README's test command"


def test_the_quick_start_ends_at_a_figure():
    section = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    first = re.findall(r"^```\n(.*?)^```", section, re.S | re.M)[0].strip().splitlines()
    assert first == ["hydroservo presets", "hydroservo run ch2_open_loop_sine", "hydroservo plot latest"]
    assert "plots/" in section and ".png" in section


def test_the_presets_table_names_every_shipped_preset():
    section = README.split("## Presets", 1)[1].split("\n## ", 1)[0]
    named = set(re.findall(r"`([a-z0-9_]+)`", section))
    shipped = {p.stem for p in (ROOT / "configs").glob("*.yaml")}
    assert shipped <= named, shipped - named


def test_the_config_page_validates(tmp_path):
    """The README's one-page config, saved beside the presets, is a valid config."""
    section = README.split("## The config in one page", 1)[1].split("\n## ", 1)[0]
    text = re.findall(r"^```yaml\n(.*?)^```", section, re.S | re.M)[0]
    import shutil

    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    (tmp_path / "configs" / "my_experiment.yaml").write_text(text)
    res = CliRunner().invoke(app, ["validate", str(tmp_path / "configs" / "my_experiment.yaml")])
    assert res.exit_code == 0, res.output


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
