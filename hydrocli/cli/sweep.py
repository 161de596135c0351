"""``hydroservo sweep``: run, resume, inspect and plot batch sweeps (bodies of the commands).

``hydroservo sweep CONFIG|SWEEP.yaml [OVERRIDES]`` is ``hydroservo sweep run ...``.
"""

from __future__ import annotations

import difflib
import json
import re
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from hydrocli.cli.output import error_json
from hydrocli.core import helptext as cli_format
from hydrocli.sweep import server

EXIT_USAGE = 2


class _DefaultRun(cli_format.HelpGroup):
    """``sweep CONFIG ...`` means ``sweep run CONFIG ...`` (the first word is not a command), and
    so does ``sweep -e dask CONFIG ...`` (options of ``run`` first, no command named after them)."""

    def parse_args(self, ctx, args):
        # (``sweep --runs-dir DIR status``: the option every command has, given before the command's name)
        rest = server.after_options(args)
        if len(rest) < len(args) and rest and rest[0] in self.commands:
            args = [rest[0], *args[:len(args) - len(rest)], *rest[1:]]
        if args and args[0] not in self.commands and (
                not args[0].startswith("-") or
                (args[0] not in ctx.help_option_names and not any(a in self.commands for a in args))):
            near = difflib.get_close_matches(args[0], [c for c in self.commands if c != "run"], 1, 0.75) \
                if not args[0].startswith("-") and not Path(args[0]).exists() else []
            if near:  # (a misspelt command, not a config: 'sweep stauts')
                typer.echo(f"error: {args[0]!r}: no such command of hydroservo sweep, nor a config file "
                           f"(did you mean 'hydroservo sweep {near[0]}'?)", err=True)
                raise typer.Exit(EXIT_USAGE)
            args = ["run", *args]
        return super().parse_args(ctx, args)


app = typer.Typer(
    cls=_DefaultRun, no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
    rich_markup_mode=None,  # (plain help text: '[default: ...]' shows, hydrocli.cli)
    context_settings=cli_format.CONTEXT,
    help="Batch sweeps: a grid of overrides or a sweep file, resumable, on local cores or Dask.\n\n"
    "hydroservo sweep CONFIG|SWEEP.yaml [OVERRIDES] is 'hydroservo sweep run'.\n\n"
    "Example:  hydroservo sweep configs/rig_ch4_pressure_tracking.yaml k3=250,500,1000 "
    "'k4=range(500,3000,500)'")

RunsDir = Annotated[Optional[Path], typer.Option(
    "--runs-dir", envvar="HYDROSERVO_RUNS", metavar="DIR", show_default=False,
    help="Where runs are stored (default: $HYDROSERVO_RUNS, else the nearest runs/ folder here or above, "
         "else ./runs).")]


def _column(name: str, columns: list[str], json_out: bool = False) -> str:
    """The table column ``name`` means: itself, or the one swept setting whose path ends with it
    (``k3``: controller.gains.k3, as the sweep's command line takes it); else one line, exit 2."""
    from hydrocli.sweep.table import named

    hits = named(name, columns)
    if len(hits) == 1:
        return hits[0]
    if len(hits) > 1:
        raise _fail(f"--columns: {name!r}: ambiguous; it names {', '.join(hits)} (give the full name)",
                    json_out=json_out)
    close = difflib.get_close_matches(name, columns, n=1)
    raise _fail(f"--columns: {name!r}: no such column" + (f"; did you mean {close[0]}?" if close else "")
                + f" (allowed: {', '.join(columns)})", json_out=json_out)


def _word(v) -> str:
    """A setting's value as the override grammar spells it (true, false, null)."""
    return "null" if v is None else str(v).lower() if isinstance(v, bool) else str(v)


def _points(n: int) -> str:
    return f"{n} point{'' if n == 1 else 's'}"


def _safe(v) -> str:
    """A value as it may stand in a file name (``k4=1000``, ``estimator=lpd``)."""
    text = f"{v:g}" if isinstance(v, float) else str(v)
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", text)


