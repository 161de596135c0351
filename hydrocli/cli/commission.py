"""``hydroservo commission``: the command's body (the stages: hydrocli.commission).

Imports of the library sit inside the function: typer builds every command at start-up, and
``--help`` must not load numpy, numba, h5py or pydantic.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_NOT_STABLE = 1, 2, 130, 3


def _floats(text: Optional[str], what: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise typer.BadParameter(f"{what}: expected numbers separated by commas, got {text!r}") from None
    if not vals or any(v <= 0 for v in vals):
        raise typer.BadParameter(f"{what}: expected positive numbers separated by commas, got {text!r}")
    return vals


def commission(
    config: Annotated[Path, typer.Argument(help="Rig config (a daq backend; sim for a dry run), or a preset's "
                                           "name, e.g. rig_ch6_force_tracking_1hz_daq.", show_default=False,
                                           metavar="CONFIG")],
    overrides: Annotated[Optional[list[str]], typer.Argument(
        help="Overrides of the rig config in Hydra's grammar, e.g. backend.address=unix:rig.sock.",
        show_default=False, metavar="KEY=VALUE...")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="The commissioning's name (its folder under "
                                                "runs/commissions/; default: the config's name and the time).",
                                                show_default=False)] = None,
    k3: Annotated[Optional[str], typer.Option("--k3", metavar="LIST", help="Pressure-error gains to map [1/s], "
                                              "comma-separated [default: 2000,3500,5000,7500,10000].",
                                              show_default=False)] = None,
    k4: Annotated[Optional[str], typer.Option("--k4", metavar="LIST", help="Valve-error gains to map [1/s] "
                                              "[default: 1000,2000,4000].", show_default=False)] = None,
    estimators: Annotated[str, typer.Option("--options", metavar="LIST",
                                            help="Estimator options to map: lpd (the thesis's LPD and median, "
                                                 "F_est = k x1 + m a_hat), observer (the Kalman velocity "
                                                 "observer), load (the LPD, F_est = k x1: the law tracks the "
                                                 "load force).")] = "lpd,observer,load",
    workers: Annotated[Optional[int], typer.Option("--workers", min=1, help="Worker processes of the coarse "
                                                   "sweep [default: one per core].", show_default=False)] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print commission.json (identified, chosen, margin, "
                                           "proof).")] = False,
    runs_dir: Annotated[Optional[Path], typer.Option(
        "--runs-dir", envvar="HYDROSERVO_RUNS", metavar="DIR", show_default=False,
        help="Where runs are stored (default: $HYDROSERVO_RUNS, else the nearest runs/ folder here or above, "
             "else ./runs).")] = None,
):
    """Commission a rig from data: excite, identify, map, choose, prove, record.

    Runs designed excitation runs within the config's safety limits, identifies the plant
    (m, k, friction, alpha, beta, gamma with 95 % intervals), maps the sampled loop's
    stability over k3, k4 and the velocity estimator on the identified model (linearised,
    and a coarse sweep in simulation with the rig's sensors), chooses the settings with the
    least predicted load-force error that keep the margin (stable with the plant's m, k, Ch,
    Cv each +-20 % off and with either gain doubled), and proves them with adaptive force
    tracking on the rig.  Everything goes into runs/commissions/NAME/: params.yaml,
    commissioned.yaml (hydroservo run it to repeat the proof), report.md with its figures,
    commission.json.  Every run is an ordinary run, tagged commission=NAME.

    Exit codes: 0 proof stable, 3 proof completed but not stable, 1 proof failed, 2 a stage
    could not go on (the runs so far are kept).

    Examples:

      hydroservo rig serve rig_ch6_force_tracking_1hz_daq --params configs/plants/plant_a.yaml --socket rig.sock &

      hydroservo commission rig_ch6_force_tracking_1hz_daq backend.address=unix:rig.sock
    """
    from hydrocli.cli.output import dumps, fail
    from hydrocli.config import ConfigError
    from hydrocli.core import presets
    from hydrocli.core.kernels import compile_notice

    try:
        config = presets.resolve(config)
    except presets.PresetError:
        pass
    try:
        from hydrocli import commission as cm
        from hydrocli import storage
        from hydrocli.commission.search import ESTIMATORS

        ests = tuple(e.strip() for e in estimators.split(",") if e.strip())
        bad = [e for e in ests if e not in ESTIMATORS]
        if bad or not ests:
            raise fail(f"--options {estimators!r}: unknown {', '.join(bad) or '(none)'} "
                       f"(allowed: {', '.join(ESTIMATORS)})", EXIT_USAGE, json_out)
        d = cm.Grid()
        grid = cm.Grid(_floats(k3, "--k3") or d.k3, _floats(k4, "--k4") or d.k4, ests)
        root = storage.resolve_root(runs_dir)
        say = lambda s: typer.echo(s, err=True)  # noqa: E731 - one line per stage, on stderr (the JSON is stdout's)
        if sys.stderr.isatty() and not json_out:
            compile_notice(lambda msg: typer.echo(msg, err=True))
        doc = cm.commission(config, overrides or [], root, cm.Options(grid, name, workers), say)
    except (ConfigError, cm.CommissionError, storage.StoreError) as exc:
        raise fail(str(exc), EXIT_USAGE, json_out)
    except FileExistsError as exc:
        raise fail(f"commission: the folder {exc.filename} exists already: give another --name", EXIT_USAGE,
                   json_out)
    except KeyboardInterrupt:
        typer.echo("interrupted: the runs so far are kept", err=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    proof = doc.get("proof", {})
    if json_out:
        typer.echo(dumps(doc))
    else:
        typer.echo(f"commission {doc['name']}: proof {proof.get('run_id')} {proof.get('status')}, "
                   f"verdict {proof.get('verdict')}")
        typer.echo(f"folder {doc['folder']}")
        typer.echo(f"repeat: hydroservo run {doc['commissioned']}")
    if proof.get("status") != "complete":
        raise typer.Exit(EXIT_FAILED)
    if proof.get("verdict") != "stable":
        if not json_out:
            typer.echo(f"warning: the proof is not stable: {proof.get('verdict_reason')}", err=True)
        raise typer.Exit(EXIT_NOT_STABLE)
    raise typer.Exit(0)


__all__ = ["commission"]
