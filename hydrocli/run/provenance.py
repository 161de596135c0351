"""How a run was made, stored with it (root attributes of run.h5, all strings or JSON text).

``Source`` is what the command line knows (the config file, the overrides as typed, the
argv); ``attrs(cfg, source)`` adds what the process knows:

=====================  =====================================================================
``overrides``          JSON list of the overrides exactly as given
``config_path``        absolute path of the source config file
``config_file_sha256`` sha256 of its bytes (``config_sha256`` is the resolved config's)
``command_line``       the command, shell-quoted
``rerun_of``           the run this one re-made (``hydroservo rerun``), else absent
``git_commit``         HEAD of the checkout the package runs from (+ ``git_dirty``), absent
                       when it is not a git checkout or git is not installed
``host``, ``platform``, ``python_version``
``packages``           JSON {distribution: version} of every dependency, transitively, plus
                       ``hdf5`` (the library h5py links)
``reference_table_*``  for a table reference: the file, its sha256 (the rows themselves are
                       stored as /tables/reference)
=====================  =====================================================================

``plant_params(P, cfg)`` gives /plant_params with ``source`` = ``override`` for every
parameter the config or the command line changed from its parameter set.
"""

from __future__ import annotations

import json
import os
import platform
import re
import shlex
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import numpy as np

from hydrocli import __version__
from hydrocli.model.params import PARAM_SETS, PlantParams
from hydrocli.storage import atomic_write


@dataclass(frozen=True)
class Source:
    """Where a config came from, as the command line saw it."""

    config_path: str = ""
    config_sha256: str = ""
    overrides: tuple[str, ...] = ()
    argv: tuple[str, ...] = field(default_factory=lambda: tuple(sys.argv))
    rerun_of: str = ""


def from_file(path: Path, overrides: list[str] | tuple[str, ...], command: str = "run") -> Source:
    """The Source of ``hydroservo COMMAND PATH OVERRIDES...`` (the file's bytes hashed as read now).

    The command line is the process's own argv when it ran that command (the console script
    or ``python -m hydrocli``), else (a library caller, a test runner) it is rebuilt from the
    parsed arguments."""
    import hashlib

    path = Path(path)
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""
    except OSError:
        digest = ""
    argv = tuple(sys.argv) if command in sys.argv[1:2] else ("hydroservo", command, str(path), *overrides)
    return Source(str(path.absolute()), digest, tuple(overrides), argv)


def attrs(cfg, source: Source | None) -> dict:
    """Provenance root attributes of a run of ``cfg``."""
    source = source or Source()
    out = {
        "overrides": json.dumps(list(source.overrides)),
        "config_path": source.config_path,
        "config_file_sha256": source.config_sha256,
        "command_line": shlex.join(["hydroservo", *source.argv[1:]]) if source.argv else "",
        "hydroservo_version": __version__,
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python_version": platform.python_version(),
        "packages": json.dumps(packages(), sort_keys=True),
    }
    if source.rerun_of:
        out["rerun_of"] = source.rerun_of
    git = git_commit()
    if git:
        out["git_commit"], out["git_dirty"] = git
    if cfg.reference.kind == "table":
        out["reference_table_file"] = str(cfg.reference.file)
        if cfg.table_sha256:
            out["reference_table_sha256"] = cfg.table_sha256
    return out


def tables(cfg) -> dict:
    """Datasets to store with the run: the rows of a table reference (time s, value SI)."""
    if cfg.reference.kind != "table":
        return {}
    rows = np.asarray(cfg.table, dtype=np.float64).reshape(-1, 2)
    return {"reference": (rows, {"columns": "time, value", "units": f"s, {cfg.reference.quantity}",
                                 "source": str(cfg.reference.file)})}


def plant_params(P: PlantParams, cfg) -> dict[str, tuple[float, dict]]:
    """{name: (value, units/source/description)}; ``source`` is ``override`` for a value
    the config changed from its parameter set (``plant.params``)."""
    base = PARAM_SETS[cfg.plant.param_set]
    out = {}
    for name in PlantParams.names():
        meta = PlantParams.describe(name)
        if name in cfg.plant.params:
            meta = dict(meta, source="override", description=f"{meta['description']} "
                        f"({cfg.plant.param_set}: {getattr(base, name):g}, source {meta['source']})")
        out[name] = (getattr(P, name), meta)
    return out


@lru_cache(maxsize=1)
def packages() -> dict[str, str]:
    """{distribution: version} of hydroservo's dependencies, transitively (extras left out),
    plus ``hdf5``.  Listing them reads ~40 distributions' metadata (30-80 ms here), so the
    result is cached per process and on disk (``_cache_file``), keyed by the interpreter and
    every import-path folder's modification time (an install or removal changes it)."""
    stamp = _path_stamp()
    cache = _cache_file()
    try:
        doc = json.loads(cache.read_text(encoding="utf-8"))
        if doc.get("stamp") == stamp and isinstance(doc.get("packages"), dict):
            return doc["packages"]
    except (OSError, ValueError, AttributeError):
        pass
    out = _list_packages()
    try:
        cache.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(cache, json.dumps({"stamp": stamp, "packages": out}), durable=False)  # (a cache)
    except OSError:  # no writable cache folder: listed again by the next process
        pass
    return out


def _cache_file() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hydroservo" / "packages.json"


def _path_stamp() -> list:
    out: list = [sys.executable, sys.version, __version__]
    for entry in sys.path:
        try:
            out.append([entry, os.stat(entry or ".").st_mtime_ns])
        except OSError:
            out.append([entry, None])
    return out


def _list_packages() -> dict[str, str]:
    out: dict[str, str] = {}
    try:
        todo = [_req_name(r) for r in (metadata.requires("hydroservo") or []) if "extra ==" not in r]
    except metadata.PackageNotFoundError:
        todo = ["numpy", "scipy", "typer", "pyyaml", "h5py", "matplotlib", "pydantic", "numba"]
    while todo:
        name = todo.pop()
        key = name.lower().replace("_", "-")
        if key in out:
            continue
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue
        out[key] = dist.version
        todo.extend(_req_name(r) for r in (dist.requires or []) if "extra ==" not in r)
    try:
        import h5py

        out["hdf5"] = h5py.version.hdf5_version
    except ImportError:  # pragma: no cover (h5py is a dependency)
        pass
    return dict(sorted(out.items()))


def _req_name(req: str) -> str:
    return re.split(r"[\s;<>=!~\[(]", req.strip(), maxsplit=1)[0]


@lru_cache(maxsize=1)
def git_commit() -> tuple[str, bool] | None:
    """(HEAD, dirty) of the git checkout this package runs from, or None (not a checkout,
    no git): provenance is then simply absent, never an error."""
    here = Path(__file__).resolve().parents[1]  # hydrocli/
    env = dict(os.environ, GIT_OPTIONAL_LOCKS="0")
    try:
        top = subprocess.run(["git", "-C", str(here), "rev-parse", "--show-toplevel", "HEAD"],
                             capture_output=True, text=True, timeout=5, env=env)
        if top.returncode != 0:
            return None
        root, head = top.stdout.split()[:2]
        if not (here.parent == Path(root).resolve() or Path(root).resolve() in here.parents):
            return None
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, env=env)
        return head, bool(dirty.stdout.strip())
    except (OSError, subprocess.SubprocessError, ValueError):
        return None


__all__ = ["Source", "from_file", "attrs", "tables", "plant_params", "packages", "git_commit"]
