"""The process entry of ``hydroservo`` and ``python -m hydrocli``: the signal handlers first, then
the CLI.

Loading the CLI takes about 0.2 s (typer, click); a Ctrl-C or SIGTERM in that window would print
Python's traceback of whatever module was importing.  Here the handlers are installed before
the CLI is imported (``install_early`` imports the standard library only), so an interrupt
there is one line and exit 130, as everywhere else.  A command line that runs a sweep's points
on the local pool starts the pool's fork server next (hydrocli.sweep.server), so that it sets
up on another core while the CLI loads.
"""

import sys

from hydrocli.run.interrupt import install_early
from hydrocli.sweep import server


def main() -> None:
    install_early()  # before the imports below: SIGTERM during start-up is one line and exit 130
    try:
        if server.wanted(sys.argv[1:]):  # a sweep's workers' fork server, set up while the CLI loads
            server.start(server.target(sys.argv[1:]))
        from hydrocli.cli import entry
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM while Python loads the CLI
        way = getattr(exc, "way_out", "sigint")
        print(f"interrupted ({'SIGTERM' if way == 'sigterm' else 'Ctrl-C'}) before the run started: nothing stored",
              file=sys.stderr)
        sys.exit(130)
    entry()
