"""Batch sweeps: many runs of one experiment over a grid of overrides, resumable.

    grammar.py    the override grammar (a=1,2,3, range(), choice()) and shorthand keys
    spec.py       a sweep's definition (command line or sweeps/*.yaml) and its points
    keys.py       point keys: hash of the canonical resolved config + model version
    manifest.py   runs/sweeps/NAME/: definition, journal (one writer), lock; verdict classes
    executors.py  the local worker pool and the Dask executor; failure isolation
    server.py     the local pool's fork server (Linux): its workers set up once, for all
    preload.py    what the fork server imports before it forks a worker
    run.py        run_sweep: validate, refuse or extend, adopt, run what is missing
    table.py      the results table (CSV + typed JSON lines)
    maps.py       stability maps and curves
    cli.py        the `hydroservo sweep` commands
"""
