"""``hydroservo``: the command line.  Thin: parse, validate, call one library function.

Exit codes: 0 ok, 1 run failed, 2 usage or config error, 3 sweep partly failed,
130 interrupted.  Domain errors print one line on stderr, never a traceback.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from hydrocli import __version__

app = typer.Typer(
    name="hydroservo",
    help="Run electro-hydraulic servo experiments (after R. Liu, UIUC 1998) from YAML: "
    "simulate the thesis rig, store every signal in HDF5 under runs/, print metrics, plot "
    "thesis-style figures.\n\nStart with:  hydroservo run configs/ch2_open_loop_sine.yaml",
    pretty_exceptions_enable=False,
    no_args_is_help=True,
    add_completion=True,
    context_settings={"help_option_names": ["-h", "--help"]},
)

EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130

RunsDir = Annotated[Optional[Path], typer.Option(
    "--runs-dir", envvar="HYDROSERVO_RUNS", metavar="DIR", show_default=False,
    help="Where runs are stored (default: $HYDROSERVO_RUNS, else the nearest runs/ folder here or above, "
         "else ./runs).")]


def _fail(msg: str, code: int = EXIT_USAGE, json_out: bool = False) -> typer.Exit:
    from hydrocli.output import fail

    return fail(msg, code, json_out)


def _root_dir(runs_dir: Optional[Path]) -> Path:
    from hydrocli import store

    return store.resolve_root(runs_dir)


def _fmt(value: float, unit: str) -> str:
    if unit == "%":
        return f"{value:.3g} %"
    if unit == "1":
        return f"{value:.4g}"
    return f"{value:.5g} {unit}"


def _metrics_table(metrics: dict) -> str:
    if not metrics:
        return "  (no metrics)"
    w = max(len(k) for k in metrics)
    return "\n".join(f"  {k:<{w}}  {_fmt(v, u)}" for k, (v, u) in metrics.items())


def _version(value: bool):
    if value:
        typer.echo(f"hydroservo {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: Annotated[Optional[bool], typer.Option("--version", callback=_version, is_eager=True,
                                                          help="Print the version and exit.")] = None):
    """Run electro-hydraulic servo experiments from YAML."""


@app.command()
def run(
    config: Annotated[Path, typer.Argument(help="Experiment YAML, e.g. configs/ch2_open_loop_sine.yaml.",
                                           show_default=False, metavar="CONFIG")],
    overrides: Annotated[Optional[list[str]], typer.Argument(
        help="Overrides KEY=VALUE (+KEY=VALUE adds, ++KEY=VALUE sets or adds, ~KEY deletes), "
             "e.g. plant.params.k=20000 duration=5.", show_default=False, metavar="KEY=VALUE")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object (run id, status, metrics).")] = False,
    runs_dir: RunsDir = None,
    progress: Annotated[bool, typer.Option(help="Progress bar on stderr (only on a terminal).")] = True,
):
    """Run one experiment and store it under runs/<run_id>/run.h5.

    The config is validated in full first; nothing is written if it is wrong.

    Examples:

      hydroservo run configs/ch2_open_loop_sine.yaml

      hydroservo run configs/ch2_open_loop_sine.yaml plant.params.k=20000 seed=2

      hydroservo run configs/ch2_closed_loop_square.yaml --json
    """
    from hydrocli.config import ConfigError, load_config

    try:
        cfg = load_config(config, overrides or [])
    except ConfigError as exc:
        raise _fail(str(exc), json_out=json_out)
    from hydrocli import jitnotice, output, provenance, runner, store

    runs_dir = _root_dir(runs_dir)
    source = provenance.from_file(config, overrides or [])
    if not json_out:
        jitnotice.notice()
    show_bar = progress and not json_out and sys.stderr.isatty() and sys.stdout.isatty()
    try:
        if show_bar:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                          TextColumn("{task.fields[t]:.2f}/{task.fields[T]:.2f} s model time"),
                          TimeRemainingColumn(), transient=True,
                          console=__import__("rich.console").console.Console(stderr=True)) as bar:
                task = bar.add_task(cfg.name, total=cfg.n_ticks, t=0.0, T=cfg.duration)
                out = runner.execute(cfg, runs_dir,
                                     progress=lambda k: bar.update(task, completed=k, t=k * cfg.T), source=source)
        else:
            out = runner.execute(cfg, runs_dir, source=source)
    except (ConfigError, store.StoreError) as exc:
        raise _fail(str(exc), json_out=json_out)
    code = {"complete": 0, "failed": EXIT_FAILED, "interrupted": EXIT_INTERRUPTED}[out.status]
    if json_out:
        typer.echo(output.dumps({
            "run_id": out.run_id, "path": str(out.path), "status": out.status, "reason": out.reason,
            "stability": out.stability, "metrics_window": out.window_note or "t >= metrics.settle_time",
            "metrics": {k: {"value": v, "units": u} for k, (v, u) in out.metrics.items()},
        }))
    else:
        typer.echo(f"run {out.run_id}  status {out.status}" + (f"  ({out.reason})" if out.reason else ""))
        typer.echo(f"stored {out.path}")
        typer.echo(_metrics_table(out.metrics))
        if out.window_note:
            typer.echo(f"note: {out.window_note}", err=True)
        if out.stability.startswith("unstable"):
            typer.echo(f"warning: {out.stability}", err=True)
    if code == EXIT_FAILED and not json_out:
        typer.echo(f"error: run failed: {out.reason}", err=True)
    raise typer.Exit(code)


@app.command()
def validate(
    config: Annotated[Path, typer.Argument(help="Experiment YAML to check.", show_default=False, metavar="CONFIG")],
    overrides: Annotated[Optional[list[str]], typer.Argument(help="Overrides KEY=VALUE (as for run).",
                                                             show_default=False, metavar="KEY=VALUE")] = None,
    resolved: Annotated[bool, typer.Option("--resolved", help="Print the resolved config (all defaults).")] = False,
):
    """Check a config in full without running it (exit 0 if valid, 2 with one line if not).

    Example:  hydroservo validate configs/ch2_closed_loop_sine.yaml controller.gains.Kp=100
    """
    from hydrocli.config import ConfigError, load_config

    try:
        cfg = load_config(config, overrides or [])
        from hydrocli import runner

        runner.build(cfg)  # also checks what only building can (e.g. controller parameters)
    except ConfigError as exc:
        raise _fail(str(exc))
    if resolved:
        typer.echo(cfg.resolved_yaml(), nl=False)
    else:
        typer.echo(f"{config}: ok ({cfg.name}: {cfg.plant.model} plant, {cfg.controller.type}, "
                   f"{cfg.reference.kind} {cfg.reference.quantity}, {cfg.duration:g} s at {cfg.rate:g} Hz)")


@app.command("params")
def params_(set_name: Annotated[str, typer.Argument(help="Parameter set.", metavar="SET")] = "thesis_rig",
            json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False):
    """List a plant parameter set: every value with its unit, source and meaning (MODEL.md §2.4).

    Override any of them in a config (plant.params.NAME: value) or on the command line
    (hydroservo run CONFIG plant.params.k=20000).

    Example:  hydroservo params --json
    """
    from hydrocli.params import DERIVED, PARAM_SETS, PlantParams

    if set_name not in PARAM_SETS:
        raise _fail(f"parameter set {set_name!r}: unknown (allowed: {', '.join(PARAM_SETS)})")
    P = PARAM_SETS[set_name]
    rows = [(n, getattr(P, n), *PlantParams.describe(n).values()) for n in PlantParams.names()]
    derived = [(n, getattr(P, n), u, s, d) for n, (u, s, d) in DERIVED.items()]
    if json_out:
        from hydrocli.output import dumps

        typer.echo(dumps({n: {"value": v, "units": u, "source": s, "description": d}
                          for n, v, u, s, d in rows + derived}))
        return
    typer.echo(f"{'name':<11}{'value':<13}{'unit':<16}{'source':<30}description")
    for n, v, u, s, d in rows:
        typer.echo(f"{n:<11}{v:<13.6g}{u:<16}{s:<30}{d}")
    typer.echo("derived (design model, eq. 2.3):")
    for n, v, u, s, d in derived:
        typer.echo(f"{n:<11}{v:<13.6g}{u:<16}{s:<30}{d}")


@app.command()
def plot(
    run_ids: Annotated[list[str], typer.Argument(help="One run id, or several to overlay (measured vs modeled "
                                                      "style).", show_default=False, metavar="RUN...")],
    fmt: Annotated[str, typer.Option("--format", "-f", help="png, pdf or svg.", metavar="FORMAT")] = "png",
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Output folder [default: "
                                                "runs/<first id>/plots/].", show_default=False, metavar="DIR")] = None,
    runs_dir: RunsDir = None,
):
    """Render the thesis-style figures of a run (or overlay several runs).

    Picks the figures that fit the run: control input, valve position, load pressure,
    velocity, position versus time (thesis Figs. 2.6-2.23) and the friction-velocity
    relation (Figs. 2.2, 2.5); tracking runs add their own.

    Examples:

      hydroservo plot 20261212T081530123Z_ch2_open_loop_sine

      hydroservo plot RUN_A RUN_B --format pdf --out figures/
    """
    if fmt not in ("png", "pdf", "svg"):
        raise _fail(f"--format: got {fmt!r} (allowed: png, pdf, svg)")
    from hydrocli import store

    runs_dir = _root_dir(runs_dir)
    try:
        paths = [store.find(runs_dir, rid) for rid in run_ids]
        for p in paths:  # a damaged file can hang HDF5: vouch for it first (issue 11)
            e = store.check_readable(p.parent)
            if e.status in ("unreadable", "damaged"):
                raise store.StoreError(f"{p}: {e.problem}")
    except store.StoreError as exc:
        raise _fail(str(exc))
    from hydrocli import plots

    target = out if out is not None else paths[0].parent / "plots"
    try:
        written = plots.render(paths, target, fmt)
    except plots.PlotError as exc:
        raise _fail(str(exc))
    for p in written:
        typer.echo(str(p))


# ---- runs as data: list, show, rerun, rm, tag, note; help formatting (issue 11)


def _plain_help_types() -> None:
    """typer 0.29 prints a type beside every parameter (``<bool>`` beside a flag, ``{config}``
    and ``<list[str]>`` for arguments).  hydroservo names each value by its metavar (CONFIG,
    RUN, KEY=VALUE, DIR) and shows nothing beside a flag.  Guarded: if typer changes these
    internals, its own help is kept."""
    from typer import core

    opt, arg = getattr(core, "TyperOption", None), getattr(core, "TyperArgument", None)
    if opt is None or arg is None or not hasattr(opt, "display_type_rich") or not hasattr(arg, "display_type_rich"):
        return
    opt_type = opt.display_type_rich

    def option_type(self, ctx):
        if getattr(self, "is_flag", False) or getattr(self, "count", False):
            return None
        return opt_type(self, ctx)

    def argument_type(self, ctx):
        return None

    def usage_name(self):
        name = self.metavar or self.name.upper()
        if not self.required:
            name = f"[{name}]"
        return name + ("..." if self.nargs != 1 and not name.endswith("...") else "")

    opt.display_type_rich = option_type
    arg.display_type_rich = argument_type
    if hasattr(arg, "_usage_display_name"):
        arg._usage_display_name = usage_name
    if hasattr(arg, "_rich_display_name"):
        arg._rich_display_name = lambda self: self.metavar or self.name.upper()


_plain_help_types()

RunArg = Annotated[str, typer.Argument(help="Run id (or a unique prefix) from 'hydroservo list', or a path to "
                                            "a run folder or its run.h5.", show_default=False, metavar="RUN")]
JsonOut = Annotated[bool, typer.Option("--json", help="Print one JSON object (errors too: {\"error\": ...}).")]


@app.command("list")
def list_(
    runs_dir: RunsDir = None,
    limit: Annotated[int, typer.Option("--limit", "-n", min=1, metavar="N",
                                       help="Show at most N runs (reads only those without --where/--sort).")] = 50,
    where: Annotated[Optional[list[str]], typer.Option(
        "--where", "-w", metavar="FIELD OP VALUE",
        help="Keep runs where this holds; repeat to combine. OP: = != < <= > >= ~ (contains). FIELD: a metric, "
             "plant.NAME, a config key, status, verdict, name, sweep, tag.KEY.", show_default=False)] = None,
    sort: Annotated[Optional[str], typer.Option("--sort", "-s", metavar="[-]FIELD",
                                                help="Sort by FIELD (-FIELD: descending; default: newest first).",
                                                show_default=False)] = None,
    json_out: JsonOut = False,
):
    """List stored runs, newest first: id, name, status, duration, key metrics.

    A run that cannot be read is listed as unreadable, damaged or incomplete.

    Examples:

      hydroservo list -n 10

      hydroservo list --where plant.k=20000 --where status=complete

      hydroservo list --where "rms_error_pct<10" --sort rms_error_pct --json
    """
    from hydrocli import runs_cli

    runs_cli.list_runs(_root_dir(runs_dir), limit, where or [], sort, json_out)


@app.command()
def show(run_id: RunArg,
         runs_dir: RunsDir = None,
         params: Annotated[bool, typer.Option("--params", help="Also list the plant parameters with units and "
                                                                "sources (override: changed by the config).")] = False,
         config: Annotated[bool, typer.Option("--config", help="Print only the resolved config (YAML), "
                                                                "ready for 'hydroservo run'.")] = False,
         json_out: JsonOut = False):
    """Show a run: provenance, status, resolved config and metrics.

    Provenance: the overrides as given, the source file and its sha256, the command, git commit, host, versions.

    Examples:

      hydroservo show 20261212T0815 --params

      hydroservo show 20261212T0815 --config > again.yaml
    """
    from hydrocli import runs_cli

    runs_cli.show(_root_dir(runs_dir), run_id, params, config, json_out)


@app.command()
def rerun(run_id: RunArg, runs_dir: RunsDir = None, json_out: JsonOut = False):
    """Run a stored run again, from what it stored, and compare the signals.

    It uses the stored resolved config, reference table and seed; exit 1 if the signals are not bit-identical.

    Example:  hydroservo rerun 20261212T0815
    """
    from hydrocli import runs_cli

    raise typer.Exit(runs_cli.rerun(_root_dir(runs_dir), run_id, json_out))


@app.command()
def rm(run_ids: Annotated[list[str], typer.Argument(help="Runs to delete (ids or unique prefixes).",
                                                    show_default=False, metavar="RUN...")],
       runs_dir: RunsDir = None,
       yes: Annotated[bool, typer.Option("--yes", "-y", help="Delete without asking.")] = False):
    """Delete runs (their whole folders), after asking.

    Example:  hydroservo rm 20261212T0815 20261212T0816 --yes
    """
    from hydrocli import runs_cli

    runs_cli.rm(_root_dir(runs_dir), run_ids, yes)


@app.command()
def tag(run_id: RunArg,
        pairs: Annotated[Optional[list[str]], typer.Argument(help="Tags KEY=VALUE to set (KEY= removes one); "
                                                                  "none: print the run's tags.",
                                                             show_default=False, metavar="KEY=VALUE")] = None,
        note: Annotated[Optional[str], typer.Option("--note", metavar="TEXT", help="Also add a note.",
                                                    show_default=False)] = None,
        runs_dir: RunsDir = None):
    """Tag a run (stored in meta.json beside run.h5; the run file is never rewritten).

    Example:  hydroservo tag 20261212T0815 rig=bench2 good=yes --note "after the seal change"
    """
    from hydrocli import runs_cli

    runs_cli.tag(_root_dir(runs_dir), run_id, pairs or [], note)


@app.command()
def note(run_id: RunArg,
         text: Annotated[Optional[str], typer.Argument(help="The note; none: print the run's notes.",
                                                       show_default=False, metavar="TEXT")] = None,
         runs_dir: RunsDir = None):
    """Add a note to a run, or print its notes (stored in meta.json beside run.h5).

    Example:  hydroservo note 20261212T0815 "friction looks higher than in Fig. 2.5"
    """
    from hydrocli import runs_cli

    runs_cli.note(_root_dir(runs_dir), run_id, text)


def main() -> None:
    from hydrocli.output import stdout_failed

    try:
        app()
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(EXIT_INTERRUPTED)
    except SystemExit as exc:
        code = exc.code
        try:
            sys.stdout.flush()  # > /dev/full fails here, not at the interpreter's exit
        except OSError as err:
            code = stdout_failed(err)
        sys.exit(code)
    except OSError as err:  # stdout could not be written mid-command (a full device, a closed pipe)
        import errno

        if err.errno not in (errno.ENOSPC, errno.EPIPE, errno.EIO, errno.EFBIG):
            raise
        sys.exit(stdout_failed(err))


if __name__ == "__main__":
    main()
