"""A sweep's points made as they are needed, not all before the first one runs.

A point is made from a combination of the sweep's axes (hydrocli.sweep.spec): its overrides
applied to the base config, validated, and keyed (about 0.3 ms).  A sweep's first
``UPFRONT`` points are made before any point runs, and one that does not validate refuses
the sweep in one line, nothing run; the command's local workers come from the fork server
meanwhile.  The others are made as the executor takes them (hydrocli.sweep.tasks), so a
sweep of 10,000 or 100,000 points starts within a second or two and its parent's making
is spread over the run; a point made then that does not validate is a failed point (class
``error``, ``invalid config: <why>``), never run, and the others run.  ``hydroservo sweep
--dry-run`` validates every point first.

The definition (sweep.json) lists the points made so far.  One not made in full says so:
``made`` (how many of the spec's combinations are made into its points) and ``size`` (how
many there are), and its ``definition`` hash is None; each point made is appended to the
sweep's points log (``points.jsonl``, written through before the point goes out, which
``SweepDir.read_spec`` adds to sweep.json's), and sweep.json is rewritten as often as the
tables are (``refresh`` in hydrocli.sweep.run), which empties the log.  Once all are made, ``made`` goes and ``definition`` is set: the
definition is then the one a sweep made in full before it ran would have stored.  The next
command of a sweep not made in full goes on from its ``made`` combination; a point whose run
file was committed after the last rewrite of sweep.json (a kill) is adopted when it is made
again, never run twice.
"""

from __future__ import annotations

import hashlib
import json
from collections import deque
from typing import Callable

from hydrocli.config import ConfigError
from hydrocli.sweep.keys import definition_key
from hydrocli.sweep.spec import Point, SweepSpec
from hydrocli.sweep.tasks import Task

#: a sweep's points made before any runs (validated whole: an invalid one refuses the sweep)
UPFRONT = 1000

#: how the reason of a point made later that does not validate begins (a failed point, class error)
INVALID = "invalid config: "


def complete(doc: dict) -> bool:
    """The definition ``doc`` has all its points (a sweep stored before points were made as
    needed has no ``made``: it has them all)."""
    return "made" not in doc


def invalid_key(overrides) -> str:
    """The key of a point whose config does not validate (it has no resolved config to hash):
    a hash of its overrides, never a valid point's key."""
    return hashlib.sha256(("invalid\n" + json.dumps(list(overrides))).encode()).hexdigest()


def ran_with(cfg, keys: list[str]) -> dict:
    """{key: the value of dotted setting ``key`` in ``cfg``'s resolved config} for each of ``keys``
    that holds a single value there."""
    resolved = cfg.resolved()
    out = {}
    for k in keys:
        node = resolved
        for part in k.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if node is None or isinstance(node, (str, int, float, bool)):
            out[k] = node
    return out


