"""``hydroservo``: the command line.  Thin: parse, validate, call one library function.

Exit codes: 0 ok, 1 run failed, 2 usage or config error, 3 sweep partly failed,
130 interrupted.  Domain errors print one line on stderr, never a traceback.
"""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from hydrocli import __version__
from hydrocli.core import helptext as cli_format
from hydrocli.core import units

cli_format.one_line_usage_errors()
app = typer.Typer(
    name="hydroservo",
    cls=cli_format.HelpGroup,
    help="Run electro-hydraulic servo experiments (after R. Liu, UIUC 1998) from YAML: "
    "simulate the thesis rig, store every signal in HDF5 under runs/, print metrics, plot "
    "thesis-style figures. 'hydroservo presets' lists the shipped experiments.\n\n"
    "Start with:  hydroservo run ch2_open_loop_sine && hydroservo plot latest",
    pretty_exceptions_enable=False,
    no_args_is_help=True,
    add_completion=True,
    rich_markup_mode=None,  # (help text is plain: '[default: ...]' must show, not be read as a style tag)
    context_settings=cli_format.CONTEXT,
)

EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130
EXIT_NOT_STABLE = 3  # run --strict: completed, but the verdict is not stable

RunsDir = Annotated[Optional[Path], typer.Option(
    "--runs-dir", envvar="HYDROSERVO_RUNS", metavar="DIR", show_default=False,
    help="Where runs are stored (default: $HYDROSERVO_RUNS, else the nearest runs/ folder here or above, "
         "else ./runs).")]


def _fail(msg: str, code: int = EXIT_USAGE, json_out: bool = False) -> typer.Exit:
    from hydrocli.cli.output import fail

    return fail(msg, code, json_out)


def _key_hint(config: Path, overrides: list[str], msg: str) -> str:
    """``msg`` (a config error) with "; did you mean controller.gains.k3?" when the override that
    failed gives a bare key that is the last part of exactly one setting: of this config's
    resolved settings (as ``hydroservo sweep`` expands ``k3=``: hydrocli.sweep.grammar.resolve_key),
    else of a controller type's (then with the controller type to set)."""
    from hydrocli.config import ConfigError, load_config
    from hydrocli.core.inputs import short
    from hydrocli.model.controllers import REGISTRY
    from hydrocli.sweep import grammar

    for text in overrides:
        if not msg.startswith(f"override {short(text)}: ") or "unknown key" not in msg:
            continue
        try:
            key = grammar.parse(text).key
        except ConfigError:
            return msg
        if "." in key:
            return msg

        def full(resolved: dict) -> str | None:
            try:
                hit = grammar.resolve_key(key, resolved, "")
            except ConfigError:
                return None
            return hit if hit != key else None

        try:
            resolved = load_config(config, []).resolved()
        except ConfigError:
            resolved = None
        hit = full(resolved) if resolved is not None else None
        if hit:
            return _hinted(msg, f"did you mean {hit}?")
        hits: dict[str, list[str]] = {}
        for t, c in sorted(REGISTRY.items()):
            h = full({"controller": c.Config(type=t).model_dump(mode="json")})
            if h:
                hits.setdefault(h, []).append(t)
        if len(hits) == 1:
            (hit, types), = hits.items()
            return (f"{msg}; did you mean {hit}? (a setting of the controller type{'s' * (len(types) > 1)} "
                    f"{', '.join(types)}: set controller.type={types[0]})")
        near = grammar.closest_setting(key, resolved) if resolved is not None and not hits else None
        if near and "did you mean" not in msg:  # (a typo of a setting's last part: k4x, k4)
            return _hinted(msg, f"did you mean {near}?")
        return msg
    return msg


def _hinted(msg: str, hint: str) -> str:
    """``msg`` with ``; <hint>`` before its list of allowed keys (where the message of an
    unknown key has its own suggestion), else at its end."""
    head, sep, tail = msg.partition(" (allowed: ")
    return f"{head}; {hint}{sep}{tail}" if sep else f"{msg}; {hint}"


def _root_dir(runs_dir: Optional[Path]) -> Path:
    from hydrocli import storage  # (here, not at the top: --help needs none of the store)

    root = storage.resolve_root(runs_dir)
    why = storage.not_a_folder(root, runs_dir)
    if why:  # (every command says so; a reader had listed "no runs in README.md/")
        raise _fail(why)
    return root


def _config_path(config: Path) -> Path:
    """The file a CONFIG argument means: the path, or the preset of that name (hydrocli.core.presets).
    Unresolvable: the argument as given (load_config then says what is wrong, in one line)."""
    from hydrocli.core import presets

    try:
        return presets.resolve(config)
    except presets.PresetError:
        return config


ConfigArg = "Experiment YAML, or the name of a preset (hydroservo presets), e.g. ch2_open_loop_sine."


def _metrics_table(metrics: dict) -> str:
    """One line per metric, its value in the display units of hydrocli.core.units (stored SI)."""
    if not metrics:
        return "  (no metrics)"
    w = max(len(k) for k in metrics)
    return "\n".join(f"  {k:<{w}}  {units.fmt(v, u, of=k)}" for k, (v, u) in metrics.items())


