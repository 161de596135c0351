"""``hydroservo``: the command line.  Thin: parse, validate, call one library function.

Exit codes: 0 ok, 1 run failed, 2 usage or config error, 3 sweep partly failed,
130 interrupted.  Domain errors print one line on stderr, never a traceback.
"""

from __future__ import annotations

import json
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
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130
EXIT_NOT_STABLE = 3  # run --strict: completed, but the verdict is not stable

RunsDir = Annotated[Path, typer.Option("--runs-dir", envvar="HYDROSERVO_RUNS",
                                       help="Where runs are stored.", show_default=True)]


def _fail(msg: str, code: int = EXIT_USAGE) -> typer.Exit:
    typer.echo(f"error: {msg}", err=True)
    return typer.Exit(code)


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
                                           show_default=False)],
    overrides: Annotated[Optional[list[str]], typer.Argument(
        help="Dotted overrides KEY=VALUE, e.g. plant.params.k=20000 duration=5.", show_default=False)] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object (run id, status, metrics).")] = False,
    runs_dir: RunsDir = Path("runs"),
    progress: Annotated[bool, typer.Option(help="Progress bar on stderr (only on a terminal).")] = True,
    strict: Annotated[bool, typer.Option("--strict", help="Exit 3 unless the verdict is stable (limit_cycle, "
                                         "saturated, hit_limit, diverged), for scripts and sweeps.")] = False,
):
    """Run one experiment and store it under runs/<run_id>/run.h5.

    The config is validated in full first; nothing is written if it is wrong.

    Examples:

      hydroservo run configs/ch2_open_loop_sine.yaml

      hydroservo run configs/ch2_open_loop_sine.yaml plant.params.k=20000 duration=5

      hydroservo run configs/ch2_closed_loop_square.yaml --json

      hydroservo run --strict configs/sim_ch4_k3_2000.yaml   # exits 3: limit_cycle
    """
    from hydrocli.config import ConfigError, load_config

    from hydrocli.interrupt import before_run_line, hold_from_now

    try:
        cfg = load_config(config, overrides or [])
        from hydrocli import runner, store
    except ConfigError as exc:
        raise _fail(str(exc))
    except KeyboardInterrupt as exc:  # typer would exit 130 without a word
        typer.echo(before_run_line(exc), err=True)
        raise typer.Exit(EXIT_INTERRUPTED)

    show_bar = progress and not json_out and sys.stderr.isatty() and sys.stdout.isatty()
    if not json_out and sys.stderr.isatty():  # a first run compiles the kernels for seconds: say so
        from hydrocli.kernels import compile_notice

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
                                     progress=lambda k: bar.update(task, completed=k, t=k * cfg.T))
        else:
            out = runner.execute(cfg, runs_dir)
    except (ConfigError, store.StoreError) as exc:
        raise _fail(str(exc))
    except KeyboardInterrupt as exc:  # runner.execute raises it only before the first tick
        typer.echo(before_run_line(exc), err=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    late = hold_from_now()  # the run is stored: a signal now only changes the exit code
    code = {"complete": 0, "failed": EXIT_FAILED, "interrupted": EXIT_INTERRUPTED}[out.status]
    if strict and code == 0 and out.verdict != "stable":
        code = EXIT_NOT_STABLE
    if (out.stored_instead or out.storage_failed) and code in (0, EXIT_NOT_STABLE):
        code = EXIT_FAILED  # the run is kept, but not where it was asked to go
    if out.late_signal:
        code = EXIT_INTERRUPTED
    if json_out:
        typer.echo(json.dumps({
            "run_id": out.run_id, "path": str(out.path), "status": out.status, "reason": out.reason,
            "stability": out.stability, "verdict": out.verdict, "verdict_reason": out.verdict_reason,
            "metrics_window": out.window_note or "t >= metrics.settle_time",
            "metrics": {k: {"value": v, "units": u} for k, (v, u) in out.metrics.items()},
            **({"stored_instead": out.stored_instead} if out.stored_instead else {}),
            **({"storage_failed": out.storage_failed} if out.storage_failed else {}),
        }))
    else:
        typer.echo(f"run {out.run_id}  status {out.status}" + (f"  ({out.reason})" if out.reason else ""))
        typer.echo(f"stored {out.path}")
        typer.echo(_metrics_table(out.metrics))
        if out.window_note:
            typer.echo(f"note: {out.window_note}", err=True)
        typer.echo(f"verdict {out.verdict}: {out.verdict_reason}")
        if out.verdict != "stable":
            typer.echo(f"warning: not stable: {out.stability}", err=True)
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
    config: Annotated[Path, typer.Argument(help="Experiment YAML to check.", show_default=False)],
    overrides: Annotated[Optional[list[str]], typer.Argument(help="Dotted overrides KEY=VALUE.",
                                                             show_default=False)] = None,
    resolved: Annotated[bool, typer.Option("--resolved", help="Print the resolved config (all defaults).")] = False,
):
    """Check a config in full without running it (exit 0 if valid, 2 with one line if not).

    Example:  hydroservo validate configs/ch2_closed_loop_sine.yaml controller.gains.Kp=100
    """
    from hydrocli.config import ConfigError, load_config

    try:
        cfg = load_config(config, overrides or [])
        from hydrocli import runner

        if sys.stderr.isatty():  # building compiles the kernels on a first run
            from hydrocli.kernels import compile_notice

            compile_notice(lambda msg: typer.echo(msg, err=True))
        runner.build(cfg)  # also checks what only building can (e.g. controller parameters)
    except ConfigError as exc:
        raise _fail(str(exc))
    if resolved:
        typer.echo(cfg.resolved_yaml(), nl=False)
    else:
        typer.echo(f"{config}: ok ({cfg.name}: {cfg.plant.model} plant, {cfg.controller.type}, "
                   f"{cfg.reference.kind} {cfg.reference.quantity}, {cfg.duration:g} s at {cfg.rate:g} Hz)")