def _runs(runs_dir: Optional[Path]) -> Path:
    """The runs folder, as every command finds it (hydrocli.storage.resolve_root), absolute."""
    from hydrocli.storage import not_a_folder, resolve_root

    root = resolve_root(runs_dir)
    why = not_a_folder(root, runs_dir)
    if why:
        raise _fail(why)
    return root.resolve()


def _fail(msg: str, code: int = EXIT_USAGE, json_out: bool = False) -> typer.Exit:
    """Print ``error: msg`` on stderr, and under --json the JSON error object on stdout
    (hydrocli.cli.output.error_json); returns the typer.Exit to raise."""
    typer.echo(f"error: {msg}", err=True)
    if json_out:
        typer.echo(error_json(msg, code))
    return typer.Exit(code)


def _executor(name: str, workers: int | None, scheduler: str | None, timeout: float | None,
              json_out: bool = False):
    from hydrocli.sweep.executors import DaskExecutor, LocalPool
    from hydrocli.sweep.manifest import SweepError

    if name not in ("local", "dask"):
        raise _fail(f"--executor: got {name!r} (allowed: local, dask)", json_out=json_out)
    if name == "dask":
        if timeout is not None:
            raise _fail("--timeout: the Dask executor cannot stop a running point (allowed with --executor local)",
                        json_out=json_out)
        try:
            return DaskExecutor(scheduler, workers)
        except SweepError as exc:  # (Dask not installed)
            raise _fail(str(exc), json_out=json_out)
    if scheduler:
        raise _fail("--scheduler: only with --executor dask", json_out=json_out)
    return LocalPool(workers, timeout)


