"""``python -m hydrocli`` is the same CLI as ``hydroservo``."""

from hydrocli.cli import main

main()
