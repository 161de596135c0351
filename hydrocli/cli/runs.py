"""The bodies of the run-management commands: list, show, rerun, rm, tag, note.

cli.py declares the commands (arguments, help) and calls these; each prints its output
and returns the exit code, or raises the typer.Exit of ``output.fail`` with one line.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import typer

from hydrocli import storage  # its face: list, rm, tag, note load neither h5py nor numpy
from hydrocli.cli import output
from hydrocli.cli.output import fail
from hydrocli.core import units

EXIT_FAILED, EXIT_USAGE = 1, 2


def _duration(e: storage.RunEntry) -> str:
    a = e.attrs
    if not a:
        return "-"
    try:
        planned = float(a.get("duration_s", 0))
        done = int(a.get("ticks", 0)) / (float(a.get("rate_Hz", 1)) or 1.0)
    except (TypeError, ValueError):
        return "?"
    return f"{planned:g}s" if e.status == "complete" else f"{done:g}/{planned:g}s"


def list_runs(root: Path, limit: int, where: list[str], sort: str | None, json_out: bool) -> None:
    from hydrocli.cli import query
    from hydrocli.judge.metric_names import KEY_METRICS  # not hydrocli.judge.metrics: it imports numpy

    # -n alone reads only the newest n runs (the others are counted, not read); a filter or a
    # sort needs them all (from the index)
    everything = bool(where or sort)
    entries = storage.list_runs(root, limit=None if everything else limit)
    try:
        selected = query.select(entries, where, sort)
    except query.QueryError as exc:
        raise fail(str(exc), EXIT_USAGE, json_out)
    chosen = selected[:limit]
    if everything:
        more = len(selected) - len(chosen)
    else:  # (list_runs lists every run folder: so many are not shown)
        more = len(storage.run_dirs(root)) - len(chosen) if len(entries) >= limit else 0
    if json_out:
        typer.echo(output.dumps({"runs_dir": str(root), "runs": [_entry_json(e) for e in chosen],
                                 "truncated": more > 0}))
        return
    if not chosen:
        if entries:
            why = query.no_match(entries, where) if where else ""
            typer.echo(f"no run in {root}/ matches {' and '.join(where)}" + (f" ({why})" if why else ""))
        else:
            typer.echo(f"no runs in {root}/ (make one: hydroservo run ch2_open_loop_sine)")
        return
    wi = max(len("id"), *(len(e.run_id) for e in chosen))
    wn = max(len("name"), *(len(e.name) for e in chosen))
    wd = max(len("duration"), *(len(_duration(e)) for e in chosen))  # (an interrupted run's: 671.744/2000s)
    typer.echo(f"{'id':<{wi}}  {'name':<{wn}}  {'status':<11}  {'duration':>{wd}}  key metrics")
    for e in chosen:
        if e.problem:
            tail = e.problem
        else:
            tail = "  ".join(f"{k}={units.fmt(*e.metrics[k], of=k)}" for k in KEY_METRICS if k in e.metrics)
        tags = " ".join(f"[{k}={v}]" for k, v in e.tags.items())
        typer.echo(f"{e.run_id:<{wi}}  {e.name:<{wn}}  {e.status:<11}  {_duration(e):>{wd}}  {tail}"
                   + (f"  {tags}" if tags else ""))
    if where and len(selected) == len(entries) and (bare := query.bare_numbers(entries, where)):
        typer.echo(f"(every run matches: {bare})")
    if more > 0:
        ending = "s" if more > 1 else ""
        what = f"more match{'es' if more > 1 else ''}" if where else f"more run{ending}" if everything else \
            f"older run{ending} not shown"
        typer.echo(f"({more} {what}: -n {len(chosen) + more} lists them all)")


def _entry_json(e: storage.RunEntry) -> dict:
    a = e.attrs
    return {"id": e.run_id, "name": e.name, "status": e.status, "problem": e.problem,
            "created": a.get("created"), "duration_s": a.get("duration_s"), "ticks": a.get("ticks"),
            "ticks_planned": a.get("ticks_planned"), "verdict": a.get("stability"),
            "controller": a.get("controller"), "plant_model": a.get("plant_model"),
            "overrides": _json_list(a.get("overrides")), "tags": e.tags, "notes": e.notes,
            "metrics": {k: {"value": v, "units": u} for k, (v, u) in e.metrics.items()}}


def _json_list(text) -> list:
    try:
        v = json.loads(text) if isinstance(text, str) else []
    except ValueError:
        return []
    return v if isinstance(v, list) else []


# ---------------------------------------------------------------- show


#: root attributes shown by `show`, in this order (provenance first)
SHOWN = ("name", "status", "reason", "stability", "metrics_window", "created", "hydroservo_version", "git_commit",
         "git_dirty", "host", "python_version", "command_line", "overrides", "config_path", "config_file_sha256",
         "config_sha256", "reference_table_file", "reference_table_sha256", "signals_sha256", "rerun_of", "backend",
         "seed", "rig_plant", "rig_plant_sha256", "rig_plant_overrides", "rig_plant_is_config_plant")


def show(root: Path, run_id: str, params: bool, config_only: bool, json_out: bool) -> None:
    try:
        info = storage.info(root, run_id)
        pp = storage.load_plant_params(info.path) if (params or json_out) else {}
    except storage.StoreError as exc:
        raise fail(str(exc), EXIT_USAGE, json_out)
    a = info.attrs
    meta = storage.read_meta(info.path.parent)
    if config_only:
        typer.echo(str(a.get("config", "")), nl=False)
        return
    if json_out:
        doc = {"run_id": info.run_id, "path": str(info.path), "attrs": a, "tags": meta["tags"],
               "notes": meta["notes"],
               "metrics": {k: {"value": v, "units": u} for k, (v, u) in info.metrics.items()},
               "plant_params": {k: {"value": v, "units": u, "source": s} for k, (v, u, s) in pp.items()}}
        for k in ("overrides", "packages"):
            if isinstance(a.get(k), str):
                try:
                    doc["attrs"][k] = json.loads(a[k])
                except ValueError:
                    pass
        typer.echo(output.dumps(doc))
        return
    rows = [("run", info.run_id), ("file", str(info.path))]
    rows += [(k, str(a[k])) for k in SHOWN if k in a and str(a[k]) not in ("", "[]")]
    rows.append(("ticks", f"{a.get('ticks')} of {a.get('ticks_planned')}"))
    rows += [(f"tag {k}", v) for k, v in meta["tags"].items()]
    rows += [(f"note {n.get('at', '')}", str(n.get("text", ""))) for n in meta["notes"]]
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        typer.echo(f"{k:<{w}}  {v}")
    typer.echo("config:")
    typer.echo("\n".join("  " + line for line in str(a.get("config", "")).splitlines()))
    typer.echo("metrics:")
    if info.metrics:
        wm = max(len(k) for k in info.metrics)
        typer.echo("\n".join(f"  {k:<{wm}}  {units.fmt(v, u, of=k)}" for k, (v, u) in info.metrics.items()))
    else:
        typer.echo("  (no metrics)")
    if params:
        typer.echo("plant parameters:")
        wv = max(len(f"{v:.6g}") for v, _, _ in pp.values()) if pp else 0
        wu = max(len(u) for _, u, _ in pp.values()) if pp else 0
        for k, (v, u, s) in pp.items():
            typer.echo(f"  {k:<10} {v:<{wv}.6g}  {u:<{wu}}  {s}")


# ---------------------------------------------------------------- rerun


def rerun(root: Path, run_id: str, json_out: bool) -> int:
    """Run a stored run's resolved config again (with its stored table) and compare."""
    from hydrocli.run import finish, provenance, runner
    from hydrocli.config import ConfigError, from_yaml_text

    try:
        info = storage.info(root, run_id)
        table = storage.load_table(info.path)
        _, _, attrs = storage.load_signals(info.path)
    except storage.StoreError as exc:
        raise fail(str(exc), EXIT_USAGE, json_out)
    a = info.attrs
    try:
        cfg = from_yaml_text(str(a.get("config", "")), f"{info.run_id} (stored config)",
                             table=None if table is None else [tuple(r) for r in table])
    except ConfigError as exc:
        raise fail(str(exc), EXIT_USAGE, json_out)
    if cfg.reference.kind == "table" and table is None:
        raise fail(f"{info.run_id}: the run holds no reference table (made before tables were stored); "
                   f"run its config again with the CSV instead", EXIT_USAGE, json_out)
    src = provenance.Source(config_path=str(a.get("config_path", "")),
                            config_sha256=str(a.get("config_file_sha256", "")),
                            overrides=tuple(_json_list(a.get("overrides"))), rerun_of=info.run_id)
    try:
        out = runner.execute(cfg, root, source=src)
    except (ConfigError, storage.StoreError) as exc:
        raise fail(str(exc), EXIT_USAGE, json_out)
    finish.index(out)  # the next `list` reads the index
    old = str(attrs.get("signals_sha256", ""))
    with_sig = storage.load_signals(out.path)[2]
    new = str(with_sig.get("signals_sha256", ""))
    same = bool(old) and old == new
    code = {"complete": 0, "failed": EXIT_FAILED, "interrupted": 130}[out.status]
    if json_out:
        typer.echo(output.dumps({"run_id": out.run_id, "rerun_of": info.run_id, "path": str(out.path),
                                 "status": out.status, "identical": same, "signals_sha256": new}))
    else:
        typer.echo(f"run {out.run_id}  status {out.status}  (rerun of {info.run_id})")
        typer.echo(f"stored {out.path}")
        typer.echo(f"signals bit-identical to {info.run_id}: {'yes' if same else 'no'}")
    if code == 0 and not same:
        typer.echo(f"error: rerun {out.run_id} differs from {info.run_id} "
                   + ("(the original stored no checksum)" if not old else "(signals checksum)"), err=True)
        code = EXIT_FAILED
    return code