@app.command("run")
def run_cmd(
    target: Annotated[Path, typer.Argument(help="An experiment config (then give axes as overrides) or a sweep "
                                                "file, e.g. sweeps/ch4_k3_k4_map.yaml.", show_default=False,
                                           metavar="TARGET")],
    overrides: Annotated[Optional[list[str]], typer.Argument(metavar="KEY=VALUE...",
        help="Hydra's override grammar: KEY=VALUE (+KEY=, ++KEY=, ~KEY) fixed; KEY=a,b,c, KEY='choice(a,b)', "
             "KEY='range(start,stop,step)' (stop excluded) or KEY='sort(...)' axes; a key may be its last parts "
             "(k3).", show_default=False)] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Sweep id [default: the sweep file's name, or "
                                                "the config file's, without .yaml].", show_default=False)] = None,
    executor: Annotated[str, typer.Option("--executor", "-e", help="local (a pool of worker processes) or dask.")]
    = "local",
    workers: Annotated[Optional[int], typer.Option("--workers", "-j", min=1, help="Worker processes "
                                                   "[default: one per core].", show_default=False)] = None,
    scheduler: Annotated[Optional[str], typer.Option("--scheduler", help="Dask scheduler address, e.g. "
                                                     "tcp://10.0.0.5:8786 [default: a LocalCluster].",
                                                     show_default=False)] = None,
    timeout: Annotated[Optional[float], typer.Option("--timeout", min=0.001, help="Seconds a point may take "
                                                     "before its worker is killed (local pool).",
                                                     show_default=False)] = None,
    extend: Annotated[bool, typer.Option("--extend", help="Accept a changed definition: keep every stored point "
                                                          "and add the new ones.")] = False,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="Rerun points that raised, timed out or "
                                                                      "killed their worker.")] = False,
    keep: Annotated[Optional[str], typer.Option("--keep", help="What each point keeps on disk: all (its run "
                                                "file), preview (decimated signals) or none (its row: metrics, "
                                                "verdict, checksum); a failed or not-stable point keeps its run "
                                                "file whatever this says [default: the sweep file's keep:, "
                                                "else none].", show_default=False)] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON summary (no progress).")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="List the points (and which already have a result) "
                                                            "without running them.")] = False,
    progress: Annotated[bool, typer.Option(help="Progress with ETA on stderr (only on a terminal).")] = True,
    runs_dir: RunsDir = None,
):
    """Run a sweep, or resume it: only points without a result run, none twice.

    Overrides are Hydra's grammar, read by Hydra's parser: values typed as Hydra types
    them (1e3 a float, 010 a string), a,b,c / choice() / range() / sort() sweeps;
    interpolation ${...}, key@package, glob(), interval(), shuffle() and tag() are
    refused with a reason.  The first 1,000 points are validated before any runs (one that
    does not validate refuses the sweep); the others are made as the workers take them,
    and one of those that does not validate is a failed point (--dry-run validates all
    first).  Each is keyed by a hash of its resolved config and the model version; the
    same command again runs only what is missing (after Ctrl-C or a kill), and refuses a
    changed definition unless --extend;
    a subset of a stored sweep's points is reported alone (the table files keep every
    stored point).  Results:
    runs/sweeps/NAME/table.csv, table.jsonl (pandas.read_json(path, lines=True,
    precise_float=True)) and, with pyarrow installed, table.parquet.  --keep says what each
    point keeps: a kept point is an ordinary run (hydroservo list/show/plot); any point's
    run comes back on demand, checked against its recorded checksum: hydroservo sweep
    regenerate NAME POINT.

    A sweep file (TARGET, a YAML file with a config: key) says what a command line cannot:
    config, set (fixed overrides), grid (crossed axes), zip (values that go together),
    points (explicit ones), random (seeded draws), metrics (the table's columns), plot
    (metric, x, y, kind, where) and keep; the shipped ones are in sweeps/, the format in
    docs/sweeps.md.

    Exit 0 all points complete, 3 some failed (raised, timed out, killed their worker,
    or the run failed, e.g. diverged), 130 interrupted.

    Examples:

      hydroservo sweep configs/rig_ch4_pressure_tracking.yaml k3=250,500,1000 'k4=range(500,3000,500)'

      hydroservo sweep configs/rig_ch4_pressure_tracking.yaml k3=250,500 --dry-run

      hydroservo sweep sweeps/ch4_k3_k4_map.yaml -j 2

      hydroservo sweep sweeps/ch4_k3_k4_map.yaml --executor dask --scheduler tcp://HOST:8786
    """
    runs_dir = _runs(runs_dir)
    ex = _executor(executor, workers, scheduler, timeout, json_out)
    if keep is not None and keep not in ("all", "preview", "none"):
        raise _fail(f"--keep: got {keep!r} (allowed: all, preview, none)", json_out=json_out)
    if not dry_run and hasattr(ex, "start"):
        # the local pool's workers start numba (about 0.1 s of CPU each) while this process reads
        # the sweep; a sweep that stops before its points run discards them (run_sweep closes them).
        # (Forked from the fork server, hydrocli.sweep.server, they have it already: nothing starts.)
        ex.start(runs_dir)
    try:
        _run(ex, target, overrides, name, extend, retry_failed, keep, json_out, dry_run, progress, runs_dir)
    finally:
        if hasattr(ex, "close"):
            ex.close()


