"""The documentation and the software agree.

* Every command in a fenced shell block of README.md and docs/**/*.md runs, verbatim, in a
  fresh folder that holds what a checkout holds (configs/, sweeps/, docs/example_rig_data.csv),
  each file's blocks in order (a later command may use an earlier one's run as ``latest``).
  A ``$ `` line followed by ``error: ...`` must fail with exit code 2 and print that line; one
  followed by other output must print output that starts with the same word (a path: the same
  file name); ``$ echo $?``
  followed by a number checks the exit code of the command before it; any other command must
  exit 0.  Python blocks run too, unless they import a package hydroservo does not install.
  The few commands that cannot run inside the test suite are listed in SKIPPED with the test
  that covers them, and a test fails when one of them is no longer in the docs.  A doc in
  RUN_ELSEWHERE has its commands run verbatim by another test, which checks what they make too.
* docs/reference/config.md is what ``python -m hydrocli.config.reference`` writes.
* Every relative link points at a file that exists; the docs hold no diary (issue numbers,
  session words, commit hashes, dates).
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from conftest import ROOT

DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
SHELL_TAGS = {"", "bash", "sh", "shell", "console"}

#: commands shown in the docs that the suite does not run here, and what covers them instead
SKIPPED = {
    "python3 -m venv .venv && . .venv/bin/activate && pip install -e . && hydroservo run configs/ch2_open_loop_sine.yaml":
        "set-up (network); tests/test_readme.py runs its hydroservo command",
    'pip install -c constraints.txt -e ".[test]" && python -m pytest -q -m "not realtime" -n auto && python -m pytest -q -m realtime':
        "the suite itself; tests/test_readme.py checks the line and that .ci/run runs it",
    'python -m pytest -q -m "not slow" -n auto': "the suite's fast tier, inside the suite",
}


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


@dataclass
class Step:
    """One thing a doc asks the reader to do: a shell command or a Python block."""

    kind: str  # "sh" | "python"
    text: str
    where: str
    output: str | None = None  # the first line shown after a `$ ` command
    rc: int | None = None  # an exit code shown by `$ echo $?`
    background: bool = False
    extra: list = field(default_factory=list)


def _blocks(text: str) -> list[tuple[str, str]]:
    """(language tag, body) of each fenced block, indented ones (in a list item) included."""
    out = []
    for m in re.finditer(r"^([ \t]*)```([A-Za-z]*)[ \t]*\n(.*?)^\1```", text, re.S | re.M):
        indent, tag, body = m.groups()
        lines = [ln[len(indent):] if ln.startswith(indent) else ln for ln in body.splitlines()]
        out.append((tag.lower(), "\n".join(lines)))
    return out


def _logical_lines(body: str) -> list[str]:
    out, cur = [], ""
    for ln in body.splitlines():
        if ln.rstrip().endswith("\\"):
            cur += ln.rstrip()[:-1].rstrip() + " "
            continue
        out.append((cur + ln.strip()) if cur else ln)
        cur = ""
    return out


def steps(path: Path) -> list[Step]:
    steps_: list[Step] = []
    text = path.read_text(encoding="utf-8")
    for tag, body in _blocks(text):
        where = _rel(path)
        if tag == "python":
            steps_.append(Step("python", body, where))
            continue
        if tag not in SHELL_TAGS:
            continue
        lines = _logical_lines(body)
        transcript = any(ln.startswith("$ ") for ln in lines)
        last: Step | None = None
        for ln in lines:
            s = ln.strip()
            if transcript and ln.startswith("$ "):
                cmd = ln[2:].strip()
            elif not transcript and s and not s.startswith("#"):
                cmd = s
            else:
                if last is not None and s and last.output is None:
                    last.output = s
                continue
            if cmd == "echo $?":
                last = Step("echo", cmd, where)
                last.extra.append(steps_[-1])
                steps_.append(last)
                continue
            bg = cmd.split("#", 1)[0].rstrip().endswith("&") and not cmd.split("#", 1)[0].rstrip().endswith("&&")
            last = Step("sh", cmd, where, background=bg)
            steps_.append(last)
    for st in steps_:  # `$ echo $?` then a number: the exit code of the command before
        if st.kind == "echo" and st.output is not None and st.output.isdigit():
            st.extra[0].rc = int(st.output)
    return [s for s in steps_ if s.kind != "echo"]


def _strip_comment(cmd: str) -> str:
    """The command without a trailing `# comment` (outside quotes)."""
    out, quote = [], None
    for i, ch in enumerate(cmd):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or cmd[i - 1].isspace()):
            break
        out.append(ch)
    return "".join(out).strip()


ALL_STEPS = {_rel(p): steps(p) for p in DOC_FILES}


def test_the_docs_show_commands():
    shell = [s for ss in ALL_STEPS.values() for s in ss if s.kind == "sh"]
    assert len(shell) >= 60
    for name in ("README.md", "docs/guide.md", "docs/sweeps.md", "docs/rig.md", "docs/analysis.md", "docs/commission.md",
                 "docs/presets.md"):
        assert any(s.kind == "sh" for s in ALL_STEPS[name]), name


def test_every_skipped_command_is_still_in_the_docs():
    shown = {_strip_comment(s.text) for ss in ALL_STEPS.values() for s in ss if s.kind == "sh"}
    assert set(SKIPPED) <= shown, set(SKIPPED) - shown


def _user_folder(tmp: Path) -> Path:
    """A fresh folder with what a checkout holds, and `hydroservo` on PATH (this interpreter)."""
    shutil.copytree(ROOT / "configs", tmp / "configs")
    shutil.copytree(ROOT / "sweeps", tmp / "sweeps")
    (tmp / "docs").mkdir()
    shutil.copy(ROOT / "docs" / "example_rig_data.csv", tmp / "docs")
    bin_ = tmp / ".bin"
    bin_.mkdir()
    shim = bin_ / "hydroservo"
    shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m hydrocli "$@"\n')
    shim.chmod(0o755)
    (bin_ / "python").symlink_to(sys.executable)
    return bin_


def _missing_imports(code: str) -> list[str]:
    mods = re.findall(r"^\s*(?:import|from)\s+([A-Za-z_][\w]*)", code, re.M)
    return sorted({m for m in mods if importlib.util.find_spec(m) is None})


def _run_file(name: str, tmp_path: Path) -> list[tuple[str, subprocess.CompletedProcess]]:
    """Run the steps of the doc ``name`` in ``tmp_path`` (a user's folder), checking each as the
    module docstring says; the shell commands run and what each printed, in order."""
    bin_ = _user_folder(tmp_path)
    env = {**os.environ, "PATH": f"{bin_}{os.pathsep}{os.environ.get('PATH', '')}",
           "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)}
    env.pop("HYDROSERVO_RUNS", None)
    background, done = [], []
    try:
        for st in ALL_STEPS[name]:
            if st.kind == "python":
                missing = _missing_imports(st.text)
                if missing:  # optional packages (pandas, xarray, dask_jobqueue): shown, not installed
                    continue
                script = tmp_path / ".doc_block.py"
                script.write_text(st.text)
                res = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True,
                                     text=True, timeout=600)
                assert res.returncode == 0, f"{name}: python block failed:\n{st.text}\n{res.stderr[-3000:]}"
                continue
            cmd = _strip_comment(st.text)
            if cmd in SKIPPED:
                continue
            if st.background:
                proc = subprocess.Popen(["bash", "-c", cmd.rstrip("&").strip()], cwd=tmp_path, env=env,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                        start_new_session=True)
                background.append(proc)
                first = proc.stdout.readline()  # ready when it says where it listens
                assert first, f"{name}: {cmd!r} printed nothing: {proc.stderr.read()[-2000:]}"
                continue
            res = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, env=env, capture_output=True, text=True,
                                 timeout=600)
            done.append((cmd, res))
            what = f"{name}: {cmd!r} (exit {res.returncode})\nstdout: {res.stdout[-2000:]}\nstderr: {res.stderr[-2000:]}"
            if st.output is not None and st.output.startswith("error:"):
                assert res.returncode == 2, what
                assert res.stderr.strip().splitlines()[-1] == st.output, what
                continue
            assert res.returncode == (st.rc if st.rc is not None else 0), what
            if st.output is not None and st.output != "...":
                got, want = (res.stdout.split() or [""])[0], st.output.split()[0]
                assert got == want or ("/" in want and Path(got).name == Path(want).name), what
            if re.match(r"hydroservo plot\b", cmd) and "--format" not in cmd:
                pngs = res.stdout.split()
                assert pngs and all(p.endswith(".png") and Path(tmp_path, p).is_file() for p in pngs), what
    finally:
        for proc in background:
            os.killpg(proc.pid, 15)
            proc.wait(timeout=30)
            proc.stdout.close()
            proc.stderr.close()
    return done


#: docs whose commands another test runs verbatim (``_run_file``), checking what they make too
RUN_ELSEWHERE = {
    "docs/commission.md": "tests/test_commission_rig.py: plant_a commissioned on the virtual rig, the identified "
                          "model against the served plant's",
}


def _paced(name: str) -> bool:
    """Whether a doc's commands serve a virtual rig or commission one (paced by the wall clock)."""
    return any(s.kind == "sh" and ("rig serve" in s.text or "commission " in s.text) for s in ALL_STEPS[name])


@pytest.mark.slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.realtime) if _paced(n) else n
                                  for n, ss in ALL_STEPS.items() if ss and n not in RUN_ELSEWHERE])
