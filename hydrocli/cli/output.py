"""What the CLI prints: strict JSON (no NaN: null), errors as one line (and a JSON object
under ``--json``), and a clean exit when stdout cannot be written (``> /dev/full``)."""

from __future__ import annotations

import errno
import json
import math
import os
import sys

from hydrocli.core import units


def clean(obj):
    """obj with numpy scalars made Python and every non-finite float made None.

    numpy is not imported here (``hydroservo list`` and ``--help`` never load it): a process
    that has not imported numpy cannot hold a numpy value."""
    return _clean(obj, sys.modules.get("numpy"))


def _clean(obj, np):
    if isinstance(obj, dict):
        return {str(k): _clean(v, np) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v, np) for v in obj]
    if np is not None:
        if isinstance(obj, np.ndarray):
            return _clean(obj.tolist(), np)
        if isinstance(obj, np.generic):
            obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, bytes):
        return obj.decode("utf-8", "replace")
    return obj


def dumps(obj) -> str:
    """One JSON document, standard JSON only (NaN and infinities become null)."""
    return json.dumps(clean(obj), allow_nan=False, ensure_ascii=False)


def error_json(message: str, code: int) -> str:
    """The JSON error object printed on stdout under --json (the same line goes to stderr)."""
    return dumps({"error": {"message": message, "exit_code": code}})


def stdout_failed(exc: OSError) -> int:
    """Report that stdout could not be written, once, on stderr; returns the exit code (1).  A
    reader that closed the pipe (``| head -1``: EPIPE) took what it wanted: no message, exit 0.

    stdout is pointed at /dev/null afterwards so the interpreter's final flush is silent."""
    closed = getattr(exc, "errno", None) == errno.EPIPE
    if not closed:
        try:
            sys.stderr.write(f"error: cannot write the output: {exc.strerror or exc}\n")
            sys.stderr.flush()
        except OSError:
            pass
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass
    return 0 if closed else 1




def fail(msg: str, code: int = 2, json_out: bool = False):
    """Print ``error: msg`` (one line) on stderr, and the JSON error object on stdout under
    --json; returns the typer.Exit to raise.  Values the message quotes in SI (``1.2e+07 Pa``)
    are shown in the display units of hydrocli.core.units (``120 bar``)."""
    import typer

    msg = units.in_text(" ".join(str(msg).split()))
    typer.echo(f"error: {msg}", err=True)
    if json_out:
        typer.echo(error_json(msg, code))
    return typer.Exit(code)


__all__ = ["clean", "dumps", "error_json", "stdout_failed", "fail"]