def _run(ex, target, overrides, name, extend, retry_failed, keep, json_out, dry_run, progress, runs_dir):
    """The body of ``sweep run`` (its workers, if any, started)."""
    from hydrocli.config import ConfigError
    from hydrocli.run.interrupt import Guard
    from hydrocli.storage import StoreError
    from hydrocli.sweep import spec as _spec
    from hydrocli.sweep.manifest import SweepError
    from hydrocli.sweep.run import run_sweep

    try:
        spec = _spec.load(target, overrides or [], name)
        if dry_run:
            spec.build()
    except ConfigError as exc:
        raise _fail(str(exc), json_out=json_out)
    if dry_run:
        _dry_run(spec, runs_dir, json_out, extend)
        return
    show_bar = progress and not json_out and sys.stderr.isatty()
    try:
        # Ctrl-C and SIGTERM while the points run raise KeyboardInterrupt (the process entry's
        # handlers would end the process at once): the pool SIGTERMs its busy workers, keeps
        # their interrupted runs, and the sweep is reported as interrupted (exit 130)
        with Guard():
            if show_bar:
                res = _with_bar(spec, runs_dir, ex, extend, retry_failed, keep)
            else:
                res = run_sweep(spec, runs_dir, ex, extend=extend, retry_failed=retry_failed, keep=keep)
    except (ConfigError, SweepError, StoreError) as exc:
        raise _fail(str(exc), json_out=json_out)
    except KeyboardInterrupt as exc:  # before the points went out, or a second one: typer would say nothing
        way = "SIGTERM" if getattr(exc, "way_out", "sigint") == "sigterm" else "Ctrl-C"
        typer.echo(f"interrupted ({way}): finished points are kept; run the same command to resume", err=True)
        raise typer.Exit(130)
    counts = ", ".join(f"{v} {k}" for k, v in sorted(res.counts.items()))
    if json_out:
        typer.echo(json.dumps({"sweep": res.name, "path": str(res.path), "points": len(res.table.rows),
                               "stored_points": res.stored,
                               "ran": res.ran, "skipped": res.skipped, "adopted": res.adopted,
                               "failed": res.failed, "invalid": res.invalid, "to_make": res.to_make,
                               "interrupted": res.interrupted, "counts": res.counts, "left_runs": res.left_runs,
                               "wall_s": res.wall_s, "startup_s": res.startup_s,
                               "distinct_signals": res.distinct_signals,
                               "table": str(res.path / "table.csv"), "exit_code": res.exit_code}))
    else:
        state = "interrupted" if res.interrupted else "done"
        more = f" (and up to {res.to_make} more to make when it runs again)" if res.to_make else ""
        typer.echo(f"sweep {res.name}: {state}; {_points(len(res.table.rows))}{more} ({counts}); ran {res.ran}, "
                   f"already had {res.skipped}" + (f", adopted {res.adopted}" if res.adopted else "")
                   + f"; {res.wall_s:.1f} s")
        more = res.stored - len(res.table.rows)
        typer.echo(f"table {res.path / 'table.csv'}" + (f" (every stored point: these {len(res.table.rows)} and "
                                                        f"{more} more)" if more > 0 else ""))
        done = len(res.table.rows) - res.failed
        if res.distinct_signals == 1 and done > 1 and not res.interrupted:  # (a sweep that varies nothing that matters)
            seed = "seed" in spec.swept_keys
            typer.echo(f"note: all {done} points gave the same signals, bit for bit: what this sweep varies changes "
                       "no signal here" + ("; seed draws only the sensors' noise (and a virtual rig's): with the "
                                         "sensors off, or without noise, every seed is the same run" if seed else ""),
                       err=True)
        if res.left_runs:  # (the data of an interrupted attempt is never deleted unasked)
            ids = res.left_runs
            typer.echo(f"note: {len(ids)} interrupted run(s) of earlier attempts at these points stay in the runs "
                       f"folder; 'hydroservo rm {' '.join(ids[:2])}{' ...' if len(ids) > 2 else ''}' removes them",
                       err=True)
        weaker = {"all": ("none", "preview"), "preview": ("none",)}.get(keep or "", ())
        less = sum(1 for r in res.table.rows if r.get("kept") in weaker)
        if less:  # (--keep is what the points a command runs keep: the stored ones keep what they kept)
            typer.echo(f"note: {less} stored point(s) kept less than --keep {keep} (their rows were made before); "
                       f"'hydroservo sweep regenerate {res.name} POINT' makes a point's run again", err=True)
        if res.failed:
            # (--retry-failed reruns those without a result; a point whose config does not validate stays so)
            retry = not retry_failed and res.failed > res.invalid
            typer.echo(f"warning: {res.failed} point(s) failed"
                       + (f", {res.invalid} of them with a config that does not validate" if res.invalid else "")
                       + f"; see 'hydroservo sweep show {res.name}'"
                       + (" (--retry-failed reruns those without a result)" if retry else ""), err=True)
        if res.interrupted:
            typer.echo("interrupted: finished points are kept; run the same command to resume", err=True)
    raise typer.Exit(res.exit_code)


