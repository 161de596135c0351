"""``python -m hydrocli`` is the same CLI as ``hydroservo`` (hydrocli.launch)."""

from hydrocli.launch import main

main()
