"""The process entry of ``hydroservo`` and ``python -m hydrocli``: the signal handlers first, then
the CLI.

Loading the CLI takes about 0.2 s (typer, click); a Ctrl-C or SIGTERM in that window would print
Python's traceback of whatever module was importing.  Here the handlers are installed before
the CLI is imported (``install_early`` imports the standard library only), so an interrupt
there is one line and exit 130, as everywhere else.
"""

import sys

from hydrocli.run.interrupt import install_early


def main() -> None:
    install_early()  # before the imports below: SIGTERM during start-up is one line and exit 130
    try:
        from hydrocli.cli import entry
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM while Python loads the CLI
        way = getattr(exc, "way_out", "sigint")
        print(f"interrupted ({'SIGTERM' if way == 'sigterm' else 'Ctrl-C'}) before the run started: nothing stored",
              file=sys.stderr)
        sys.exit(130)
    entry()