def _dry_run(spec, runs_dir: Path, json_out: bool, extend: bool = False) -> None:
    """The points of ``spec`` in order, each with its stored state (nothing runs, nothing is
    written), and, exit 2, why the same command without --dry-run would be refused."""
    from hydrocli.config import ConfigError
    from hydrocli.sweep.manifest import SweepDir
    from hydrocli.sweep.run import conflict

    sd = SweepDir(runs_dir, spec.name)
    rows = sd.rows() if sd.exists() else {}
    points = [{"point": p.key[:12], "params": p.params, "overrides": list(p.overrides),
               "stored": (rows.get(p.key) or {}).get("class") or (rows.get(p.key) or {}).get("state") or "missing"}
              for p in spec.build()]
    try:
        refused = conflict(spec, runs_dir, extend)
    except ConfigError as exc:
        raise _fail(str(exc), json_out=json_out)
    if json_out:
        typer.echo(json.dumps({"sweep": spec.name, "dry_run": True, "points": points, "refused": refused}))
    else:
        have = sum(1 for p in points if p["stored"] != "missing")
        typer.echo(f"sweep {spec.name}: {_points(len(points))} (dry run, nothing run); {have} already stored")
        if spec.fixed:
            typer.echo(f"  every point: {' '.join(spec.fixed)}")
        for p in points:
            params = "  ".join(f"{k}={_word(v)}" for k, v in p["params"].items())
            typer.echo(f"  {p['point']}  {params}  [{p['stored']}]")
    if refused:
        raise _fail(f"{refused} (without --dry-run this command is refused)")  # (--json: said in "refused")


#: how often the progress bar of a sweep in a terminal is redrawn [1/s]
BAR_REFRESH_HZ = 2


def _with_bar(spec, runs_dir, ex, extend, retry_failed, keep):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    from hydrocli.sweep.run import run_sweep

    # (redrawn twice a second: at rich's default 10 the drawing thread cost the sweep's process
    # 0.4 s of CPU per 1,000 ten-second points, about 3 % of a core the workers need)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[failed]} failed"), TimeElapsedColumn(), TextColumn("ETA"),
                  TimeRemainingColumn(), transient=True, console=Console(stderr=True),
                  refresh_per_second=BAR_REFRESH_HZ) as bar:
        task = bar.add_task(spec.name, total=None, failed=0)
        failed = [0]

        def on_progress(done: int, total: int, row: dict) -> None:
            if row.get("state") == "failed" or row.get("run_status") == "failed":
                failed[0] += 1
            bar.update(task, completed=done, total=total, failed=failed[0])

        return run_sweep(spec, runs_dir, ex, extend=extend, retry_failed=retry_failed, on_progress=on_progress,
                         keep=keep)


