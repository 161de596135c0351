"""``python -m hydrocli`` is the same CLI as ``hydroservo``."""

import sys

from hydrocli.run.interrupt import install_early

install_early()  # before the imports below: SIGTERM during start-up is one line and exit 130
try:
    from hydrocli.cli import entry
except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM while Python loads the CLI
    way = getattr(exc, "way_out", "sigint")
    print(f"interrupted ({'SIGTERM' if way == 'sigterm' else 'Ctrl-C'}) before the run started: nothing stored",
          file=sys.stderr)
    sys.exit(130)

entry()