@app.command("list")
def list_(runs_dir: RunsDir = Path("runs"),
          limit: Annotated[int, typer.Option("--limit", "-n", min=1, help="Show at most this many runs.")] = 50):
    """List stored runs, newest first: id, name, status, duration and key metrics.

    Example:  hydroservo list -n 10
    """
    from hydrocli import store
    from hydrocli.metrics import KEY_METRICS

    runs = store.list_runs(runs_dir)[:limit]
    if not runs:
        typer.echo(f"no runs in {runs_dir}/ (make one: hydroservo run configs/ch2_open_loop_sine.yaml)")
        return
    w = max(len(r.run_id) for r in runs)
    typer.echo(f"{'run_id':<{w}}  {'status':<11} {'duration':>13}  key metrics")
    for r in runs:
        keys = [f"{k}={_fmt(*r.metrics[k])}" for k in KEY_METRICS if k in r.metrics]
        planned = float(r.attrs.get("duration_s", 0))
        done = int(r.attrs.get("ticks", 0)) / float(r.attrs.get("rate_Hz", 1) or 1)
        dur = f"{planned:g}s" if r.attrs.get("status") == "complete" else f"{done:g}/{planned:g}s"
        typer.echo(f"{r.run_id:<{w}}  {r.attrs.get('status', '?'):<11} {dur:>13}  " + "  ".join(keys))


@app.command()
def show(run_id: Annotated[str, typer.Argument(help="Run id (or a unique prefix), from 'hydroservo list'.",
                                               show_default=False)],
         runs_dir: RunsDir = Path("runs"),
         params: Annotated[bool, typer.Option("--params", help="Also list the plant parameters with units and "
                                                                "sources.")] = False,
         json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False):
    """Show a run: provenance, status, resolved config and metrics.

    Example:  hydroservo show 20261212T0815  --params
    """
    from hydrocli import store

    try:
        info = store.info(runs_dir, run_id)
    except store.StoreError as exc:
        raise _fail(str(exc))
    a = info.attrs
    pp = {}
    if params:
        pp = store.load_plant_params(info.path)
    if json_out:
        typer.echo(json.dumps({"run_id": info.run_id, "path": str(info.path),
                               "attrs": {k: (v.item() if hasattr(v, "item") else v) for k, v in a.items()},
                               "metrics": {k: {"value": v, "units": u} for k, (v, u) in info.metrics.items()},
                               **({"plant_params": pp} if params else {})}))
        return
    typer.echo(f"run        {info.run_id}")
    typer.echo(f"file       {info.path}")
    for key in ("status", "reason", "stability", "created", "hydroservo_version", "backend", "seed", "config_sha256"):
        if key in a and a[key] != "":
            typer.echo(f"{key:<10} {a[key]}")
    typer.echo(f"ticks      {a.get('ticks')} of {a.get('ticks_planned')}")
    typer.echo("config:")
    typer.echo("\n".join("  " + line for line in str(a.get("config", "")).splitlines()))
    typer.echo("metrics:")
    typer.echo(_metrics_table(info.metrics))
    if params:
        typer.echo("plant parameters:")
        for k, (v, u, s) in pp.items():
            typer.echo(f"  {k:<10} {v:<12.6g} {u:<16} {s}")


