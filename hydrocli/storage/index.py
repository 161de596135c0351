"""The runs index (what ``hydroservo list`` reads) and each run's tags-and-notes sidecar.

Standard library only: ``list`` (and ``rm``, ``tag``, ``note``) answer from here without
numpy, h5py or yaml when the index is fresh.  An entry that is missing or stale (its run
file's size or mtime changed) is read from the run folder by a function the caller hands in
(``list_runs(read=...)``; the package face hands in ``entries.read_entries``), so this module
never imports the readers.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from hydrocli.storage.folders import atomic_write, liveness, run_dirs
from hydrocli.storage.names import (FILENAME, INDEX, INDEX_FORMAT, META, PARTIAL, RUNNING, START, StoreError,
                                    utc_now_iso)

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
    _write(run_dir / META, json.dumps(meta, indent=1, ensure_ascii=False), durable=True)
    return meta


def _write(path: Path, text: str, durable: bool) -> None:
    try:
        atomic_write(path, text, durable=durable)
    except OSError as exc:
        raise StoreError(f"{path}: cannot write ({exc.strerror})") from None


# ================================================================ an entry: one row of `list`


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


def flatten(node, prefix: str = "") -> dict:
    """A nested mapping as dotted keys to its scalar leaves (``{"a": {"b": 1}}`` -> ``{"a.b": 1}``)."""
    out: dict = {}
    if isinstance(node, dict):
        for k, v in node.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(node, (str, int, float, bool)) or node is None:
        out[prefix[:-1]] = node
    return out


def has_run(run_dir: Path) -> bool:
    """True if the folder holds a run file or a start sidecar (else its entry is ``incomplete``)."""
    return (run_dir / FILENAME).is_file() or (run_dir / START).is_file()


def incomplete(run_dir: Path) -> RunEntry:
    """The entry of a run folder with neither a run file nor a start sidecar."""
    meta = read_meta(run_dir)
    what = "run.h5.partial only" if (run_dir / PARTIAL).exists() else "no run.h5"
    return RunEntry(run_dir.name, "incomplete", tags=meta["tags"], notes=meta["notes"],
                    problem=f"{what}: the run is still going, or stopped before it was stored")


# ================================================================ the index of a runs folder


def stamp(run_dir: Path) -> list | None:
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


def load(root: Path) -> dict:
    """The index of ``root`` (run id -> {"stamp", "entry"}); empty if missing or unreadable."""
    try:
        doc = json.loads((root / INDEX).read_text(encoding="utf-8"))
        if isinstance(doc, dict) and doc.get("format") == INDEX_FORMAT and isinstance(doc.get("runs"), dict):
            return doc["runs"]
    except (OSError, ValueError):
        pass
    return {}


def save(root: Path, index: dict) -> None:
    """Write the index of ``root`` (atomically: a concurrent writer can lose an update, never
    corrupt it; not fsynced: it is a cache, rebuilt from the run files); StoreError if the
    folder cannot take it."""
    _write(root / INDEX, json.dumps({"format": INDEX_FORMAT, "runs": index}), durable=False)


def cached_entry(run_dir: Path) -> RunEntry | None:
    """The index's entry of a run folder when it is fresh (so already read and vouched for), else None."""
    st = stamp(run_dir)
    entry = load(run_dir.parent).get(run_dir.name)
    if st is not None and isinstance(entry, dict) and entry.get("stamp") == st:
        try:
            return RunEntry.from_json(entry["entry"])
        except (KeyError, TypeError, AttributeError):
            return None
    return None


def put(run_dir: Path, entry: RunEntry) -> None:
    """Put the entry of a run folder into its runs folder's index (stamped now); nothing if the
    folder has no run file yet.  StoreError if the index cannot be written."""
    st = stamp(run_dir)
    if st is None:
        return
    index = load(run_dir.parent)
    index[run_dir.name] = {"stamp": st, "entry": entry.as_json()}
    save(run_dir.parent, index)


def put_many(root: Path, entries: list[RunEntry]) -> None:
    """Put the entries of several run folders of ``root`` into its index with one read and one
    write of it (a sweep's parent records its points' kept runs this way); an entry whose run
    file is not there is left out.  StoreError if the index cannot be written."""
    if not entries:
        return
    index = load(root)
    for e in entries:
        st = stamp(root / e.run_id)
        if st is not None:
            index[e.run_id] = {"stamp": st, "entry": e.as_json()}
    save(root, index)


def forget(root: Path, run_ids) -> None:
    """Drop the index entries of runs just deleted (``rm``), so the index does not carry them
    until the next full ``list``.  Never raises: the index is a cache."""
    try:
        index = load(root)
        gone = [r for r in run_ids if r in index]
        if gone:
            for r in gone:
                del index[r]
            save(root, index)
    except Exception:  # noqa: BLE001 - a cache that could not be updated
        pass


def list_runs(root: Path, limit: int | None, read: Callable[[list[Path]], dict[str, RunEntry]]) -> list[RunEntry]:
    """Every run folder under root, newest first, unreadable ones included (as such).

    Answers from the index file of the runs folder (``INDEX``); the folders whose entry is
    missing or stale (size or mtime changed) and that hold a run file or a start sidecar are
    read by ``read(folders)`` -> {run id: entry}, called once if at all.  With ``limit`` only
    the newest ``limit`` folders are looked at.  The index is rewritten atomically when it
    changed (a read-only folder is fine).
    """
    dirs = run_dirs(root)
    full = limit is None
    if limit is not None:
        dirs = dirs[:limit]
    index = load(root)
    changed = False
    out = []
    stamps = {d.name: stamp(d) for d in dirs}
    fresh: dict[str, RunEntry] = {}
    for d in dirs:
        entry = index.get(d.name)
        if stamps[d.name] is not None and isinstance(entry, dict) and entry.get("stamp") == stamps[d.name]:
            try:
                fresh[d.name] = RunEntry.from_json(entry["entry"])
            except (KeyError, TypeError, AttributeError):
                pass
    todo = [d for d in dirs if d.name not in fresh and (stamps[d.name] is not None or has_run(d))]
    got = read(todo) if todo else {}
    for d in dirs:
        if d.name in fresh:
            out.append(fresh[d.name])
            continue
        st = stamps[d.name]
        e = got.get(d.name) or incomplete(d)
        out.append(e)
        if st is not None:
            index[d.name] = {"stamp": st, "entry": e.as_json()}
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
            save(root, index)
        except StoreError:
            pass  # a read-only runs folder: list still works, just without the cache
    for e in out:
        e.path = root / e.run_id / FILENAME
        if e.status == RUNNING:  # a cached entry of a run whose writer has died since: crashed
            e.status = liveness(e.path, RUNNING)
            e.attrs["status"] = e.status
    return out
