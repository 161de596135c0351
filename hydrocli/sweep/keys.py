"""Point keys: what makes two sweep points the same experiment (signac/Nextflow style).

A point's key is the SHA-256 of

* its fully resolved config (``ExperimentConfig.resolved()``) in canonical
  form: mapping keys sorted, every number that is an integer up to 2**53 written as an
  integer (so ``k3: 1`` and ``k3: 1.0`` agree), other floats by their shortest repr,
  ``-0.0`` as ``0``; ``description`` left out (prose that changes no signal);
* the content of a table reference's CSV, when the config uses one;
* the model version: ``hydrocli.__version__`` plus a hash of every source file that can
  change a stored signal or metric (the package without its presentation layers:
  ``cli.py``, ``cli_format.py``, ``plots.py``, ``api.py``, ``__main__.py`` and ``sweep/``).

Same key means the same stored signals, bit for bit (a sim run is deterministic in its
config and seed), which is what makes resume exact.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
import hydrocli

#: files and folders of hydrocli (paths under the package) that cannot change a result:
#: presentation and orchestration
PRESENTATION = ("cli", "sweep", "rig", "api.py", "__main__.py", "launch.py", "analysis/plots.py", "core/units.py")


def canonical(value):
    """A JSON-ready copy of ``value`` with numbers in one spelling (see the module docstring)."""
    t = type(value)  # (the exact types a config holds first: a sweep keys every point)
    if t is dict:
        return {str(k): canonical(value[k]) for k in sorted(value, key=str)}
    if t is str or t is bool or value is None:
        return value
    if t is float:
        if math.isfinite(value):
            return int(value) if value.is_integer() and abs(value) < 2**53 else value
        return repr(value)
    if t is int:
        return value
    if t is list:
        return [canonical(v) for v in value]
    return _canonical_other(value)


def _canonical_other(value):
    if isinstance(value, dict):
        return {str(k): canonical(value[k]) for k in sorted(value, key=str)}
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        f = float(value)
        if isinstance(value, int) and abs(value) >= 2**53:
            return int(value)
        if math.isfinite(f) and f.is_integer() and abs(f) < 2**53:
            return int(f)
        return repr(f) if not math.isfinite(f) else f
    return str(value)


def model_version() -> str:
    """``<version>+<12 hex>``: the package version and a hash of its computing sources (made
    once per process, about 17 ms; ``adopt_model_version``)."""
    if not _MODEL_VERSION:
        _MODEL_VERSION.append(_hash_sources())
    return _MODEL_VERSION[0]


#: this process's model version, once made (or adopted)
_MODEL_VERSION: list[str] = []


def adopt_model_version(version: str) -> None:
    """Take ``version`` as this process's model version instead of hashing the sources again:
    a local pool's worker, given its parent's (the same files, read a moment before the
    worker's code was imported: by the parent, or by the fork server it started)."""
    _MODEL_VERSION[:] = [version]


def _hash_sources() -> str:
    here = Path(hydrocli.__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(here.rglob("*.py")):
        rel = f.relative_to(here)
        if any(rel.as_posix() == s or rel.as_posix().startswith(s + "/") for s in PRESENTATION):
            continue
        h.update(rel.as_posix().encode())
        h.update(f.read_bytes())
    return f"{hydrocli.__version__}+{h.hexdigest()[:12]}"


def config_key(cfg, resolved: dict | None = None) -> str:
    """The point key (64 hex) of a validated ``ExperimentConfig`` (``resolved``: its
    ``cfg.resolved()``, when the caller has made it already)."""
    dump = dict(cfg.resolved() if resolved is None else resolved)
    dump.pop("description", None)
    doc = {"config": canonical(dump), "model": model_version()}
    if cfg.reference.kind == "table":
        # the bytes read at validation (a config validated without its file reads it here)
        doc["reference_table_sha256"] = cfg.table_sha256 or \
            hashlib.sha256(Path(cfg.reference.file).read_bytes()).hexdigest()
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def definition_key(keys) -> str:
    """Hash of a sweep's ordered point keys: a changed definition changes it."""
    return hashlib.sha256("\n".join(keys).encode()).hexdigest()