def _version(value: bool):
    if value:
        typer.echo(f"hydroservo {__version__}")
        raise typer.Exit()


@app.callback()
def _root(ctx: typer.Context,
          version: Annotated[Optional[bool], typer.Option("--version", callback=_version, is_eager=True,
                                                          help="Print the version and exit.")] = None,
          runs_dir: Annotated[Optional[Path], typer.Option(
              "--runs-dir", metavar="DIR", show_default=False,
              help="Where runs are stored, for any command (as $HYDROSERVO_RUNS; a command's own --runs-dir "
                   "wins).")] = None):
    """Run electro-hydraulic servo experiments from YAML."""
    from hydrocli.run import lifecycle

    if runs_dir is not None:  # (read by every command's own --runs-dir through its environment variable)
        os.environ["HYDROSERVO_RUNS"] = str(runs_dir.absolute())

    lifecycle.command(ctx.invoked_subcommand)  # the collector resumes now unless it is a short command


@app.command()
def run(
    config: Annotated[Path, typer.Argument(help=ConfigArg, show_default=False, metavar="CONFIG")],
    overrides: Annotated[Optional[list[str]], typer.Argument(
        help="Overrides in Hydra's grammar: KEY=VALUE (+KEY=VALUE adds, ++KEY=VALUE sets or adds, ~KEY deletes), "
             "values typed as Hydra types them (5 int, 1e3 float, true, null, [1,2], {a: 1}, 'quoted'), e.g. "
             "plant.params.k=20000 duration=5.", show_default=False, metavar="KEY=VALUE...")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object (run id, status, metrics).")] = False,
    runs_dir: RunsDir = None,
    progress: Annotated[bool, typer.Option(help="Progress bar on stderr (only on a terminal).")] = True,
    strict: Annotated[bool, typer.Option("--strict", help="Exit 3 unless the verdict is stable (limit_cycle, "
                                         "saturated, hit_limit, diverged, failed), for scripts and sweeps.")] = False,
):
    """Run one experiment and store it under runs/<run_id>/run.h5.

    The config is validated in full first; nothing is written if it is wrong.  CONFIG is a
    file or a preset's name (hydroservo presets lists them).  Overrides are read by Hydra's
    parser; what hydroservo does not support is refused with its name: a sweep (a,b /
    choice() / range(): hydroservo sweep), interpolation ${...}, key@package, glob(),
    shuffle(), tag().

    Examples:

      hydroservo run ch2_open_loop_sine

      hydroservo run configs/ch2_open_loop_sine.yaml

      hydroservo run configs/ch2_open_loop_sine.yaml plant.params.k=20000 seed=2

      hydroservo run configs/ch2_closed_loop_square.yaml --json

      hydroservo run --strict configs/sim_ch4_k3_2000.yaml   # exits 3: limit_cycle
    """
    from hydrocli.config import ConfigError, load_config

    from hydrocli.run.interrupt import before_run_line, hold_from_now

    config = _config_path(config)
    try:
        cfg = load_config(config, overrides or [])
        from hydrocli.cli import output
        from hydrocli.run import provenance, runner
        from hydrocli import storage
    except ConfigError as exc:
        raise _fail(_key_hint(config, overrides or [], str(exc)), json_out=json_out)
    except KeyboardInterrupt as exc:  # typer would exit 130 without a word
        typer.echo(before_run_line(exc), err=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    runs_dir = _root_dir(runs_dir)
    source = provenance.from_file(config, overrides or [])
    show_bar = progress and not json_out and sys.stderr.isatty() and sys.stdout.isatty()
    if not json_out and sys.stderr.isatty():  # a first run compiles the kernels for seconds: say so
        from hydrocli.core.kernels import compile_notice

        compile_notice(lambda msg: typer.echo(msg, err=True))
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
    except (ConfigError, storage.StoreError) as exc:
        raise _fail(str(exc), json_out=json_out)
    except KeyboardInterrupt as exc:  # runner.execute raises it only before the first tick
        typer.echo(before_run_line(exc), err=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    late = hold_from_now()  # the run is stored: a signal now only changes the exit code
    from hydrocli.run import finish

    finish.index(out)  # the next `list` reads the index
    code = {"complete": 0, "failed": EXIT_FAILED, "interrupted": EXIT_INTERRUPTED}[out.status]
    if strict and code == 0 and out.verdict != "stable":
        code = EXIT_NOT_STABLE
    if (out.stored_instead or out.storage_failed) and code in (0, EXIT_NOT_STABLE):
        code = EXIT_FAILED  # the run is kept, but not where it was asked to go
    if out.late_signal:
        code = EXIT_INTERRUPTED
    if json_out:
        typer.echo(output.dumps({
            "run_id": out.run_id, "path": str(out.path), "status": out.status, "reason": out.reason,
            "stability": out.stability, "verdict": out.verdict, "verdict_reason": out.verdict_reason,
            "metrics_window": out.window_note or "t >= metrics.settle_time",
            "metrics": {k: {"value": v, "units": u} for k, (v, u) in out.metrics.items()},
            **({"stored_instead": out.stored_instead} if out.stored_instead else {}),
            **({"storage_failed": out.storage_failed} if out.storage_failed else {}),
        }))
    else:
        typer.echo(f"run {out.run_id}  status {out.status}" + (f"  ({units.in_text(out.reason)})" if out.reason
                                                                  else ""))
        typer.echo(f"stored {out.path}")
        typer.echo(_metrics_table(out.metrics))
        from hydrocli.judge.metrics import window_note

        # the verdict's window (t >= metrics.settle_time) past the end of the run: the verdict,
        # judged on the whole run, is inconclusive (`show` names the window as metrics_window)
        ticks = int((out.attrs or {}).get("ticks", cfg.n_ticks))
        past = window_note(cfg, ticks * cfg.T) if ticks else ""  # (no tick ran: nothing was judged on any window)
        if out.window_note and not past and ticks:
            typer.echo(f"note: {out.window_note}", err=True)
        typer.echo(f"verdict {out.verdict}" + (f" (inconclusive: {out.window_note})" if past else "")
                   + f": {units.in_text(out.verdict_reason)}")
        # (interrupted, or failed: the one line below says so, with the reason)
        if out.verdict != "stable" and out.status not in ("interrupted", "failed"):
            typer.echo(f"warning: not stable: {units.in_text(out.stability)}", err=True)
    if out.stored_instead and code == EXIT_FAILED and out.status == "failed":
        typer.echo(f"error: run failed: {out.reason} (stored in {out.path} instead: {out.stored_instead})", err=True)
    elif out.stored_instead:
        typer.echo(f"error: {out.stored_instead}; the run was stored in {out.path} instead", err=True)
    elif out.storage_failed:
        typer.echo(f"error: {out.storage_failed}", err=True)
    elif out.late_signal:
        typer.echo(f"interrupted ({out.late_signal}) after the run was stored ({out.status})", err=True)
    elif code == EXIT_INTERRUPTED:
        typer.echo(f"interrupted: {out.reason}; the rows so far are stored in {out.path}", err=True)
    elif code == EXIT_FAILED and not json_out:
        typer.echo(f"error: run failed: {out.reason}", err=True)
    if late.pending and code != EXIT_INTERRUPTED:
        typer.echo(f"interrupted ({late.pending}) after the run was stored ({out.status})", err=True)
        code = EXIT_INTERRUPTED
    raise typer.Exit(code)


@app.command()
def validate(
    config: Annotated[Path, typer.Argument(help="Experiment YAML (or a preset's name) to check.", show_default=False,
                                           metavar="CONFIG")],
    overrides: Annotated[Optional[list[str]], typer.Argument(help="Overrides KEY=VALUE (as for run).",
                                                             show_default=False, metavar="KEY=VALUE...")] = None,
    resolved: Annotated[bool, typer.Option("--resolved", help="Print the resolved config (all defaults).")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object: the config's path, its name "
                                           "and its resolved settings (errors too: {\"error\": ...}).")] = False,
):
    """Check a config in full without running it (exit 0 if valid, 2 with one line if not).

    Example:  hydroservo validate configs/ch2_closed_loop_sine.yaml controller.gains.Kp=100
    """
    from hydrocli.config import ConfigError, load_config

    config = _config_path(config)
    try:
        cfg = load_config(config, overrides or [])
        from hydrocli.run.build import build

        if sys.stderr.isatty():  # building compiles the kernels on a first run
            from hydrocli.core.kernels import compile_notice

            compile_notice(lambda msg: typer.echo(msg, err=True))
        build(cfg)  # also checks what only building can (e.g. controller parameters)
    except ConfigError as exc:
        raise _fail(_key_hint(config, overrides or [], str(exc)), json_out=json_out)
    if json_out:
        import yaml

        from hydrocli.cli.output import dumps

        typer.echo(dumps({"config": str(config), "valid": True, "name": cfg.name,
                          "resolved": yaml.safe_load(cfg.resolved_yaml())}))
    elif resolved:
        typer.echo(cfg.resolved_yaml(), nl=False)
    else:
        typer.echo(f"{config}: ok ({cfg.name}: {cfg.plant.model} plant, {cfg.controller.type}, "
                   f"{cfg.reference.kind} {cfg.reference.quantity}, {cfg.duration:g} s at {cfg.rate:g} Hz)")


@app.command("presets")
def presets_(json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False):
    """List the presets: the shipped experiment configs, with what each one runs.

    Presets are the YAML files of the nearest configs/ folder (here or above) and those shipped
    with the package; run one by its name.

    Example:  hydroservo presets, then hydroservo run sim_ch4_pressure_tracking
    """
    from hydrocli.core import presets

    found = presets.presets()
    if json_out:
        from hydrocli.cli.output import dumps

        typer.echo(dumps({p.name: {"path": str(p.path), "description": p.description} for p in found}))
        return
    if not found:
        raise _fail("no presets found (no configs/ folder here or above, and none shipped with the package)")
    w = max(len(p.name) for p in found)
    for p in found:
        typer.echo(f"{p.name:<{w}}  {p.description}")
    folders = ", ".join(sorted({str(p.path.parent) for p in found}))
    typer.echo(f"({len(found)} presets in {folders}; run one: hydroservo run NAME)")


@app.command("params")
def params_(set_name: Annotated[str, typer.Argument(help="Parameter set: thesis_rig, thesis_ch4_sim or "
                                                        "thesis_ch6_sim.", metavar="SET")] = "thesis_rig",
            json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False):
    """List a plant parameter set: every value with its unit, source and meaning (MODEL.md §2.4).

    Override any of them in a config (plant.params.NAME: value) or on the command line
    (hydroservo run CONFIG plant.params.k=20000).

    Example:  hydroservo params --json
    """
    from hydrocli.model.params import DERIVED, PARAM_SET_NOTES, PARAM_SETS, PlantParams

    if set_name not in PARAM_SETS:
        raise _fail(f"parameter set {set_name!r}: unknown (allowed: {', '.join(PARAM_SETS)})")
    P = PARAM_SETS[set_name]
    rows = [(n, getattr(P, n), *PlantParams.describe(n).values()) for n in PlantParams.names()]
    derived = [(n, getattr(P, n), u, s, d) for n, (u, s, d) in DERIVED.items()]
    if json_out:
        from hydrocli.cli.output import dumps

        typer.echo(dumps({n: {"value": v, "units": u, "source": s, "description": d}
                          for n, v, u, s, d in rows + derived}))
        return
    typer.echo(f"{'name':<11}{'value':<13}{'unit':<16}{'source':<30}description")
    for n, v, u, s, d in rows:
        typer.echo(f"{n:<11}{v:<13.6g}{u:<16}{s:<30}{d}")
    typer.echo("derived (design model, eq. 2.3):")
    for n, v, u, s, d in derived:
        typer.echo(f"{n:<11}{v:<13.6g}{u:<16}{s:<30}{d}")
    typer.echo("sets (plant.param_set): " + "; ".join(f"{k}: {v}" for k, v in PARAM_SET_NOTES.items()))


@app.command()
def plot(
    run_ids: Annotated[list[str], typer.Argument(help="One run id (a unique prefix, or latest: the newest run), or "
                                                      "several to overlay (measured vs modeled style).",
                                                 show_default=False, metavar="RUN...")],
    fmt: Annotated[str, typer.Option("--format", "-f", help="png, pdf or svg.", metavar="FORMAT")] = "png",
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Output folder [default: "
                                                "runs/<id>/plots/; an overlay: runs/overlays/<id>_vs_<id>/].",
                                                show_default=False, metavar="DIR")] = None,
    runs_dir: RunsDir = None,
    window: Annotated[Optional[str], typer.Option("--window", "-w", help="Time window T0:T1 in s, e.g. 7:10 "
                                                  "[default: the last 3 periods of the reference (3 s without "
                                                  "one) after metrics.settle_time; an overlay: the one that ends "
                                                  "first among its runs'].", show_default=False,
                                                  metavar="T0:T1")] = None,
):
    """Render the thesis-style figures of a run (or overlay several runs).

    Values are drawn in bar, mm, mm/s, N or kN, a valve position in µm (stored SI); an
    overlay's legend names the settings that differ between the runs.

    Picks the figures that fit the run: control input, valve position, load pressure,
    velocity, position versus time (thesis Figs. 2.6-2.23) and the friction-velocity
    relation (Figs. 2.2, 2.5); tracking runs add their own.  Prints the path of every
    figure it writes.  A run is named by its id ('hydroservo list' prints them), a unique
    prefix of it, or latest.

    Examples:

      hydroservo plot latest

      hydroservo plot RUN_A RUN_B --format pdf --out figures/

      hydroservo plot RUN --window 7:10
    """
    if fmt not in ("png", "pdf", "svg"):
        raise _fail(f"--format: got {fmt!r} (allowed: png, pdf, svg)")
    from hydrocli import storage

    runs_dir = _root_dir(runs_dir)
    from hydrocli.analysis.vouch import Vouch

    try:
        paths = [storage.find(runs_dir, rid) for rid in run_ids]
        # a damaged file can hang HDF5: a child vouches for it, its checksum
        # step while the figures are drawn (hydrocli.analysis.vouch)
        vouch = Vouch(paths).start()
    except storage.StoreError as exc:
        raise _fail(str(exc))
    from hydrocli.analysis import plots

    from hydrocli.analysis.runs import parse_window

    target = out if out is not None else (paths[0].parent / "plots" if len(paths) == 1 else
                                          plots.overlay_dir(runs_dir, [p.parent.name for p in paths]))
    try:
        written = plots.render(paths, target, fmt, parse_window(window), vouch=vouch)
    except plots.PlotError as exc:
        raise _fail(str(exc))
    finally:
        vouch.close()
    for p in written:
        typer.echo(str(p))


# ---- rig: `hydroservo rig serve` and `hydroservo rig check`; bodies in hydrocli.rig.cli
from hydrocli.rig.cli import rig_app  # noqa: E402

app.add_typer(rig_app, name="rig", short_help="Start a virtual rig, or check a device's channels before a run.")


# ---- runs as data: list, show, rerun, rm, tag, note; help formatting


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

RunArg = Annotated[str, typer.Argument(help="Run id (or a unique prefix) from 'hydroservo list', latest (the "
                                            "newest run), or a path to a run folder or its run.h5.",
                                       show_default=False, metavar="RUN")]
JsonOut = Annotated[bool, typer.Option("--json", help="Print one JSON object (errors too: {\"error\": ...}).")]


@app.command("list")
def list_(
    runs_dir: RunsDir = None,
    limit: Annotated[int, typer.Option("--limit", "-n", min=1, metavar="N",
                                       help="Show at most N runs, and say how many more there are (reads only "
                                            "those without --where/--sort).")] = 50,
    where: Annotated[Optional[list[str]], typer.Option(
        "--where", "-w", metavar="FIELD OP VALUE",
        help="Keep runs where this holds; repeat to combine. OP: = != < <= > >= ~ (contains). FIELD: a metric, "
             "plant.NAME, a config key, status, verdict, name, sweep, tag.KEY. VALUE: a number without a unit is "
             "SI (0.01 for 10 mm), or give the unit: 10mm, 25bar, 1.2kN, 5%; a word may hold * and ?.",
        show_default=False)] = None,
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
    from hydrocli.cli import runs as runs_cli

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

      hydroservo show latest

      hydroservo show latest --params

      hydroservo show latest --config > again.yaml
    """
    from hydrocli.cli import runs as runs_cli

    runs_cli.show(_root_dir(runs_dir), run_id, params, config, json_out)


@app.command()
def rerun(run_id: RunArg, runs_dir: RunsDir = None, json_out: JsonOut = False):
    """Run a stored run again, from what it stored, and compare the signals.

    It uses the stored resolved config, reference table and seed; exit 1 if the signals are not bit-identical.

    Example:  hydroservo rerun latest
    """
    from hydrocli.cli import runs as runs_cli

    raise typer.Exit(runs_cli.rerun(_root_dir(runs_dir), run_id, json_out))


@app.command()
def rm(run_ids: Annotated[list[str], typer.Argument(help="Runs to delete (ids or unique prefixes, or latest).",
                                                    show_default=False, metavar="RUN...")],
       runs_dir: RunsDir = None,
       yes: Annotated[bool, typer.Option("--yes", "-y", help="Delete without asking.")] = False):
    """Delete runs (their whole folders), after asking.

    Example:  hydroservo rm latest
    """
    from hydrocli.cli import runs as runs_cli

    runs_cli.rm(_root_dir(runs_dir), run_ids, yes)


@app.command()
def tag(run_id: RunArg,
        pairs: Annotated[Optional[list[str]], typer.Argument(help="Tags KEY=VALUE to set (KEY= removes one); "
                                                                  "none: print the run's tags.",
                                                             show_default=False, metavar="KEY=VALUE...")] = None,
        note: Annotated[Optional[str], typer.Option("--note", metavar="TEXT", help="Also add a note.",
                                                    show_default=False)] = None,
        runs_dir: RunsDir = None):
    """Tag a run (stored in meta.json beside run.h5; the run file is never rewritten).

    Example:  hydroservo tag latest rig=bench2 good=yes --note "after the seal change"
    """
    from hydrocli.cli import runs as runs_cli

    runs_cli.tag(_root_dir(runs_dir), run_id, pairs or [], note)


@app.command()
def note(run_id: RunArg,
         text: Annotated[Optional[str], typer.Argument(help="The note; none: print the run's notes.",
                                                       show_default=False, metavar="TEXT")] = None,
         runs_dir: RunsDir = None):
    """Add a note to a run, or print its notes (stored in meta.json beside run.h5).

    Example:  hydroservo note latest "friction looks higher than in Fig. 2.5"
    """
    from hydrocli.cli import runs as runs_cli

    runs_cli.note(_root_dir(runs_dir), run_id, text)


def entry() -> None:
    """The console script ``hydroservo`` (and ``python -m hydrocli``): the CLI in a process of its own."""
    main(own_process=True)


def main(own_process: bool = False) -> None:
    """Run the CLI on ``sys.argv`` and exit with the command's code (``SystemExit``).

    ``own_process``: the process ends with the command (``entry``), so the collector is paused
    through start-up and a short command ends without the interpreter's finalization
    (hydrocli.run.lifecycle); a script that calls ``main()`` keeps its process as it was."""
    from hydrocli.run import lifecycle
    from hydrocli.cli.output import stdout_failed

    if own_process:
        lifecycle.pause()  # the start-up's objects are not garbage: see hydrocli.run.lifecycle

    from hydrocli.run.interrupt import install_early

    install_early()  # SIGTERM from here on: one line and exit 130, like Ctrl-C
    try:
        app()
    except KeyboardInterrupt as exc:
        from hydrocli.run.interrupt import before_run_line

        typer.echo(before_run_line(exc), err=True)
        sys.exit(EXIT_INTERRUPTED)
    except SystemExit as exc:
        code = exc.code
        if code == 1 and type(sys.stdout).__name__ == "PacifyFlushWrapper":
            # (typer's own answer to EPIPE, stdout wrapped and exit 1: the reader closed the pipe,
            # '| head -1', having what it wanted; as hydrocli.cli.output.stdout_failed says: exit 0)
            code = 0
        try:
            if sys.stdout is not None:  # (None: started with stdout closed, ``>&-``)
                sys.stdout.flush()  # > /dev/full fails here, not at the interpreter's exit
        except OSError as err:
            code = stdout_failed(err)
        if own_process:
            lifecycle.exit_now(code)  # a short command ends here, without the interpreter's finalization
        sys.exit(code)
    except OSError as err:  # stdout could not be written mid-command (a full device, a closed pipe)
        import errno

        if err.errno not in (errno.ENOSPC, errno.EPIPE, errno.EIO, errno.EFBIG):
            raise
        sys.exit(stdout_failed(err))
    finally:
        if own_process:
            # the interpreter's last garbage collection walks every object a run allocated (0.3-0.6 s
            # after a run, benchmarks/bench_startup.py); nothing here needs it: freeze them instead
            import gc

            gc.freeze()



# ---- run files while they run: live summary
@app.command()
def watch(run_id: Annotated[str, typer.Argument(help="Run id (or a unique prefix, or a path to its run.h5), "
                                                     "from 'hydroservo list', or latest (the newest run).",
                                                show_default=False, metavar="RUN")],
          runs_dir: RunsDir = None,
          interval: Annotated[float, typer.Option("--interval", min=0.05, help="Seconds between updates.")] = 0.5,
          timeout: Annotated[Optional[float], typer.Option("--timeout", min=0.0, help="Give up after this many "
                                                           "seconds (default: until the run ends).",
                                                           show_default=False)] = None):
    """Follow a run while it is written: model time, progress, loop lateness (when the backend
    logs it) and the last value of the key signals, until the run ends.

    Works on a finished run too (one line).  Exit code: the run's (0 complete, 1 failed or
    crashed, 130 interrupted), or 124 (as timeout(1)) when it still runs at --timeout.

    Example (in a second terminal):  hydroservo watch latest --interval 1
    """
    from hydrocli import storage
    from hydrocli.cli.watch import EXIT, watch as follow  # (hydrocli.cli.watch: this function's name)

    try:
        path = storage.find(_root_dir(runs_dir), run_id, started=True)  # (a run before its first hand-over too)
    except storage.StoreError as exc:
        raise _fail(str(exc))
    tty = sys.stdout.isatty()

    def redraw(text: str) -> None:
        typer.echo("\r\033[K" + text, nl=False)

    try:
        snap = follow(path, typer.echo, redraw if tty else None, interval=interval, timeout=timeout)
    except storage.StoreError as exc:
        raise _fail(str(exc))
    if snap.status == storage.RUNNING:  # (--timeout passed first: the run goes on, this command does not)
        if tty:
            typer.echo("")
        typer.echo(f"still running after --timeout {timeout:g} s", err=True)
        raise typer.Exit(EXIT_STILL_RUNNING)
    raise typer.Exit(EXIT.get(snap.status, 0))


#: ``hydroservo watch``'s exit code when the run still runs at --timeout (timeout(1)'s)
EXIT_STILL_RUNNING = 124

# ---- sweeps
from hydrocli.cli.sweep import app as _sweep_app  # noqa: E402

app.add_typer(_sweep_app, name="sweep", short_help="Run a grid of overrides or a sweep file: resumable, local or Dask.")

# ---- commissioning a rig: excite, identify, map, choose, prove, record
from hydrocli.cli.commission import commission as _commission  # noqa: E402

app.command("commission")(_commission)


# ---- analysis: import, compare, identify, bode, analyze, export

def _analysis(fn, *args, json_out: bool = False):
    """Run an analysis command body; print its lines (or JSON); one-line errors, exit 2."""
    from hydrocli.cli.analysis import CommandError, dumps

    try:
        res = fn(*args)
    except CommandError as exc:
        raise _fail(str(exc), exc.code, json_out)
    code = 0
    if isinstance(res, tuple):
        res, code = res
    typer.echo(dumps(res) if json_out else "\n".join(res))
    if code:
        raise typer.Exit(code)


Window = Annotated[Optional[str], typer.Option("--window", "-w", help="Time window T0:T1 in s [default: "
                                              "t >= metrics.settle_time].", show_default=False)]
Fmt = Annotated[str, typer.Option("--format", "-f", help="Figure format: png, pdf or svg.")]
Out = Annotated[Optional[Path], typer.Option("--out", "-o", help="Output folder.", show_default=False)]
Json = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]


@app.command("import")
def import_(
    data: Annotated[Path, typer.Argument(help="CSV (header row of column names) or MATLAB .mat file.", metavar="DATA",
                                         show_default=False)],
    maps: Annotated[list[str], typer.Option("--map", "-m", help="SIGNAL=COLUMN[*SCALE][+OFFSET] to SI; signals: "
                                            "position, load_pressure, valve_position, command, reference.",
                                            show_default=False)],
    time: Annotated[Optional[str], typer.Option("--time", help="Time column, COLUMN[*SCALE] (to s).",
                                                show_default=False)] = None,
    rate: Annotated[Optional[float], typer.Option("--rate", help="Sample rate [Hz] instead of a time column.",
                                                  show_default=False)] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Run name [default: the file's stem].",
                                                show_default=False)] = None,
    config: Annotated[Optional[Path], typer.Option("--config", help="A config describing the rig (plant "
                                                   "parameters).", show_default=False)] = None,
    runs_dir: RunsDir = None,
):
    """Import rig data (CSV or .mat) as a run of kind 'measured'.

    list, show, plot, compare, identify, bode and export read it like any run.

    Example:

      hydroservo import docs/example_rig_data.csv --time t_s --map position=x_mm*1e-3 \\
        --map load_pressure=PL_bar*1e5 --map valve_position=xv_um*1e-6 --map command=u_V
    """
    from hydrocli.cli.analysis import do_import

    _analysis(do_import, data, maps, _root_dir(runs_dir), time, rate, name, config)


@app.command()
def compare(
    run_ids: Annotated[list[str], typer.Argument(help="Runs; the first is the reference (e.g. the measured one).",
                                                 show_default=False, metavar="RUN...")],
    window: Window = None,
    signals: Annotated[Optional[list[str]], typer.Option("--signal", "-s", help="Signal to compare (repeat) "
                                                         "[default: the measured channels, command, force].",
                                                         show_default=False)] = None,
    rerun: Annotated[Optional[Path], typer.Option("--rerun", help="Config to re-run on the first run's command "
                                                  "trace (open loop, table reference) and compare with.",
                                                  show_default=False)] = None,
    overrides: Annotated[Optional[list[str]], typer.Option("--set", help="Override for --rerun, KEY=VALUE.",
                                                           show_default=False)] = None,
    out: Out = None, fmt: Fmt = "png", json_out: Json = False, runs_dir: RunsDir = None,
):
    """Compare runs: metrics side by side, fit metrics, overlays with a difference panel.

    Fit metrics of each run against the first per shared signal (NRMSE, max error, lag by
    cross-correlation) over a window (the first line of the output says which); overlays with
    one colour per run and a difference panel go into runs/overlays/, never into a run's own
    folder. The overlays show the last three periods of a periodic reference within that
    window, as plot does.

    Examples:

      hydroservo compare MEASURED SIM --window 2:10

      hydroservo compare MEASURED --rerun configs/ch2_open_loop_sine.yaml
    """
    from hydrocli.cli.analysis import do_compare

    _analysis(do_compare, run_ids, _root_dir(runs_dir), window, signals, rerun, overrides or [], out, fmt, json_out,
              json_out=json_out)


@app.command()
def identify(
    run_ids: Annotated[list[str], typer.Argument(metavar="RUN...", help="Run ids (or prefixes) of one plant: "
                                                 "their regressions are stacked.", show_default=False)],
    window: Window = None,
    what: Annotated[str, typer.Option("--what", help="all, mechanics (m, k, F_offset, friction) or hydraulics "
                                      "(alpha, beta, gamma).")] = "all",
    velocity: Annotated[str, typer.Option("--velocity", help="measured (the measured position through a "
                                          "zero-phase Gaussian derivative filter, as on a rig) or true (a sim's "
                                          "true velocity, to check the method).")] = "measured",
    out: Out = None, fmt: Fmt = "png", json_out: Json = False, runs_dir: RunsDir = None,
):
    """Identify m, k, F_offset, friction and alpha, beta, gamma (eq. 2.3) with 95 % intervals.

    From the measured channels (position, pressure, valve; velocity and acceleration from the
    position by a zero-phase filter) by bounded least squares; a parameter the data do not
    determine is reported as such and left out.  Residual plots and a parameter file
    (runs/<id>/identify/params.yaml) that always validates, read by a config as
    plant.params: {file: ...} or controller.model: {file: ...}.  The excitation it needs
    (velocity range, acceleration at several frequencies, condition number) is checked and
    reported.

    Several runs of one plant (e.g. the excitation runs of configs/ident_excite_sine.yaml and
    configs/ident_excite_chirp.yaml) are identified together, each through its own filters,
    one parameter set.

    Examples:

      hydroservo identify latest

      hydroservo identify RUN_SINE RUN_CHIRP    (the two excitation runs, stacked)
    """
    from hydrocli.cli.analysis import do_identify

    _analysis(do_identify, run_ids, _root_dir(runs_dir), window, what, velocity, out, fmt, json_out,
              json_out=json_out)


@app.command()
def bode(
    run_id: Annotated[str, typer.Argument(metavar="RUN", help="Run id (or prefix) of a chirp or broadband run.",
                                          show_default=False)],
    input: Annotated[str, typer.Option("--input", "-i", help="Input signal.")] = "command",
    output: Annotated[str, typer.Option("--output", "-y", help="Output signal.")] = "valve_position",
    fmax: Annotated[Optional[float], typer.Option("--fmax", help="Highest frequency [Hz] [default: a chirp "
                                                  "reference's highest, else the Nyquist frequency].",
                                                 show_default=False)] = None,
    nperseg: Annotated[Optional[int], typer.Option("--nperseg", min=16, help="Welch segment length [samples].",
                                                   show_default=False)] = None,
    window: Window = None, out: Out = None, fmt: Fmt = "png", json_out: Json = False,
    runs_dir: RunsDir = None,
):
    """Frequency response between two logged signals, with coherence, against the linearised model.

    The estimate is Welch's H1 = Pxy/Pxx over the run's window; the model curve is the same
    loop linearised about its operating point (sampled, ZOH included).

    Examples, on a run of configs/valve_frf_chirp.yaml:

      hydroservo bode RUN --fmax 250

      hydroservo bode RUN --input reference --output load_pressure
    """
    from hydrocli.cli.analysis import do_bode

    _analysis(do_bode, run_id, _root_dir(runs_dir), window, input, output, fmax, nperseg, out, fmt, json_out,
              json_out=json_out)


@app.command()
def analyze(
    config: Annotated[Path, typer.Argument(metavar="CONFIG", help="Experiment YAML.", show_default=False)],
    overrides: Annotated[Optional[list[str]], typer.Argument(help="Overrides KEY=VALUE (as for run).", metavar="KEY=VALUE...",
                                                             show_default=False)] = None,
    sweep: Annotated[Optional[list[str]], typer.Option("--sweep", help="Grid axis in the sweep grammar: "
                                                       "KEY=V1,V2,... or KEY='range(start,stop,step)' (stop "
                                                       "excluded); a key may be its last parts (k3). One or two.",
                                                       show_default=False)] = None,
    measured: Annotated[Optional[Path], typer.Option("--measured", help="Measured sweep map (CSV: the axes "
                                                     "and a verdict column) to overlay.",
                                                     show_default=False)] = None,
    strict: Annotated[bool, typer.Option("--strict", help="Exit 3 when the config's loop is not stable: the sampled loop's spectral radius, or, for a continuous-timing controller, its continuous modes.")] = False,
    out: Out = None, fmt: Fmt = "png", json_out: Json = False,
):
    """Predict stability: linearise the closed loop about its operating point.

    One engine tick (plant + estimators + controller) through the real kernels:
    continuous-time modes and the sampled loop's spectral radius; with --sweep, the predicted map.
    Over a measured map (a sweep's runs): hydroservo sweep plot SWEEP --predicted.

    Examples:

      hydroservo analyze configs/rig_ch4_pressure_tracking.yaml controller.velocity.estimator=true \\
        controller.velocity.median=false controller.pressure_filter.enabled=false

      hydroservo analyze configs/rig_ch4_pressure_tracking.yaml controller.velocity.estimator=true \\
        controller.velocity.median=false --sweep 'k3=range(100,2001,380)' --sweep rate=1000,2000,5000,10000
    """
    from hydrocli.cli.analysis import do_analyze

    _analysis(do_analyze, config, overrides or [], sweep or [], out, fmt, json_out, strict, measured,
              json_out=json_out)


@app.command()
def export(
    run_id: Annotated[str, typer.Argument(metavar="RUN", help="Run id (or prefix).", show_default=False)],
    fmt: Annotated[str, typer.Option("--format", "-f", help="csv, mat or netcdf.")] = "csv",
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="File (or folder) [default: "
                                                "runs/<id>/<id>.csv|.mat|.nc].", show_default=False)] = None,
    signals: Annotated[Optional[list[str]], typer.Option("--signal", "-s", help="Signal to export (repeat) "
                                                         "[default: all].", show_default=False)] = None,
    window: Annotated[Optional[str], typer.Option("--window", "-w", help="Time window T0:T1 in s "
                                                  "[default: the whole record].", show_default=False)] = None,
    runs_dir: RunsDir = None,
):
    """Export a run as CSV, MATLAB .mat or NetCDF.

    Values in SI, as stored. CSV at full float64 precision (%.17g: every value reads back
    to the same double), t first, after one comment line of provenance (pandas:
    read_csv(FILE, comment="#")); .mat by scipy.io.savemat, NetCDF-3 by
    scipy.io.netcdf_file; only the signals and the window asked for are read.

    Example:  hydroservo export RUN --format mat --signal position --signal load_pressure
    """
    from hydrocli.cli.analysis import do_export

    _analysis(do_export, run_id, _root_dir(runs_dir), fmt, out, window or "-inf:inf", signals)


cli_format.polish(app)

if __name__ == "__main__":
    main()