@app.command("params")
def params_(set_name: Annotated[str, typer.Argument(help="Parameter set: thesis_rig, thesis_ch4_sim or "
                                                        "thesis_ch6_sim.")] = "thesis_rig",
            json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False):
    """List a plant parameter set: every value with its unit, source and meaning (MODEL.md §2.4).

    Override any of them in a config (plant.params.NAME: value) or on the command line
    (hydroservo run CONFIG plant.params.k=20000).

    Example:  hydroservo params --json
    """
    from hydrocli.params import DERIVED, PARAM_SET_NOTES, PARAM_SETS, PlantParams

    if set_name not in PARAM_SETS:
        raise _fail(f"parameter set {set_name!r}: unknown (allowed: {', '.join(PARAM_SETS)})")
    P = PARAM_SETS[set_name]
    rows = [(n, getattr(P, n), *PlantParams.describe(n).values()) for n in PlantParams.names()]
    derived = [(n, getattr(P, n), u, s, d) for n, (u, s, d) in DERIVED.items()]
    if json_out:
        typer.echo(json.dumps({n: {"value": v, "unit": u, "source": s, "description": d}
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
    run_ids: Annotated[list[str], typer.Argument(help="One run id, or several to overlay (measured vs modeled "
                                                      "style).", show_default=False)],
    fmt: Annotated[str, typer.Option("--format", "-f", help="png, pdf or svg.")] = "png",
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Output folder [default: "
                                                "runs/<first id>/plots/].", show_default=False)] = None,
    runs_dir: RunsDir = Path("runs"),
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

    try:
        paths = [store.find(runs_dir, rid) for rid in run_ids]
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


# ---- rig: `hydroservo rig serve` and `hydroservo rig check` (issue 6); bodies in hydrocli.rig_cli
from hydrocli.rig_cli import rig_app  # noqa: E402

app.add_typer(rig_app, name="rig")


def main() -> None:
    from hydrocli.interrupt import install_early

    install_early()  # SIGTERM from here on: one line and exit 130, like Ctrl-C
    try:
        app()
    except KeyboardInterrupt as exc:
        from hydrocli.interrupt import before_run_line

        typer.echo(before_run_line(exc), err=True)
        sys.exit(EXIT_INTERRUPTED)
    finally:
        # the interpreter's last garbage collection walks every object a run allocated (0.3-0.6 s
        # after a run, benchmarks/bench_startup.py); nothing here needs it: freeze them instead
        import gc

        gc.freeze()


if __name__ == "__main__":
    main()


# ---- run files while they run: live summary (issue 6)
@app.command()
def watch(run_id: Annotated[str, typer.Argument(help="Run id (or a unique prefix, or a path to its run.h5), "
                                                     "from 'hydroservo list'.", show_default=False)],
          runs_dir: RunsDir = Path("runs"),
          interval: Annotated[float, typer.Option("--interval", min=0.05, help="Seconds between updates.")] = 0.5,
          timeout: Annotated[Optional[float], typer.Option("--timeout", min=0.0, help="Give up after this many "
                                                           "seconds (default: until the run ends).",
                                                           show_default=False)] = None):
    """Follow a run while it is written: model time, progress, loop lateness (when the backend
    logs it) and the last value of the key signals, until the run ends.

    Works on a finished run too (one line).  Exit code: the run's (0 complete, 1 failed or
    crashed, 130 interrupted).

    Example (in a second terminal):  hydroservo watch 20261212T0815 --interval 1
    """
    from hydrocli import store
    from hydrocli import watch as _watch

    try:
        path = store.find(runs_dir, run_id)
    except store.StoreError as exc:
        raise _fail(str(exc))
    tty = sys.stdout.isatty()

    def redraw(text: str) -> None:
        typer.echo("\r\033[K" + text, nl=False)

    try:
        snap = _watch.watch(path, typer.echo, redraw if tty else None, interval=interval, timeout=timeout)
    except store.StoreError as exc:
        raise _fail(str(exc))
    raise typer.Exit(_watch.EXIT.get(snap.status, 0))

# ---- sweeps (issue 7)
from hydrocli.sweep.cli import app as _sweep_app  # noqa: E402

app.add_typer(_sweep_app, name="sweep")
