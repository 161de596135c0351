"""The index entries of run folders read from their files, each file in a forked child with
a deadline, and the vouching of one run folder before it is read (``check_readable``).

Some damage to HDF5 metadata (a zeroed heap, for one) makes the HDF5 library loop forever
inside an attribute read: no exception, no way to interrupt it from Python.  So a run file
that the index has not vouched for is first read in a forked child with a deadline; a file
whose reading does not finish is reported as unreadable instead of hanging `list`/`show`.
"""

from __future__ import annotations

import multiprocessing
from pathlib import Path

import yaml

from hydrocli.storage import index, readers
from hydrocli.storage.folders import liveness
from hydrocli.storage.index import RunEntry, read_meta
from hydrocli.storage.names import FILENAME, RUNNING, StoreError


def entry_of(run_id: str, attrs: dict, metrics: dict, params: dict, meta: dict, problem: str = "") -> RunEntry:
    """The index entry of a run from its root attributes, metrics (name -> (value, units)),
    plant parameters (name -> value) and tags/notes sidecar: what ``entry`` read from the
    file, or what the writer has just stored.  The config text becomes dotted keys; only
    short scalar attributes are kept."""
    config = {}
    text = attrs.get("config", "")
    try:
        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
        config = index.flatten(yaml.load(text, Loader=loader)) if isinstance(text, str) and len(text) < 1 << 20 else {}
    except yaml.YAMLError:
        config = {}
    small = {k: v for k, v in attrs.items()
             if k != "config" and isinstance(v, (str, int, float, bool)) and len(str(v)) < 4096}
    return RunEntry(run_id, "damaged" if problem else str(attrs.get("status")), attrs=small,
                    metrics={k: (float(v), str(u)) for k, (v, u) in sorted(metrics.items())},
                    params=dict(sorted(params.items())), config=config, tags=meta["tags"], notes=meta["notes"],
                    problem=problem)


def entry(run_dir: Path) -> RunEntry:
    """Read one run folder into an index entry, in this process; never raises."""
    meta = read_meta(run_dir)
    if not index.has_run(run_dir):
        return index.incomplete(run_dir)
    try:
        attrs, metrics, params, problem = readers.read_file(run_dir / FILENAME)
    except StoreError as exc:
        return RunEntry(run_dir.name, "unreadable", tags=meta["tags"], notes=meta["notes"],
                        problem=str(exc).split(": ", 1)[-1])
    return entry_of(run_dir.name, attrs, metrics, params, meta, problem)


def _entries_child(dirs: list[str], conn) -> None:
    try:
        for d in dirs:
            conn.send((Path(d).name, entry(Path(d)).as_json()))
    finally:
        conn.close()


def read_entries(dirs: list[Path]) -> dict[str, RunEntry]:
    """``entry`` of each folder: those with a run file read in forked children with a deadline
    per file (see above), the others (a start sidecar at most: nothing that could hang) here."""
    out = {d.name: entry(d) for d in dirs if not (d / FILENAME).is_file()}
    files = [d for d in dirs if d.name not in out]
    if not files:
        return out
    try:
        ctx = multiprocessing.get_context("fork")
    except ValueError:  # no fork (not Linux/macOS): read in-process
        return {**out, **{d.name: entry(d) for d in files}}
    if multiprocessing.current_process().daemon:
        # a pool worker (hydroservo sweep) may not have children; it reads the runs it has just
        # written itself, so in-process reading is safe there
        return {**out, **{d.name: entry(d) for d in files}}
    todo = files
    while todo:
        recv, send = ctx.Pipe(duplex=False)
        child = ctx.Process(target=_entries_child, args=([str(d) for d in todo], send), daemon=True)
        child.start()
        send.close()
        done = 0
        try:
            for d in todo:
                if not recv.poll(readers.deadline(d / FILENAME)):
                    break
                name, doc = recv.recv()
                out[name] = RunEntry.from_json(doc)
                done += 1
        except (EOFError, OSError):
            pass
        child.kill()
        child.join()
        recv.close()
        if done < len(todo):  # the next file hung (or killed the reader): report it, go on
            bad = todo[done]
            meta = read_meta(bad)
            out[bad.name] = RunEntry(bad.name, "unreadable", tags=meta["tags"], notes=meta["notes"],
                                     problem="reading the file does not finish (damaged HDF5 metadata)")
            done += 1
        todo = todo[done:]
    return out


def check_readable(run_dir: Path) -> RunEntry:
    """The entry of one run folder, from the index if it is fresh, else read with a deadline."""
    e = index.cached_entry(run_dir)
    if e is not None:
        return e
    e = read_entries([run_dir])[run_dir.name]
    if e.status == RUNNING:
        e.status = liveness(run_dir / FILENAME, RUNNING)
    return e
