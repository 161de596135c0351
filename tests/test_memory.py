"""hydrocli.core.memory: a process that runs loop after loop reuses its freed blocks' pages."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from conftest import ROOT

CHILD = """
import json, resource, sys
import numpy as np
from hydrocli.core.memory import keep_freed_memory
set_it = sys.argv[1] == "set"
ok = keep_freed_memory() if set_it else None
faults = []
for i in range(6):  # a point's blocks, of one size, allocated, written and freed
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a = np.empty((10000, 36)); a[:] = 1.0  # (the sink's block)
    b = np.empty((10000, 20)); b[:] = 2.0  # (the parts' logs)
    c = np.empty((10000, 20)); c[:] = 3.0
    del a, b, c
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(json.dumps({"set": ok, "faults": faults[2:]}))
"""


def _faults(mode: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, mode], cwd=ROOT, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux") or not os.confstr("CS_GNU_LIBC_VERSION"),
                    reason="glibc's malloc only")
def test_a_workers_blocks_reuse_the_last_points_pages():
    """6.1 MB of blocks a point, more than twice the largest: glibc gives the freed memory
    back (its trim threshold follows the largest freed block) and faults it in again every
    time (about 1,500 page faults) unless its thresholds are set; set, the same blocks fault
    nothing after the first."""
    plain, kept = _faults("plain"), _faults("set")
    assert min(plain["faults"]) > 1000
    assert kept["set"] is True and max(kept["faults"]) < 50