class Maker:
    """Makes ``spec``'s points into the definition ``doc`` (its ``points``), from combination
    ``doc["made"]`` on (0 for a new one), duplicates (a key made before) merged."""

    def __init__(self, spec: SweepSpec, doc: dict):
        self.spec, self.doc = spec, doc
        self.size = spec.size
        self.i = int(doc.get("made", self.size))
        self.seen = {p["key"] for p in doc["points"]}
        self.swept = spec.swept_keys
        #: the points this process made, by key (their configs, for their tasks)
        self.points: dict[str, Point] = {}
        #: called with each point made (its entry, and how many combinations are made with it):
        #: the sweep's points log (SweepDir.log_point), once sweep.json is written
        self.log: Callable[[dict, int], None] | None = None

    @property
    def left(self) -> int:
        """Combinations not made yet (duplicates among them give no point)."""
        return self.size - self.i

    def next(self) -> tuple[dict, Point | None, str] | None:
        """The next point made: (its entry in the definition, the point, '') or, if it does not
        validate, (entry, None, why); None once all are.  One of the first ``UPFRONT``
        combinations that does not validate raises ConfigError (the sweep is refused), whenever
        it is made: the first command, or the next one of a sweep stopped before it made them."""
        while self.i < self.size:
            i = self.i
            try:
                pt, why = self.spec.point(i), ""
                key, overrides = pt.key, pt.overrides
            except ConfigError as exc:
                if i < UPFRONT:
                    raise
                pt, why = None, str(exc)
                overrides = self.spec.overrides_of(i)
                key = invalid_key(overrides)
            self.i += 1
            if key in self.seen:
                self.doc["made"] = self.i
                continue
            self.seen.add(key)
            entry = {"key": key, "overrides": list(overrides), "params": self.spec.params_of(i)}
            # (an explicit point, a random axis: what it ran with, for the tables; and a true/false
            # that the config reads as text, an estimator's "true": the text it ran with)
            missing = [k for k in self.swept if k not in entry["params"] or isinstance(entry["params"][k], bool)]
            if pt is not None and missing:
                got = ran_with(pt.cfg, missing)
                got = {k: v for k, v in got.items() if k not in entry["params"] or v != entry["params"][k]
                       or type(v) is not type(entry["params"][k])}
                if got:
                    entry["ran_with"] = got
            if pt is None:  # (its values are not the settings' types: the tables' columns leave them out)
                entry["invalid"] = True
            self.doc["points"].append(entry)
            self.doc["made"] = self.i
            if self.log is not None:
                self.log(entry, self.i)
            if pt is not None:
                self.points[key] = pt
            return entry, pt, why
        self._finish()
        return None

    def make(self, n: int) -> None:
        """Make up to ``n`` more points (the definition made in full once the last is)."""
        for _ in range(n):
            if self.next() is None:
                return
        if self.i >= self.size:
            self._finish()

    def _finish(self) -> None:
        if "made" in self.doc:
            if not self.doc["points"]:
                raise ConfigError(f"{self.spec.source}: the sweep has no points")
            # (the hash first: a Ctrl-C between the two leaves a definition still not made in full)
            self.doc["definition"] = definition_key(p["key"] for p in self.doc["points"])
            self.doc.pop("size", None)
            del self.doc["made"]


class Tasks:
    """The tasks of a sweep's points that need a run, made as they are taken (an iterator with
    ``left``, for hydrocli.sweep.tasks.TaskQueue): first the stored points (validated again
    as they are taken), then the points ``maker`` makes.

    ``task(entry, point)``: the task of a point (``point`` None: the stored entry is validated
    again); ``needs_run(key)``; ``invalid(key, why)``: a point that does not validate, made
    when ``strict`` is off (or made by ``maker`` beyond its first ``UPFRONT``); ``adopt(key)``:
    True if a run file of the point was taken back instead (then it does not run).  ``strict``
    (before any point runs): a stored point that no longer validates raises ConfigError, unless
    it is stored as invalid."""

    def __init__(self, stored: list[dict], maker: Maker | None, task: Callable[[dict, Point | None], Task],
                 needs_run: Callable[[str], bool], invalid: Callable[[str, str], None],
                 adopt: Callable[[str], bool]):
        self._stored = deque(stored)
        self.maker = maker
        self._task, self._needs_run, self._invalid, self._adopt = task, needs_run, invalid, adopt
        self.strict = True
        self.skipped = 0  # points made here that had a result already
        self.made = 0     # tasks given
        self.invalid = 0  # points that did not validate (reported through ``invalid``)

    @property
    def left(self) -> int:
        return len(self._stored) + (self.maker.left if self.maker is not None else 0)

    def __iter__(self) -> "Tasks":
        return self

    def __next__(self) -> Task:
        while self._stored:
            p = self._stored.popleft()
            try:
                t = self._task(p, None)
            except ConfigError as exc:
                # (a point stored as invalid, rerun by --retry-failed, is invalid again: not a refusal)
                if self.strict and p["key"] != invalid_key(p.get("overrides", ())):
                    self._stored.appendleft(p)
                    raise
                self.invalid += 1
                self._invalid(p["key"], str(exc))
                continue
            self.made += 1
            return t
        while self.maker is not None:
            got = self.maker.next()
            if got is None:
                self.maker = None
                break
            entry, pt, why = got
            key = entry["key"]
            if not self._needs_run(key):
                self.skipped += 1
            elif pt is None:
                self.invalid += 1
                self._invalid(key, why)
            elif not self._adopt(key):
                self.made += 1
                return self._task(entry, pt)
        raise StopIteration