def test_the_commands_of_each_doc_run_verbatim(name, tmp_path):
    _run_file(name, tmp_path)


def test_the_docs_run_elsewhere_have_commands():
    assert all(ALL_STEPS.get(name) for name in RUN_ELSEWHERE), RUN_ELSEWHERE


def test_the_config_reference_is_generated_from_the_schema():
    from hydrocli.config import reference

    committed = (ROOT / "docs" / "reference" / "config.md").read_text(encoding="utf-8")
    assert committed == reference.generate(), (
        "docs/reference/config.md is stale: python -m hydrocli.config.reference > docs/reference/config.md")


def test_the_config_reference_names_every_key_of_every_section():
    """Each model field of the language, every controller's and the rig backend's, has a row."""
    from pydantic import BaseModel

    from hydrocli.config import ExperimentConfig
    from hydrocli.config.reference import generate
    from hydrocli.model.controllers import REGISTRY

    text = generate()
    rows = set(re.findall(r"^\| `([^`]+)` \|", text, re.M))

    def walk(model: type[BaseModel], prefix: str):
        for name, f in model.model_fields.items():
            if name == "type":
                continue
            key = prefix + name
            if not (prefix == "" and name in ("backend", "controller", "plant", "sensors", "reference", "metrics",
                                              "substeps_auto")):
                assert key in rows, key
            for arg in (f.annotation, *getattr(f.annotation, "__args__", ())):
                if isinstance(arg, type) and issubclass(arg, BaseModel) and not key.endswith(
                        ("load_pressure", "valve_position")) and key not in ("controller.velocity",
                                                                                "controller.pressure_filter"):
                    walk(arg, key + ".")

    walk(ExperimentConfig, "")
    for cls in REGISTRY.values():
        walk(cls.Config, "controller.")
    from hydrocli.backends.daq_config import DaqBackendConfig

    walk(DaqBackendConfig, "backend.")
    for n in ("k", "Fs_pos", "v_stick"):
        assert re.search(rf"^\| `{n}` \|", text, re.M), n