# ---------------------------------------------------------------- rm, tag, note


def rm(root: Path, run_ids: list[str], yes: bool) -> None:
    try:
        dirs = list(dict.fromkeys(storage.find_dir(root, r) for r in run_ids))
    except storage.StoreError as exc:
        raise fail(str(exc))
    if not yes:
        names = ", ".join(d.name for d in dirs[:3]) + (", ..." if len(dirs) > 3 else "")
        try:
            ok = typer.confirm(f"delete {len(dirs)} run{'s' if len(dirs) != 1 else ''} ({names})?", default=False,
                               err=True)
        except typer.Abort:
            typer.echo("", err=True)
            raise fail("rm: no answer (input closed); nothing deleted; pass --yes to delete without asking")
        if not ok:
            typer.echo("nothing deleted", err=True)
            return
    for d in dirs:
        try:
            storage.delete_run(d)
        except OSError as exc:
            raise fail(f"rm: {d}: cannot delete ({exc.strerror})", EXIT_FAILED)
        typer.echo(f"deleted {d}")


_TAG_KEY = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$")


def tag(root: Path, run_id: str, pairs: list[str], note: str | None) -> None:
    try:
        d = storage.find_dir(root, run_id)
    except storage.StoreError as exc:
        raise fail(str(exc))
    tags: dict[str, str | None] = {}
    for p in pairs:
        key, eq, value = p.partition("=")
        if not eq or not _TAG_KEY.match(key):
            raise fail(f"tag {p[:80]!r}: expected KEY=VALUE (KEY: letters, digits, '_', '-', '.'; "
                       "KEY= removes the tag)")
        if len(value) > 1000:
            raise fail(f"tag {key}: the value has {len(value)} characters (allowed: <= 1000)")
        tags[key] = value if value else None
    if note is not None and not note.strip():
        raise fail("note: empty text")
    if not tags and note is None:
        meta = storage.read_meta(d)
    else:
        try:
            meta = storage.update_meta(d, tags, note)
        except storage.StoreError as exc:
            raise fail(str(exc), EXIT_FAILED)
    for k, v in meta["tags"].items():
        typer.echo(f"{k}={v}")
    if note is not None or not tags:
        for n in meta["notes"]:
            typer.echo(f"note {n.get('at', '')}  {n.get('text', '')}")


def note(root: Path, run_id: str, text: str | None) -> None:
    try:
        d = storage.find_dir(root, run_id)
    except storage.StoreError as exc:
        raise fail(str(exc))
    if text is not None:
        if not text.strip():
            raise fail("note: empty text")
        if len(text) > 10000:
            raise fail(f"note: {len(text)} characters (allowed: <= 10000)")
        try:
            meta = storage.update_meta(d, None, text)
        except storage.StoreError as exc:
            raise fail(str(exc), EXIT_FAILED)
    else:
        meta = storage.read_meta(d)
    for n in meta["notes"]:
        typer.echo(f"{n.get('at', '')}  {n.get('text', '')}")


__all__ = ["list_runs", "show", "rerun", "rm", "tag", "note"]