@app.command("status")
def status_cmd(sweep: Annotated[Optional[str], typer.Argument(help="Sweep name or sweep file [default: list all "
                                                                    "sweeps].", show_default=False,
                                                              metavar="SWEEP")] = None,
               json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
               runs_dir: RunsDir = None):
    """How far a sweep got: points by class, whether it is running now.

    Example:  hydroservo sweep status ch4_k3_k4_map
    """
    from hydrocli.sweep import table as _table
    from hydrocli.sweep.manifest import SweepDir, SweepError, list_sweeps
    from hydrocli.sweep.run import find

    runs_dir = _runs(runs_dir)
    names = [sweep] if sweep else list_sweeps(runs_dir)
    if not names:
        typer.echo(f"no sweeps in {runs_dir}/sweeps/ (start one: hydroservo sweep ch4_k3_k4_map, the shipped sweeps/ch4_k3_k4_map.yaml)")
        return
    out = []
    for n in names:
        try:
            sd = find(runs_dir, n) if sweep else SweepDir(runs_dir, n)
        except SweepError as exc:
            raise _fail(str(exc), json_out=json_out)
        doc = sd.read_spec()
        rows = sd.rows()
        t = _table.build(sd, doc, rows)
        c = t.counts()
        # (its definition's last write, or its last result's, whichever is later: to the second)
        finished = [str(r["finished"])[:19] + "Z" for r in rows.values() if r.get("finished")]
        updated = max([str(doc.get("updated", "")), *finished])
        done = len(t.rows) - c.get("missing", 0)
        left = c.get("missing", 0) + c.get("interrupted", 0)  # (an interrupted point runs again when resumed)
        # (points made as they are needed, hydrocli.sweep.making: the rest of a sweep's combinations
        # come as it runs; read_spec has every point made so far, its points log's too)
        points, to_make = len(t.rows), (int(doc["size"]) - int(doc["made"])) if "made" in doc else 0
        out.append({"sweep": sd.name, "points": points, "with_row": done, "done": points - left, "counts": c,
                    "running": sd.is_running(), "updated": updated, "path": str(sd.path),
                    "to_make": to_make})
    if json_out:
        typer.echo(json.dumps(out if not sweep else out[0]))
        return
    for o in out:
        counts = ", ".join(f"{v} {k}" for k, v in sorted(o["counts"].items()))
        more = f" (and up to {o['to_make']} more, made when it runs)" if o["to_make"] else ""
        left = o["points"] - o["done"] + o["to_make"]
        resume = f"; {left} to run: the sweep's command again resumes it" if left and not o["running"] else ""
        typer.echo(f"{o['sweep']}: {o['done']}/{o['points']} points done{more} ({counts}){resume}"
                   f"{'  RUNNING' if o['running'] else ''}  updated {o['updated']}")


@app.command("show")
def show_cmd(sweep: Annotated[str, typer.Argument(help="Sweep name or sweep file.", show_default=False,
                                                  metavar="SWEEP")],
             rebuild: Annotated[bool, typer.Option("--rebuild", help="Rebuild the table from the run files "
                                                                     "first.")] = False,
             columns: Annotated[Optional[str], typer.Option("--columns", "-c", help="Comma-separated columns "
                                                            "to print, a swept setting by its last part (k3) [default: the point, the swept settings, "
                                                            "the verdict, the key metrics and, for a point that is not "
                                                            "stable, its reason; the last line names the others].",
                                                            show_default=False)] = None,
             json_out: Annotated[bool, typer.Option("--json", help="Print the rows as one JSON list.")] = False,
             runs_dir: RunsDir = None):
    """Print a sweep's results table (one row per point, in the sweep's order).

    Example:  hydroservo sweep show ch4_k3_k4_map -c controller.gains.k3,controller.gains.k4,verdict,rms_error_pct
    """
    from hydrocli.sweep import table as _table
    from hydrocli.sweep.manifest import SweepError
    from hydrocli.sweep.run import find, rebuild as _rebuild

    runs_dir = _runs(runs_dir)
    try:
        sd = find(runs_dir, sweep)
        t = _rebuild(runs_dir, sd.name) if rebuild else _table.build(sd, sd.read_spec(), sd.rows())
    except SweepError as exc:
        raise _fail(str(exc), json_out=json_out)
    cols = [_column(c.strip(), t.columns, json_out) for c in columns.split(",")] if columns else None
    if json_out:
        typer.echo(json.dumps([{c: r[c] for c in (cols or t.columns)} for r in t.rows]))
        return
    typer.echo(_table.format_text(t, cols))


