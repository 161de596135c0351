"""Where runs are, their tags and notes, and the index ``hydroservo list`` reads: no numpy,
no h5py, no yaml at import.

``hydroservo list`` (and ``rm``, ``tag``, ``note``) must start in a few tens of milliseconds
(issue 8: under 0.3 s whole-process), so everything they need when the runs index is fresh
lives here: the folder layout (``resolve_root``, ``find_dir``), a writer's liveness (its
``run.lock``), the ``meta.json`` sidecar, and the index (``RunEntry``, ``list_runs``).  A run
whose entry is stale or missing is read with h5py by ``hydrocli.storage.store`` (imported then, and
only then).  ``hydrocli.storage.store`` re-exports every name here: code outside ``list`` keeps using
``store.X``.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

FILENAME = "run.h5"
LOCKNAME = "run.lock"
#: the start sidecar: a run's start attributes and plant parameters (JSON), written before its
#: first tick and removed once the final file is in place; a run whose streamed file was never
#: made (a short simulation writes only its final file) is listed and shown from it
START = "run.start.json"
RUNNING, CRASHED = "running", "crashed"


class StoreError(LookupError):
    """Unknown run id or unreadable run: one line for the user (exit code 2)."""


# ================================================================ is its writer alive


def writer_alive(run_dir: Path) -> bool:
    """True while a live process holds the run's ``run.lock`` (see hydrocli.storage.store's docstring)."""
    lock = run_dir / LOCKNAME
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return False
    try:
        import fcntl

        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        except OSError:
            return False
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except ImportError:
        return True
    finally:
        os.close(fd)


def liveness(path: Path, stored_status: str) -> str:
    """The status a reader reports: ``running`` in a file whose writer is gone reads ``crashed``."""
    if stored_status == RUNNING and not writer_alive(Path(path).parent):
        return CRASHED
    return stored_status


# ================================================================ reading: where runs are, which run


#: the statuses a run file may have (written last, by write_run)
STATUSES = ("complete", "failed", "interrupted")
#: the sidecar of a run folder: tags and notes, changed without touching run.h5
META = "meta.json"
#: the index of a runs folder (hydroservo list), rebuilt entry by entry when stale
INDEX = ".hydroservo-index.json"
INDEX_FORMAT = 1
#: the longest run id (a folder name) [characters]
MAX_ID = 200


def resolve_root(given: Path | str | None = None, cwd: Path | None = None) -> Path:
    """The runs folder: ``given`` (--runs-dir), else $HYDROSERVO_RUNS, else the nearest
    ``runs/`` folder in the working directory or above it (as git finds its repository),
    else ``./runs`` (created by the first run)."""
    if given is not None and str(given) != "":
        return Path(given)
    env = os.environ.get("HYDROSERVO_RUNS")
    if env:
        return Path(env)
    here = Path(cwd or Path.cwd()).absolute()
    for d in (here, *here.parents):
        if (d / "runs").is_dir():
            return d / "runs"
    return here / "runs"


#: folders of a runs folder that hold no run: sweep state (hydrocli.sweep) and plot overlays
NOT_RUNS = frozenset({"sweeps", "overlays"})


def _run_dirs(root: Path) -> list[Path]:
    """Run folders of root, newest first (ids sort by creation time)."""
    try:
        return sorted((d for d in root.iterdir() if not d.name.startswith(".") and d.name not in NOT_RUNS
                       and d.is_dir()), reverse=True)
    except OSError:
        return []


#: the run id that means the newest run of a runs folder (ids sort by creation time)
LATEST = "latest"


def find_dir(root: Path, run_id: str) -> Path:
    """The folder of a run: its id, a unique prefix of it, ``latest`` (the newest run in
    ``root``), or a path to the folder or its file."""
    if not run_id or len(run_id) > 4 * MAX_ID or "\0" in run_id:
        raise StoreError(f"run id {_short(run_id)}: not a run id (see 'hydroservo list')")
    try:
        p = Path(run_id)
        if p.suffix in (".h5", ".partial") and p.is_file():
            return p.parent
        if p.is_dir() and ((p / FILENAME).is_file() or (p / (FILENAME + ".partial")).exists()
                           or (p / START).is_file()):
            return p
    except OSError:
        pass
    if run_id == LATEST and not (root / LATEST).is_dir():
        # (only folders that hold a run: other tools keep their own folders here too)
        dirs = [d for d in _run_dirs(root) if any((d / f).exists() for f in (FILENAME, FILENAME + ".partial", START))]
        if not dirs:
            raise StoreError(f"run 'latest': no runs in {root}/ yet (make one: hydroservo run ch2_open_loop_sine)")
        return dirs[0]
    if "/" in run_id or "\\" in run_id or run_id in (".", "..") or run_id.startswith("."):
        raise StoreError(f"run id {_short(run_id)}: not a run id (see 'hydroservo list')")
    if len(run_id) > MAX_ID:
        raise StoreError(f"run id {_short(run_id)}: longer than any run id ({len(run_id)} characters; "
                         f"allowed: <= {MAX_ID})")
    try:
        if (root / run_id).is_dir():
            return root / run_id
    except OSError as exc:
        raise StoreError(f"run id {_short(run_id)}: {exc.strerror}") from None
    matches = [d for d in _run_dirs(root) if d.name.startswith(run_id)]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        names = ", ".join(m.name for m in sorted(matches)[:3])
        raise StoreError(f"run id {run_id!r} is ambiguous in {root}/ ({names}{', ...' if len(matches) > 3 else ''})")
    raise StoreError(f"run id {run_id!r}: no such run in {root}/ (see 'hydroservo list')")


def find(root: Path, run_id: str, started: bool = False) -> Path:
    """Path of a run's file (see ``find_dir``); StoreError if the run has none.  With
    ``started``, also the path of a run that has only its start sidecar (``START``: running
    before its first hand-over, or crashed then), which ``info``, ``show`` and ``watch`` read."""
    d = find_dir(root, run_id)
    f = d / FILENAME
    if not f.is_file() and not (started and (d / START).is_file()):
        raise StoreError(f"run {d.name}: no {FILENAME} (the run is still going, or stopped before it was stored)")
    return f


def _short(text: str, limit: int = 60) -> str:
    r = repr(text)
    return r if len(r) <= limit else r[: limit - 4] + " ..."


# ================================================================ the sidecar: tags and notes


def read_meta(run_dir: Path) -> dict:
    """{"tags": {key: value}, "notes": [{"at": ISO time, "text": ...}]} of a run folder."""
    try:
        doc = json.loads((run_dir / META).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {"tags": {}, "notes": []}
    if not isinstance(doc, dict):
        return {"tags": {}, "notes": []}
    tags = doc.get("tags") if isinstance(doc.get("tags"), dict) else {}
    notes = [n for n in doc.get("notes", []) if isinstance(n, dict)] if isinstance(doc.get("notes"), list) else []
    return {"tags": {str(k): str(v) for k, v in tags.items()}, "notes": notes}


def update_meta(run_dir: Path, tags: dict[str, str | None] | None = None, note: str | None = None) -> dict:
    """Set (value) or remove (None) tags and append a note; written atomically next to run.h5,
    so a reader of run.h5 is never disturbed.  StoreError if the folder cannot be written."""
    meta = read_meta(run_dir)
    for k, v in (tags or {}).items():
        if v is None:
            meta["tags"].pop(k, None)
        else:
            meta["tags"][k] = v
    if note:
        meta["notes"].append({"at": utc_now_iso(), "text": note})
    _atomic_write(run_dir / META, json.dumps(meta, indent=1, ensure_ascii=False))
    return meta


def _atomic_write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise StoreError(f"{path}: cannot write ({exc.strerror})") from None


# ================================================================ the index: what `list` reads


@dataclass
class RunEntry:
    """One row of ``hydroservo list``: what the index keeps of a run folder."""

    run_id: str
    status: str                      # complete | failed | interrupted | unreadable | damaged | incomplete
    attrs: dict = field(default_factory=dict)      # scalar root attributes (no config text)
    metrics: dict = field(default_factory=dict)    # name -> (value, units)
    params: dict = field(default_factory=dict)     # plant parameter -> value
    config: dict = field(default_factory=dict)     # resolved config, flattened to dotted keys
    tags: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    problem: str = ""
    path: Path | None = None                       # the run file (set by list_runs; not in the index)

    @property
    def name(self) -> str:
        return str(self.attrs.get("name", self.run_id.partition("_")[2]))

    def as_json(self) -> dict:
        return {"run_id": self.run_id, "status": self.status, "attrs": self.attrs,
                "metrics": {k: list(v) for k, v in self.metrics.items()}, "params": self.params,
                "config": self.config, "tags": self.tags, "notes": self.notes, "problem": self.problem}

    @classmethod
    def from_json(cls, d: dict) -> "RunEntry":
        return cls(run_id=d["run_id"], status=d["status"], attrs=d.get("attrs", {}),
                   metrics={k: tuple(v) for k, v in d.get("metrics", {}).items()}, params=d.get("params", {}),
                   config=d.get("config", {}), tags=d.get("tags", {}), notes=d.get("notes", []),
                   problem=d.get("problem", ""))


def _flatten(node, prefix: str = "") -> dict:
    out: dict = {}
    if isinstance(node, dict):
        for k, v in node.items():
            out.update(_flatten(v, f"{prefix}{k}."))
    elif isinstance(node, (str, int, float, bool)) or node is None:
        out[prefix[:-1]] = node
    return out


def _entry(run_dir: Path) -> RunEntry:
    """Read one run folder into an index entry; never raises.  A run file (or a start
    sidecar) is read by ``hydrocli.storage.store`` (h5py, imported here only when needed)."""
    meta = read_meta(run_dir)
    f = run_dir / FILENAME
    if not f.is_file() and not (run_dir / START).is_file():
        what = "run.h5.partial only" if (run_dir / (FILENAME + ".partial")).exists() else "no run.h5"
        return RunEntry(run_dir.name, "incomplete", tags=meta["tags"], notes=meta["notes"],
                        problem=f"{what}: the run is still going, or stopped before it was stored")
    from hydrocli.storage.store import _read

    try:
        attrs, metrics, params, problem = _read(f)
    except StoreError as exc:
        return RunEntry(run_dir.name, "unreadable", tags=meta["tags"], notes=meta["notes"],
                        problem=str(exc).split(": ", 1)[-1])
    return _entry_of(run_dir.name, attrs, metrics, params, meta, problem)


def _entry_of(run_id: str, attrs: dict, metrics: dict, params: dict, meta: dict, problem: str = "") -> RunEntry:
    """The index entry of a run from its root attributes, metrics (name -> (value, units)),
    plant parameters (name -> value) and tags/notes sidecar: what ``_entry`` read from the
    file, or what ``record`` was given by the writer.  The config text becomes dotted keys;
    only short scalar attributes are kept."""
    import yaml

    config = {}
    text = attrs.get("config", "")
    try:
        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
        config = _flatten(yaml.load(text, Loader=loader)) if isinstance(text, str) and len(text) < 1 << 20 else {}
    except yaml.YAMLError:
        config = {}
    small = {k: v for k, v in attrs.items()
             if k != "config" and isinstance(v, (str, int, float, bool)) and len(str(v)) < 4096}
    return RunEntry(run_id, "damaged" if problem else str(attrs.get("status")), attrs=small,
                    metrics={k: (float(v), str(u)) for k, (v, u) in sorted(metrics.items())},
                    params=dict(sorted(params.items())), config=config, tags=meta["tags"], notes=meta["notes"],
                    problem=problem)


def _stamp(run_dir: Path) -> list | None:
    """What makes an index entry stale: the file's and the sidecar's size and mtime."""
    out = []
    for name in (FILENAME, META):
        try:
            st = os.stat(run_dir / name)
            out += [st.st_mtime_ns, st.st_size]
        except OSError:
            if name == FILENAME:
                return None  # no file yet: never cached (it may appear any moment)
            out += [0, 0]
    return out


def _load_index(root: Path) -> dict:
    try:
        doc = json.loads((root / INDEX).read_text(encoding="utf-8"))
        if isinstance(doc, dict) and doc.get("format") == INDEX_FORMAT and isinstance(doc.get("runs"), dict):
            return doc["runs"]
    except (OSError, ValueError):
        pass
    return {}


def _save_index(root: Path, index: dict) -> None:
    """Write the index of ``root`` (atomically: a concurrent writer can lose an update, never
    corrupt it); StoreError if the folder cannot take it."""
    _atomic_write(root / INDEX, json.dumps({"format": INDEX_FORMAT, "runs": index}))


def record(run_dir: Path, attrs: dict | None = None, metrics: dict | None = None,
           params: dict | None = None) -> None:
    """Put the entry of a run this process has just stored into its runs folder's index
    (``hydroservo run``, ``rerun``), so the next ``list`` answers from the index without
    opening the file (and without importing h5py).  ``attrs``, ``metrics`` (name -> (value,
    units)) and ``params`` (name -> value) are what the writer has just stored (the root
    attributes with ``signals_sha256``; ``runner.Outcome``): the entry is made from them as
    ``_entry`` makes it from the file, without reading it back (that costs 20-40 ms); without
    them the file is read.  Never raises: the index is a cache, and ``list`` mends a missing
    entry."""
    try:
        stamp = _stamp(run_dir)
        if stamp is None:
            return
        if attrs is None or attrs.get("status") not in STATUSES or not attrs.get("signals_sha256"):
            entry = _entry(run_dir)
        else:
            entry = _entry_of(run_dir.name, attrs, metrics or {}, params or {}, read_meta(run_dir))
        index = _load_index(run_dir.parent)
        index[run_dir.name] = {"stamp": stamp, "entry": entry.as_json()}
        _save_index(run_dir.parent, index)
    except Exception:  # noqa: BLE001 - a cache that could not be updated
        pass


def forget(root: Path, run_ids) -> None:
    """Drop the index entries of runs just deleted (``rm``), so the index does not carry them
    until the next full ``list``.  Never raises: the index is a cache."""
    try:
        index = _load_index(root)
        gone = [r for r in run_ids if r in index]
        if gone:
            for r in gone:
                del index[r]
            _save_index(root, index)
    except Exception:  # noqa: BLE001 - a cache that could not be updated
        pass


def list_runs(root: Path, limit: int | None = None) -> list[RunEntry]:
    """Every run folder under root, newest first, unreadable ones included (as such).

    Reads the index file of the runs folder (``INDEX``) and only the run files whose entry
    is missing or stale (size or mtime changed); with ``limit`` only the newest ``limit``
    folders are looked at.  The index is rewritten atomically when it changed (a
    concurrent writer can lose an update, never corrupt it; a read-only folder is fine).
    """
    dirs = _run_dirs(root)
    full = limit is None
    if limit is not None:
        dirs = dirs[:limit]
    index = _load_index(root)
    changed = False
    out = []
    stamps = {d.name: _stamp(d) for d in dirs}
    fresh: dict[str, RunEntry] = {}
    for d in dirs:
        cached = index.get(d.name)
        if stamps[d.name] is not None and isinstance(cached, dict) and cached.get("stamp") == stamps[d.name]:
            try:
                fresh[d.name] = RunEntry.from_json(cached["entry"])
            except (KeyError, TypeError, AttributeError):
                pass
    stale = [d for d in dirs if d.name not in fresh and stamps[d.name] is not None]
    read = {}
    if stale:  # only now h5py (hydrocli.storage.store): a fresh index is answered without it
        from hydrocli.storage import store

        read = store._read_entries(stale)
    for d in dirs:
        if d.name in fresh:
            out.append(fresh[d.name])
            continue
        stamp = stamps[d.name]
        e = read.get(d.name) or _entry(d)  # no run.h5: nothing that could hang
        out.append(e)
        if stamp is not None:
            index[d.name] = {"stamp": stamp, "entry": e.as_json()}
            changed = True
        elif d.name in index:
            del index[d.name]
            changed = True
    if full:
        names = {d.name for d in dirs}
        for gone in [k for k in index if k not in names]:
            del index[gone]
            changed = True
    if changed:
        try:
            _save_index(root, index)
        except StoreError:
            pass  # a read-only runs folder: list still works, just without the cache
    for e in out:
        e.path = root / e.run_id / FILENAME
        if e.status == RUNNING:  # a cached entry of a run whose writer has died since: crashed
            e.status = liveness(e.path, RUNNING)
            e.attrs["status"] = e.status
    return out


def utc_now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z")

