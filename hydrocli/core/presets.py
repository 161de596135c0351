"""Presets: the shipped experiment configs, found by name.

A preset is a YAML config in a ``configs/`` folder (and a shipped sweep file, in ``sweeps/``,
is found by its name the same way: ``find_sweep``).  ``hydroservo run ch2_open_loop_sine``
finds ``configs/ch2_open_loop_sine.yaml`` in the nearest ``configs/`` folder, searching the
working directory and its parents (as git finds its repository), and then the presets shipped
with the package (the ``configs/`` folder beside ``hydrocli/`` in a source checkout or an
editable install).  A path that exists is always taken as it is, so a file named like a preset
in the working directory wins.

A leaf module (no numpy, no pydantic; yaml only when descriptions are read): ``hydroservo
presets`` lists them quickly, and ``hydrocli.config.load_config`` resolves a bare name
through ``resolve``.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from pathlib import Path

#: the folder name presets live in
FOLDER = "configs"
#: file suffixes of a config
SUFFIXES = (".yaml", ".yml")
#: the presets shipped with the package: ``configs/`` beside the package folder
SHIPPED = Path(__file__).resolve().parents[2] / FOLDER  # (this file is hydrocli/core/presets.py)
#: the folder name sweep files live in: ``hydroservo sweep NAME`` finds ``sweeps/NAME.yaml`` as a
#: preset is found (``find_sweep``), the package's shipped ones beside ``configs/``
SWEEPS = "sweeps"


class PresetError(LookupError):
    """A config argument that is neither a file nor a preset name: one line for the user."""


@dataclass(frozen=True)
class Preset:
    name: str
    path: Path
    description: str


def folders(cwd: Path | None = None, folder: str = FOLDER) -> list[Path]:
    """The folders searched for presets, first match wins: the nearest ``configs/`` in the
    working directory or above it, then the package's shipped presets (once, if they differ);
    ``folder``: another folder of that kind (``SWEEPS``)."""
    here = Path(cwd or Path.cwd()).absolute()
    shipped = SHIPPED.parent / folder
    out: list[Path] = []
    for d in (here, *here.parents):
        if (d / folder).is_dir():
            out.append(d / folder)
            break
    if shipped.is_dir() and all(shipped.resolve() != d.resolve() for d in out):
        out.append(shipped)
    return out


def _is_name(text: str) -> bool:
    """A bare preset name: no folder part, and no suffix but a config's."""
    p = Path(text)
    return bool(text) and "/" not in text and "\\" not in text and p.suffix in ("", *SUFFIXES) \
        and not text.startswith(".")


def _stem(text: str) -> str:
    p = Path(text)
    return p.stem if p.suffix in SUFFIXES else p.name


def names(cwd: Path | None = None, folder: str = FOLDER) -> list[str]:
    """Every preset name, sorted (a name in an earlier folder hides the same name later)."""
    seen: dict[str, Path] = {}
    for d in folders(cwd, folder):
        try:
            files = sorted(f for f in d.iterdir() if f.suffix in SUFFIXES and f.is_file())
        except OSError:
            continue
        for f in files:
            seen.setdefault(f.stem, f)
    return sorted(seen)


def find(name: str, cwd: Path | None = None, folder: str = FOLDER) -> Path | None:
    """The file of preset ``name`` (``ch2_open_loop_sine`` or ``ch2_open_loop_sine.yaml``), or None;
    ``folder=SWEEPS``: the sweep file of that name."""
    if not _is_name(name):
        return None
    stem = _stem(name)
    for d in folders(cwd, folder):
        for suffix in SUFFIXES:
            f = d / (stem + suffix)
            if f.is_file():
                return f
    return None


def find_sweep(target: str | Path, cwd: Path | None = None) -> Path:
    """A sweep's TARGET as given, or, a bare name that is no file, the sweep file of that name
    (``sweeps/NAME.yaml``, nearest first, then the shipped ones) if there is one; else as given
    (a preset's name: the config loader resolves it)."""
    p = Path(target)
    if p.exists() or p.is_symlink():
        return p
    return find(str(target), cwd, SWEEPS) or p


def suggest(text: str, cwd: Path | None = None, n: int = 3, folder: str = FOLDER) -> list[str]:
    """The preset names closest to ``text`` (its file stem), closest first."""
    stem = _stem(text)
    known = names(cwd, folder)
    close = difflib.get_close_matches(stem, known, n=n, cutoff=0.6)
    if not close and len(stem) >= 3:  # a fragment: 'ch2_open' -> every preset that contains it
        close = [k for k in known if stem.lower() in k.lower()][:n]
    return close


def resolve(config: str | Path, cwd: Path | None = None) -> Path:
    """The config file meant by a command-line argument: a path that exists as it is, else
    the preset of that name.  PresetError (one line, with the closest preset names) if neither."""
    text = str(config)
    p = Path(text)
    if p.exists() or p.is_symlink():
        return p
    found = find(text, cwd)
    if found is not None:
        try:  # shown as the user would type it where it is under the working directory
            return found.relative_to(Path(cwd or Path.cwd()).absolute())
        except ValueError:
            return found
    if _is_name(text) and Path(text).suffix == "" and (sweep := find(text, cwd, SWEEPS)) is not None:
        raise PresetError(f"{text}: a sweep of that name ({sweep}), not an experiment config: run its points "
                          f"with hydroservo sweep {text}")
    if not _is_name(text) and str(p.parent) not in ("", ".") and not p.parent.is_dir():
        raise PresetError(f"{text}: no such config file (no folder {p.parent})")
    close = suggest(text, cwd)
    hint = (f"; did you mean {close[0]}" + (f" (or {', '.join(close[1:])})" if close[1:] else "") + "?") if close else ""
    if _is_name(text) and Path(text).suffix == "":
        raise PresetError(f"{text}: no such config file, and no preset of that name{hint} "
                          f"('hydroservo presets' lists them)")
    raise PresetError(f"{text}: no such config file{hint}" + (" ('hydroservo presets' lists the presets)"
                                                               if close else ""))


def describe(path: Path) -> str:
    """A config's ``description`` (its base's when it has none), or ``name`` if neither; '' if unreadable."""
    import yaml

    seen = set()
    while path not in seen:
        seen.add(path)
        try:
            doc = yaml.safe_load(path.read_text(encoding="utf-8-sig"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError):
            return ""
        if not isinstance(doc, dict):
            return ""
        if doc.get("description"):
            return " ".join(str(doc["description"]).split())
        if not isinstance(doc.get("base"), str):
            return str(doc.get("name", ""))
        path = (path.parent / doc["base"]).resolve()
    return ""


def presets(cwd: Path | None = None) -> list[Preset]:
    """Every preset with its file and description, sorted by name."""
    return [Preset(n, f, describe(f)) for n in names(cwd) if (f := find(n, cwd)) is not None]