@app.command("regenerate")
def regenerate_cmd(sweep: Annotated[str, typer.Argument(help="Sweep name or sweep file.", show_default=False,
                                                        metavar="SWEEP")],
                   point: Annotated[list[str], typer.Argument(help="The point: its key or the table's point "
                                                              "column (a unique prefix), or its settings as "
                                                              "KEY=VALUE (k3=500 k4=1000).", show_default=False,
                                                              metavar="POINT")],
                   json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
                   runs_dir: RunsDir = None):
    """Run a sweep point again as an ordinary run, checked against the sweep's checksum.

    The point's config (the sweep's base config with the point's overrides) runs and is
    stored as any run (hydroservo plot / export / compare take its run id); the checksum of
    its signals is compared with the one the sweep recorded.  Says so if the model (the code
    that computes a run) changed since the sweep ran the point.  Exit 0 equal, 1 they differ
    (or the point has no recorded checksum), 2 no such sweep or point.

    Examples:

      hydroservo sweep regenerate ch4_k3_k4_map k3=500 k4=1000

    POINT may also be a prefix of the point's key: sweep show's point column.
    """
    from hydrocli.config import ConfigError
    from hydrocli.storage import StoreError
    from hydrocli.sweep.manifest import SweepError
    from hydrocli.sweep.run import regenerate

    runs_dir = _runs(runs_dir)
    try:
        r = regenerate(runs_dir, sweep, point)
    except (SweepError, ConfigError, StoreError) as exc:
        raise _fail(str(exc), json_out=json_out)
    if json_out:
        typer.echo(json.dumps({"point": r.key, "run_id": r.run_id, "path": str(r.path), "recorded": r.recorded,
                               "regenerated": r.now, "equal": r.equal, "code_changed": r.code_changed,
                               "recorded_model_version": r.recorded_version, "model_version": r.model_version,
                               "config_changed": r.config_changed, "had_run": r.had_run}))
    else:
        typer.echo(f"{r.run_id}  {r.path}")
        if not r.recorded:
            typer.echo(f"point {r.key[:12]}: the sweep recorded no checksum of its signals (it failed, or ran "
                       "before checksums were recorded); nothing to compare", err=True)
        elif r.equal:
            typer.echo(f"signals equal the sweep's ({r.now})")
        else:
            typer.echo(f"error: the signals differ from the sweep's (recorded {r.recorded}, now {r.now})", err=True)
        if r.code_changed:
            typer.echo(f"note: the model changed since the sweep ran this point ({r.recorded_version} -> "
                       f"{r.model_version})", err=True)
        if r.config_changed:
            typer.echo("note: the sweep's base config file changed since: these overrides give another key now",
                       err=True)
        if r.had_run:
            typer.echo(f"note: the point had kept its run already ({r.had_run}); this is a second copy, which the "
                       "sweep's table now names", err=True)
    raise typer.Exit(0 if r.equal else 1)


