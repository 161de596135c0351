"""``hydroservo rig``: the rig's own commands (``serve`` a virtual rig, ``check`` a device).

Command bodies live here (the virtual rig itself: hydrocli.rig.virtual); hydrocli.cli adds this
sub-app.  The rig depends on the library (config, backends, model), never the other way.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Annotated, Optional

import typer

from hydrocli.core import helptext as cli_format

rig_app = typer.Typer(
    name="rig",
    cls=cli_format.HelpGroup,
    help="The rig side of a daq run: start a virtual rig, or check a device's channels before a run.\n\n"
    "Start with:  hydroservo rig serve   (prints its address for backend.address)",
    no_args_is_help=True,
    rich_markup_mode=None,  # (plain help text: '[default: ...]' shows, hydrocli.cli)
    context_settings=cli_format.CONTEXT,
)

EXIT_FAILED, EXIT_USAGE = 1, 2


def _fail(msg: str, code: int = EXIT_USAGE) -> typer.Exit:
    typer.echo(f"error: {msg}", err=True)
    return typer.Exit(code)


def _load(config: Optional[Path], overrides: list[str], params: Optional[Path] = None):
    """The experiment config (or a default daq config when none is given), validated in full.
    ``params``: a parameter file (as ``hydroservo identify`` writes it) whose ``plant.params``
    go in as overrides before the command line's own."""
    from hydrocli.config import ConfigError, apply_overrides, expand_parameter_files, load_config, validate_dict

    if config is not None and "=" in config.name and not config.exists():
        config, overrides = None, [str(config), *overrides]  # `rig serve KEY=VALUE ...`: no config
    try:
        if params is not None:
            node = {"plant": {"params": {"file": str(params)}}}
            expand_parameter_files(node, Path.cwd(), "--params")
            overrides = [f"plant.params.{k}={v!r}" for k, v in node["plant"]["params"].items()] + overrides
        if config is None:
            raw = {"name": "virtual_rig", "backend": {"type": "daq"}}
            overridden = apply_overrides(raw, overrides)  # sets raw in place
            return validate_dict(raw, "<rig defaults>", overridden=overridden)
        return load_config(config, overrides)
    except ConfigError as exc:
        raise _fail(str(exc))


@rig_app.command()
def serve(
    config: Annotated[Optional[Path], typer.Argument(metavar="CONFIG",
        help="Experiment YAML whose plant, sensors and backend (channels, watchdog, virtual.faults) "
        "the rig takes; none: the thesis rig with default channels.", show_default=False)] = None,
    overrides: Annotated[Optional[list[str]], typer.Argument(metavar="KEY=VALUE...",
        help="Dotted overrides KEY=VALUE, e.g. backend.watchdog=0.05 or plant.params.k=20000.",
        show_default=False)] = None,
    params: Annotated[Optional[Path], typer.Option("--params", help="A parameter file (hydroservo identify "
        "writes one): its plant.params go in before the overrides.", show_default=False)] = None,
    socket_path: Annotated[Optional[Path], typer.Option("--socket", help="Unix socket to listen on "
                                                        "[default: a fresh one under the temp folder].",
                                                        show_default=False)] = None,
    log: Annotated[Optional[Path], typer.Option("--log", help="Also append the rig's log (connections, "
                                                "watchdog, faults, safe output) to this file.")] = None,
    fifo: Annotated[Optional[int], typer.Option("--fifo", min=1, max=99, help="Run the rig under SCHED_FIFO "
                                                "at this priority where the OS allows it.")] = None,
):
    """Start a virtual rig: the plant integrated in wall-clock time behind a board-like socket.

    It first says which plant it simulates (parameter set, overrides in display units, a sha256 of the resolved parameters; stderr), prints its address (unix:PATH) on stdout, then serves one runner at a time until Ctrl-C or SIGTERM. Put the address in backend.address of a daq config to run on it.

    Its watchdog writes the safe output when no command arrives for backend.watchdog seconds or the runner disconnects; the log (stderr, and --log) says when. Each connection starts the plant afresh from plant.initial. Every client is told the plant in the handshake: a daq run stores it (rig_plant, rig_plant_sha256) and warns when it is not the config's own.

    Examples:

      hydroservo rig serve

      hydroservo rig serve plant.params.k=20000

      hydroservo rig serve configs/rig_ch6_force_tracking_1hz_daq.yaml --socket /tmp/rig.sock --log rig.log

      hydroservo run configs/rig_ch6_force_tracking_1hz_daq.yaml backend.address=unix:/tmp/rig.sock
    """
    cfg = _load(config, overrides or [], params)
    import sys

    from hydrocli.backends.drivers.virtual import describe_plant, describe_sensors, served_plant
    from hydrocli.rig.virtual import serve as _serve  # (here: every command imports this module)

    plant = served_plant(cfg)
    typer.echo(f"virtual rig: simulating the {describe_plant(plant)}, substeps {plant['substeps']}, "
               f"{describe_sensors(plant['sensors'])}"
               + ("" if config is not None or params is not None else " (no CONFIG: the defaults)"), err=True)

    path = socket_path or Path(tempfile.mkdtemp(prefix="hsrig-")) / "rig.sock"
    if len(str(path)) > 100:
        raise _fail(f"--socket {path}: too long for a Unix socket (at most 100 characters)")
    if not path.parent.is_dir():
        raise _fail(f"--socket {path}: no such folder {path.parent}")

    def ready(address: str) -> None:
        typer.echo(address)
        sys.stdout.flush()

    try:
        _serve(cfg, str(path), str(log) if log else None, ready=ready, fifo=fifo)
    except OSError as exc:
        raise _fail(f"--socket {path}: cannot listen: {exc.strerror or exc}")