def test_every_relative_link_points_at_a_file():
    for path in DOC_FILES:
        text = path.read_text(encoding="utf-8")
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
            if re.match(r"[a-z]+:", target):
                continue
            if target.endswith("ARCHITECTURE.md"):  # written alongside, by the lead
                continue
            assert (path.parent / target).exists(), f"{_rel(path)}: link to {target}"


#: what a diary says and a guide does not
DIARY = [r"\bissues? \d+", r"\bissue-\d+", r"\bthis stop\b", r"\bstop ?1\d\b", r"\b20\d\d-\d\d-\d\d\b",
         r"\bcommit [0-9a-f]{7,}", r"(?<![0-9a-fA-F])[0-9a-f]{7,10}(?![0-9a-fA-F])(?=[ ,)])",
         r"\bmain at\b", r"\bhelper\b"]


@pytest.mark.parametrize("path", DOC_FILES, ids=_rel)
def test_the_docs_are_no_diary(path):
    text = path.read_text(encoding="utf-8")
    for pat in DIARY:
        hits = [m.group(0) for m in re.finditer(pat, text, re.I)]
        hits = [h for h in hits if not re.fullmatch(r"\d+", h)]
        assert not hits, f"{_rel(path)}: {pat}: {hits[:3]}"


@pytest.mark.slow
def test_the_readmes_one_page_config_runs_stable(tmp_path):
    """The README's config in one page is a working experiment, not only a valid one: it runs
    stable (without the pressure filter it gives, this loop hits the supply pressure)."""
    from hydrocli import api

    text = (ROOT / "README.md").read_text()
    block = re.search(r"## The config in one page.*?```yaml\n(.*?)```", text, re.S).group(1)
    f = tmp_path / "my_experiment.yaml"
    f.write_text(block)
    r = api.run(f, runs_dir=tmp_path / "runs")
    assert r.attrs["verdict"] == "stable", r.attrs.get("verdict_reason")