@app.command("plot")
def plot_cmd(sweep: Annotated[str, typer.Argument(help="Sweep name or sweep file.", show_default=False,
                                                  metavar="SWEEP")],
             metric: Annotated[Optional[str], typer.Option("--metric", "-m", help="Metric to map [default: the "
                                                           "sweep file's plot.metric, else rms_error_pct].",
                                                           show_default=False)] = None,
             x: Annotated[Optional[str], typer.Option("--x", help="Parameter on the x axis.",
                                                      show_default=False)] = None,
             y: Annotated[Optional[str], typer.Option("--y", help="Parameter on the y axis (a map) or the one "
                                                      "that names the curves (--curves).", show_default=False)] = None,
             curves: Annotated[bool, typer.Option("--curves", help="Curves of the metric against x, one per y "
                                                  "value, instead of a map.")] = False,
             where: Annotated[Optional[list[str]], typer.Option("--where", "-w", help="KEY=VALUE: draw only the "
                                                                "points with this value of a setting (a slice of a "
                                                                "sweep of more than two axes); repeatable "
                                                                "[default: the sweep file's plot.where].",
                                                                show_default=False)] = None,
             fmt: Annotated[str, typer.Option("--format", "-f", help="png, pdf or svg.")] = "png",
             out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Output file, or an existing "
                                                         "folder to put it in [default: "
                                                         "runs/sweeps/NAME/<metric>.<format>; "
                                                         "<metric>_curves.<format> with --curves, "
                                                         "..._predicted.<format> with --predicted, then "
                                                         "_x=K_y=K for --x/--y and _K=V for each --where].",
                                                         show_default=False)] = None,
             predicted: Annotated[bool, typer.Option("--predicted", help="Overlay the linearised stability "
                                                     "prediction of every point (hydroservo analyze) on the map and "
                                                     "print how many cells agree with the runs.")] = False,
             runs_dir: RunsDir = None):
    """Plot a sweep: two axes give a stability map, one axis metric-versus-parameter curves.

    A sweep of more axes is drawn as a slice: --where KEY=VALUE holds each other setting
    that varies at one of its values (KEY as the sweep's command line takes it: k4 for
    controller.gains.k4).

    The map colours each cell by the metric; cells whose run was not stable are drawn
    distinctly (limit cycle, saturated, hit limit, diverged, unstable, failed, missing),
    with a legend.  Axes are labelled with units.

    --predicted linearises each point's own config (as hydroservo analyze does), marks
    each cell o (predicted stable, spectral radius < 1) or x, draws the predicted
    boundary rho = 1, frames in magenta the cells where the run's class differs (a limit
    cycle, saturation, a hit limit or divergence count as not stable), and prints the
    agreement and the cells that differ.

    Examples:

      hydroservo sweep plot ch4_k3_k4_map

      hydroservo sweep plot ch4_rate_estimator --metric rms_error_pct --curves

      hydroservo sweep plot ch4_rate_estimator --x rate --curves --where estimator=lpd

      hydroservo sweep sweeps/ch4_k3_rate_stability.yaml

      hydroservo sweep plot ch4_k3_rate_stability --predicted
    """
    if fmt not in ("png", "pdf", "svg"):
        raise _fail(f"--format: got {fmt!r} (allowed: png, pdf, svg)")
    from hydrocli.sweep import maps
    from hydrocli.sweep import table as _table
    from hydrocli.sweep.manifest import SweepError
    from hydrocli.sweep.run import find, stored_config

    runs_dir = _runs(runs_dir)
    try:
        sd = find(runs_dir, sweep)
        doc = sd.read_spec()
        t = _table.build(sd, doc, sd.rows())
        t, fixed = maps.where(t, doc, where or (doc.get("plot") or {}).get("where") or {},
                              "--where" if where else "plot.where")
        metric = metric or (doc.get("plot") or {}).get("metric") or "rms_error_pct"
        first = t.rows[0] if t.rows else {}
        sliced = "".join(f"_{k.split('.')[-1]}={_safe(first.get(k, ''))}" for k in sorted(fixed))
        # (axes given on the command line name the figure too: another choice of them is another file)
        axes = "".join(f"_{a}={_safe(v.split('.')[-1])}" for a, v in (("x", x), ("y", y)) if v)
        fname = f"{metric}{'_curves' if curves else ''}{'_predicted' if predicted else ''}{axes}{sliced}.{fmt}"
        target = out / f"{sd.path.name}_{fname}" if out is not None and out.is_dir() else (out or sd.path / fname)
        pred = None
        if predicted:
            from hydrocli.analysis.linearize import AnalysisError
            from hydrocli.analysis.stability import predict_sweep

            try:
                pred = predict_sweep({**doc, "config": str(stored_config(doc))}, t.rows)
            except AnalysisError as exc:
                raise _fail(f"--predicted: {exc}")
        path = maps.render(t, doc, metric=metric, x=x, y=y, curves=curves, fmt=fmt, out=target, predicted=pred,
                           fixed=fixed)
    except (SweepError, maps.MapError) as exc:
        raise _fail(str(exc))
    typer.echo(str(path))
    if pred is not None:
        from hydrocli.sweep.maps import prediction_lines

        for line in prediction_lines(pred, doc):
            typer.echo(line)


cli_format.polish(app)