def _noise(v) -> float:
    """A channel's noise (sd) from its sample-to-sample scatter, sd(v[k+1] - v[k]) / sqrt(2): white
    noise gives its sd, and the piston's slow drift while the valve is held at the safe output
    (millimetres in a second) does not count, as the plain sd of the samples would."""
    import numpy as np

    d = np.diff(v)
    return float(d.std() / np.sqrt(2.0)) if d.size else 0.0


def _with_served_load_cell(cfg, address, overrides: list[str]):
    """The defaults' config of ``rig check ADDRESS`` with the served rig's load cell among its
    channels, in the rig's own calibration, when its handshake has one (the defaults have none,
    so it would not be read); as it was otherwise."""
    from hydrocli.backends.drivers import DriverError, make_driver

    probe = make_driver(cfg)
    try:  # (the handshake alone: the check's own connection reads the channels)
        probe.open(cfg.T, "software")
        cell = ((getattr(probe, "served", None) or {}).get("channels") or {}).get("load_force")
    except DriverError as exc:  # (what the check's own open would say)
        raise _fail(f"rig check: {exc}", EXIT_FAILED)
    finally:
        probe.close()
    if not cell:
        return cfg
    gain, offset = cell
    return _load(None, [f"backend.address={address}", *overrides,
                        f"backend.channels.load_force={{physical: Dev1/ai3, gain: {float(gain)!r}, offset: {float(offset)!r}}}"])


@rig_app.command()
def check(
    config: Annotated[Path, typer.Argument(help="A daq experiment YAML (backend.type: daq), or the address "
                                           "unix:PATH of a served rig.", show_default=False,
                                           metavar="CONFIG|ADDRESS")],
    overrides: Annotated[Optional[list[str]], typer.Argument(help="Dotted overrides KEY=VALUE.", metavar="KEY=VALUE...",
                                                             show_default=False)] = None,
    seconds: Annotated[float, typer.Option("--seconds", min=0.01, max=60.0,
                                           help="How long to read every channel.")] = 1.0,
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
):
    """Open the device, read every channel, print mean and noise in SI next to the expected ranges.

    ADDRESS (unix:PATH, from hydroservo rig serve), or a config whose backend.address names one: checks THAT rig and reports the plant it serves (parameter set, sha256); nothing listening there is one line, exit 1. A config without an address: its device (the virtual driver starts a private rig).

    Writes the safe output (backend.safe_output) first and last, reads the three analog inputs (and the load cell, where the config has one or the served rig does) at the loop rate for --seconds, then closes. The noise is the sample-to-sample scatter (the piston's drift under the safe output does not count). A channel at its converter's rail or with its mean outside backend.safety fails the check (exit 1). The first thing to run on a rig.

    Examples:

      hydroservo rig check unix:/tmp/rig.sock

      hydroservo rig check rig_ch6_force_tracking_1hz_daq   # its virtual device: a private rig
    """
    served_address = str(config).startswith("unix:")
    if served_address:  # the address of a served rig: a daq config of defaults pointed at it
        cfg = _load(None, [f"backend.address={config}", *(overrides or [])])
    else:
        cfg = _load(config, overrides or [])
    from hydrocli.backends.daq_config import AI_UNITS, DaqBackendConfig

    if not isinstance(cfg.backend, DaqBackendConfig):  # the check reads the daq section's channels and driver
        raise _fail(f"{config}: backend.type: is {cfg.backend.type!r}; rig check needs a daq backend "
                    "(allowed: daq)")
    from hydrocli.backends.drivers import DriverError, make_driver
    from hydrocli.backends.pacing import Pacer

    import numpy as np  # here, not at the top: every command imports this module (hydroservo --help)

    if served_address and cfg.backend.channels.load_force is None:
        cfg = _with_served_load_cell(cfg, config, overrides or [])
    b = cfg.backend
    drv = make_driver(cfg)
    n = max(2, int(round(seconds * cfg.rate)))
    inputs = b.channels.measured()  # the three channels, then the load cell where configured
    volts = np.full((n, len(inputs)), np.nan)
    try:
        drv.open(cfg.T, "software")
        drv.write(b.safe_output)
        pacer = Pacer(cfg.T, b.timing.spin)
        pacer.start()
        for k in range(n):
            pacer.wait(k)
            volts[k] = drv.read()
            if k % 10 == 0:
                drv.write(b.safe_output)  # keeps the device's watchdog fed while the valve is held safe
        drv.write(b.safe_output)
    except DriverError as exc:
        raise _fail(f"rig check: {exc}", EXIT_FAILED)
    finally:
        drv.safe(b.safe_output)
        drv.close()
    served = getattr(drv, "served", None)
    # a served rig's own calibration turns its volts back into SI (ADDRESS: no config to say it)
    cal = served.get("channels", {}) if served_address and served else {}
    rows, bad = [], []
    for i, (name, ch) in enumerate(inputs):
        gain, offset = cal.get(name, (ch.gain, ch.offset))
        si = gain * volts[:, i] + offset
        # (the span in the calibration the values are read with: a served rig's own, where it gave one)
        lo, hi = ch.model_copy(update={"gain": gain, "offset": offset}).span
        lim = getattr(b.safety, name, None)
        edge = 1e-3 * (ch.range[1] - ch.range[0])  # within 0.1 % of the range's ends: the converter's rail
        rail = bool(np.any((volts[:, i] <= ch.range[0] + edge) | (volts[:, i] >= ch.range[1] - edge)))
        outside = lim is not None and not lim[0] <= float(si.mean()) <= lim[1]
        verdict = "at its rail" if rail else ("outside backend.safety" if outside else "ok")
        if verdict != "ok":
            bad.append(f"{name} {verdict}")
        rows.append({"channel": name, "physical": ch.physical, "units": AI_UNITS[name],
                     "mean": float(si.mean()), "noise": _noise(abs(gain) * volts[:, i]), "volts_mean": float(volts[:, i].mean()),
                     "span": [lo, hi], "safety": list(lim) if lim is not None else None, "verdict": verdict})
    info = drv.info()
    if json_out:
        typer.echo(json.dumps({"device": info.get("daq_device", b.driver), "samples": n, "rate_Hz": cfg.rate,
                               "safe_output_V": b.safe_output, "plant": served, "channels": rows, "ok": not bad}))
    else:
        from hydrocli.backends.drivers.virtual import describe_plant, describe_sensors
        from hydrocli.core import units

        typer.echo(f"{info.get('daq_device', b.driver)}: {n} samples per channel at {cfg.rate:g} Hz, "
                   f"output held at the safe {b.safe_output:g} V")
        if served is not None:
            typer.echo(f"served plant: {describe_plant(served, full=True)}, substeps {served.get('substeps', '?')}, "
                       f"{describe_sensors(served.get('sensors') or {})}")
        typer.echo(f"  {'channel':<15}{'physical':<11}{'volts':>10}{'mean':>16}{'noise (sd)':>14}   "
                   f"{'readable span':<25}{'safety limits':<25}verdict")

        def pair(lo_hi, u, name):
            big = max(map(abs, lo_hi))
            (a, du), (c, _) = units.convert(lo_hi[0], u, big, of=name), units.convert(lo_hi[1], u, big, of=name)
            return f"{a:.4g}..{c:.4g} {du}"

        for r in rows:
            u = r["units"]
            name = r["channel"]
            lim = pair(r["safety"], u, name) if r["safety"] else "(none)"
            typer.echo(f"  {name:<15}{r['physical']:<11}{r['volts_mean']:>8.4f} V{units.fmt(r['mean'], u, of=name):>16}"
                       f"{units.fmt(r['noise'], u, 3, of=name):>14}   {pair(r['span'], u, name):<25}{lim:<25}{r['verdict']}")
        typer.echo(f"safe output {b.safe_output:g} V written; device closed")
    if bad:
        if not json_out:
            typer.echo(f"error: rig check: {'; '.join(bad)}", err=True)
        raise typer.Exit(EXIT_FAILED)


cli_format.polish(rig_app)
