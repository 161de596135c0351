"""Run a sweep: resume what is missing, never a point twice, one writer for the results.

``run_sweep(spec, root, executor)``:

1. builds and validates every point (SweepSpec.build: the base config read once, each
   point's overrides applied to a copy) before any point runs (a new sweep's local workers
   start meanwhile and load the kernels; a resume's, once it knows what is left); when the sweep is stored with
   the same inputs (``SweepSpec.inputs_key``: the base config's mapping, the overrides, the
   axes and points, the model version), its stored points and keys are taken as they are,
   and only the points left to run are validated (each one's key checked against the
   stored one; any difference and every point is built again);
2. locks ``<runs>/sweeps/<name>/`` and compares the definition with the stored one: a
   changed definition is refused (one line) unless ``extend``, which keeps every point
   of both (the stored ones first); a subset of the stored points is this command's
   points (its result table has only those; the stored definition and the table files
   keep every point); results of another model version are never mixed in;
3. adopts run files of this sweep whose journal row was lost (a kill between the commit
   of the run file and the row; found through the sweep's own index of files, so the cost
   does not grow with what else the runs folder holds), then runs the points with no
   result: never run, or interrupted, and with ``retry_failed`` also those that raised,
   timed out or killed their worker;
4. appends each result to the journal as it arrives (written through, one open handle;
   fsynced at most every ``table_every`` seconds, when it also puts the kept run files
   since into the runs index, one write of it for all of them), writes its preview
   (``keep="preview"``), makes the result's table lines (``table.Lines``), and rewrites the
   tables at most every ``table_every`` seconds or 200 times as long as the last rewrite took
   (the first tables, of the points alone, as long as they will take once the results bring
   their metrics' columns), and at the end (also after Ctrl-C), from the lines made.

``keep`` is what each point keeps on disk (hydrocli.sweep.policy): the argument, else the
sweep file's ``keep:``, else ``none``.
"""

from __future__ import annotations

import time
from datetime import datetime, timezone
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from hydrocli import storage
from hydrocli.run import finish, runner
from hydrocli.storage import utc_now_iso
from hydrocli.sweep import policy
from hydrocli.sweep import table as _table
from hydrocli.sweep import making
from hydrocli.sweep.executors import failure, file_row
from hydrocli.sweep.tasks import Task, TaskQueue
from hydrocli.sweep import keys as _keys
from hydrocli.sweep.keys import definition_key
from hydrocli.sweep.manifest import DONE, INTERRUPTED, NO_RESULT, SweepDir, SweepError
from hydrocli.sweep.spec import SweepSpec
from hydrocli.config import load_config
from hydrocli.core import presets as _presets
from hydrocli.sweep.manifest import list_sweeps

EXIT_OK, EXIT_PARTLY_FAILED, EXIT_INTERRUPTED = 0, 3, 130


@dataclass
class SweepResult:
    name: str
    path: Path
    table: _table.Table
    ran: int = 0                 # points run by this invocation
    skipped: int = 0             # points that already had a result
    adopted: int = 0             # run files whose journal row was lost, taken back
    stored: int = 0              # points of the stored definition (more than the table's for a subset)
    wall_s: float = 0.0
    startup_s: float = 0.0
    interrupted: bool = False
    counts: dict = field(default_factory=dict)
    to_make: int = 0             # combinations of a definition not made in full yet (hydrocli.sweep.making)
    #: run files of interrupted attempts at points this command ran to the end (left in the runs folder)
    left_runs: list = field(default_factory=list)
    #: how many different signal checksums the points with one have (1 for many points: what the
    #: sweep varies changes no signal; 0: no point has one)
    distinct_signals: int = 0

    @property
    def failed(self) -> int:
        """Points without a result (error, timeout, worker_died) or whose run failed."""
        return sum(1 for r in self.table.rows if r["verdict"] in NO_RESULT or r["run_status"] == "failed")

    @property
    def invalid(self) -> int:
        """Points whose config did not validate (made while the others ran: hydrocli.sweep.making)."""
        return sum(1 for r in self.table.rows if str(r.get("reason", "")).startswith(making.INVALID))

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return EXIT_INTERRUPTED
        return EXIT_PARTLY_FAILED if self.failed else EXIT_OK


def _config_file(config) -> Path:
    """The file a sweep's config names (a path, or a preset's name: hydrocli.core.presets), absolute."""
    try:
        return _presets.resolve(config).absolute()
    except _presets.PresetError:
        return Path(config).absolute()


def stored_config(doc: dict) -> Path:
    """The base config file of a stored sweep (sweep.json's ``config``).  A sweep of a preset's
    name stored that name made absolute under the working directory of the time, no file:
    then the preset of that name."""
    path = Path(doc["config"])
    if not path.exists() and str(doc.get("source", "")) == path.name:
        return _config_file(path.name)
    return path


def _head(spec: SweepSpec, keep: str) -> dict:
    """A definition with no point made yet (hydrocli.sweep.making fills it)."""
    return {
        "name": spec.name, "source": spec.source, "config": str(_config_file(spec.config)), "fixed": list(spec.fixed),
        "axes": [{"keys": list(a.keys), "values": [list(v) for v in a.values]} for a in spec.axes],
        "swept": spec.swept_keys, "units": {},
        "metrics": list(spec.metrics) if spec.metrics else None, "plot": spec.plot,
        "model_version": _keys.model_version(), "base": spec.base_key(), "definition": None, "keep": keep,
        "files_index": True,
        "points": [], "made": 0, "size": spec.size,
    }


def _made(spec: SweepSpec, keep: str, n: int) -> tuple[dict, making.Maker]:
    """(a new definition with its first ``n`` points made, the maker of the rest; ConfigError if
    one of the first ``making.UPFRONT`` does not validate), with the units of the swept settings."""
    doc = _head(spec, keep)
    maker = making.Maker(spec, doc)
    maker.make(n)
    first = maker.points[doc["points"][0]["key"]]
    doc["units"] = {k: _table.param_unit(k, first.cfg) for k in spec.swept_keys}
    return doc, maker


def definition_doc(spec: SweepSpec, keep: str = policy.DEFAULT) -> dict:
    """The definition of ``spec`` with every point made (each validated: ConfigError)."""
    return _made(spec, keep, spec.size)[0]


def _merge(old: dict, new: dict) -> dict:
    keys = {p["key"] for p in old["points"]}
    merged = dict(new)
    merged["points"] = old["points"] + [p for p in new["points"] if p["key"] not in keys]
    merged["swept"] = old.get("swept", []) + [k for k in new["swept"] if k not in old.get("swept", [])]
    merged["units"] = {**old.get("units", {}), **new["units"]}
    merged["axes"] = new["axes"] if len(new["axes"]) >= len(old.get("axes", [])) else old["axes"]
    merged["definition"] = definition_key(p["key"] for p in merged["points"])
    return merged


def _changed(old: dict, new: dict) -> str:
    a, b = {p["key"] for p in old["points"]}, {p["key"] for p in new["points"]}
    why = [f"{len(b - a)} new point{'s' * (len(b - a) != 1)}"] if b - a else []
    if a - b:
        why.append(f"{len(a - b)} stored point{'s' * (len(a - b) != 1)} not in it")
    if old.get("model_version") != new["model_version"]:
        why.append(f"the model changed ({old.get('model_version')} -> {new['model_version']})")
    return ", ".join(why) or "the point order changed"


def _against_stored(spec: SweepSpec, sd: SweepDir, old: dict, doc: dict, extend: bool) -> tuple[dict, dict]:
    """(the definition to store, this command's) for this command's definition ``doc`` on the
    stored sweep ``old`` (other inputs than stored): SweepError for what it may not do to it (a
    changed definition without --extend, another model version, an edited base config, a
    definition not made in full yet); ``--dry-run`` asks the same (``conflict``)."""
    stored = doc  # the definition kept on disk (the table files show its points)
    if not making.complete(old):
        # a stored sweep whose points were not all made, with other inputs (a changed metrics:,
        # plot: or config path, a ``file:`` setting): this command's own sweep again if it has
        # as many combinations and the model version, its made points beginning this one's;
        # else its points must be among those made (a subset)
        keys = [p["key"] for p in old["points"]]
        same = old.get("size") == spec.size and [p["key"] for p in doc["points"][:len(keys)]] == keys and \
            old.get("model_version") == doc["model_version"]
        if extend and not same:
            raise SweepError(f"sweep {spec.name}: --extend adds to a sweep whose points are all made; its "
                             f"definition is not made in full yet ({len(keys)} of its points): finish it "
                             f"with the command that started it first, or use --name NEW for a separate sweep")
        if not same:
            if not {p["key"] for p in doc["points"]} <= set(keys):
                raise SweepError(f"sweep {spec.name}: its definition was not made in full yet ({len(keys)} of "
                                 f"its points), and this command's points are not among them (its config, "
                                 f"overrides or axes, or the model, differ from those it was started with); "
                                 f"finish it with the command that started it, or use --name NEW for a "
                                 f"separate sweep")
            stored = old
    elif old.get("definition") != doc["definition"]:
        if old.get("model_version") != doc["model_version"]:
            raise SweepError(f"sweep {spec.name}: its results are from another model version "
                             f"({old.get('model_version')}, now {doc['model_version']}); start a new sweep "
                             f"with --name NEW (or remove {sd.path} to redo this one)")
        if {p["key"] for p in doc["points"]} <= {p["key"] for p in old["points"]} and not extend:
            stored = old  # a subset of the stored points (e.g. its own command again after --extend)
        elif old.get("base") and old.get("base") != doc.get("base") and \
                not {p["key"] for p in doc["points"]} & {p["key"] for p in old["points"]}:
            # (an edited base config: its points are other experiments with the same settings, which
            # --extend would put beside the stored ones in one table)
            raise SweepError(f"sweep {spec.name}: its base config {Path(doc['config']).name} changed since "
                             f"the sweep was started, so none of its points is a "
                             f"stored one; use --name NEW for a sweep of the edited config (or remove "
                             f"{sd.path} to redo this one)")
        elif not extend:
            raise SweepError(f"sweep {spec.name}: the definition changed since it was started "
                             f"({_changed(old, doc)}); rerun with --extend to add the new points, or "
                             f"--name NEW for a separate sweep")
        else:
            stored = doc = _merge(old, doc)
    return stored, doc


def conflict(spec: SweepSpec, root: Path, extend: bool = False) -> str | None:
    """Why ``run_sweep`` would refuse ``spec`` on the sweep stored in ``root`` (None: it would
    run), read only: what ``--dry-run`` says beside its points.  ConfigError if a point does
    not validate."""
    sd = SweepDir(Path(root).resolve(), spec.name)
    old = sd.read_spec()
    inputs = spec.inputs_key()
    if old is None or (inputs is not None and old.get("inputs") == inputs):
        return None
    try:
        _against_stored(spec, sd, old, definition_doc(spec), extend)
    except SweepError as exc:
        return str(exc)
    return None


def run_sweep(spec: SweepSpec, root: Path, executor, *, extend: bool = False, retry_failed: bool = False,
              on_progress: Callable[[int, int, dict], None] | None = None, table_every: float = 1.0,
              keep: str | None = None) -> SweepResult:
    root = Path(root).resolve()
    keep = policy.check(keep or spec.keep or policy.DEFAULT)
    sd = SweepDir(root, spec.name)
    created = [d for d in (root, sd.path.parent, sd.path) if not d.exists()]  # (folders the lock makes)
    lock = sd.lock()
    defined = False  # (its definition written: from then on the folder is the sweep's)
    try:
        old = sd.read_spec()
        # a new sweep runs every point: its workers load the kernels while it prepares them (and so
        # do workers started before the sweep was read, which a resume with nothing to run discards)
        if old is None or getattr(executor, "started", False):
            _prestart(executor, spec, root)
        inputs = spec.inputs_key()
        reused = old is not None and inputs is not None and old.get("inputs") == inputs
        # the same definition as stored (its inputs and the model version): its points and keys as stored,
        # and only the points that run are validated (a resume costs what it has left to run)
        maker = None  # (the points not made yet: hydrocli.sweep.making)
        if reused:
            doc = {**old, "keep": keep}
            if not making.complete(doc):  # (stored before all its points were made: go on from there)
                maker = making.Maker(spec, doc)
        elif old is None:  # a new sweep: its first points made now, the rest as they are taken
            doc, maker = _made(spec, keep, making.UPFRONT)
        else:  # a stored sweep with other inputs: every point made, to compare the two
            doc, maker = _made(spec, keep, spec.size)
        made_points = maker.points if maker is not None else {}
        if maker is not None and making.complete(doc):
            maker = None
        if inputs is not None and not reused:
            doc["inputs"] = inputs
        stored, doc = (doc, doc) if old is None or reused else _against_stored(spec, sd, old, doc, extend)
        stored["created"] = (old or {}).get("created", utc_now_iso())
        stored["updated"] = utc_now_iso()
        stored["keep"] = keep
        indexed = bool(old.get("files_index")) if old is not None else True  # (a sweep stored before files/)
        stored["files_index"] = doc["files_index"] = indexed
        connect = getattr(executor, "connect", None)
        if old is None and connect is not None:  # (a new sweep that cannot reach its cluster writes nothing)
            connect(spec.size)
        sd.write_spec(stored)
        defined = True
        written = [len(stored["points"]), making.complete(stored)]  # (what sweep.json has)
        if maker is not None:  # (each point made from now on in the points log before it goes out)
            maker.log = sd.log_point
        rows = sd.rows()
        want = {p["key"] for p in doc["points"]}
        adopted = [0]
        lost = {k for k in want if rows.get(k, {}).get("state") != DONE}
        if lost:
            for key, info in sd.stored_runs(lost, indexed=indexed).items():
                if info.attrs.get("status") != "interrupted":
                    row = file_row(info, doc.get("model_version", ""))
                    sd.append(row)
                    rows[key] = row
                    adopted[0] += 1
        # run files of points whose entry a kill lost (hydrocli.sweep.making): adopted as they are made again
        recorded = sd.recorded_files() if maker is not None and old is not None else {}
        orphans = set(recorded) - want

        # the tables' rows and lines, each made once (when its result comes), for their rewrites
        lines = _table.Lines()

        def needs_run(key: str) -> bool:
            r = rows.get(key)
            if r is None or r.get("state") == INTERRUPTED:
                return True
            return r.get("class") in NO_RESULT and retry_failed

        def task(p: dict, pt) -> Task:
            if pt is None:
                pt = made_points.get(p["key"]) or spec.remake(p)
            if pt is None:  # a stored point this command does not define (an extended sweep), or whose key differs
                cfg, text = load_config(stored_config(doc), p["overrides"]), ""
            else:
                cfg, text = pt.cfg, pt.text
            return Task(p["key"], cfg, {"sweep": spec.name, "sweep_point": p["key"],
                                        "overrides": _json(p["overrides"])}, text, keep)

        def adopt(key: str) -> bool:
            if key not in orphans:
                return False
            info = sd.stored_runs({key}, recorded=recorded).get(key)
            if info is None or info.attrs.get("status") == "interrupted":
                return False
            row = file_row(info, doc.get("model_version", ""))
            sd.append(row, sync=False)
            rows[key] = row
            lines.add(stored, key, row)
            adopted[0] += 1
            return True

        early: list[tuple[str, dict]] = []  # (rows of points found invalid before the results' handler exists)

        def invalid(key: str, why: str) -> None:  # (a point made while the others run: hydrocli.sweep.making)
            row = {**failure(key, "error", making.INVALID + why), "model_version": doc["model_version"]}
            if early is not None:
                early.append((key, row))
            else:
                on_result(key, row)

        points = [p for p in doc["points"] if needs_run(p["key"])]
        source = making.Tasks(points, maker, task, needs_run, invalid, adopt)
        todo = TaskQueue(more=source)
        todo.make(making.UPFRONT)  # (the first tasks validated before any runs: ConfigError)
        source.strict = False
        first = todo.peek()
        if first is not None:  # (a resume: its workers load the kernels while the tables are made)
            _prestart(executor, spec, root, first.cfg)
        skipped = len(want) - len(points)

        def total() -> int:
            """How many points this command runs, at most (those not made yet may hold duplicates)."""
            return source.made + source.invalid + source.left

        b0 = time.perf_counter()
        res = SweepResult(spec.name, sd.path, _table.build(sd, doc, rows, lines if stored is doc else None),
                          skipped=skipped, adopted=adopted[0], stored=len(stored["points"]))
        done_now = [0]
        finished = [0]  # (results that are not an interruption)
        t0 = time.perf_counter()

        # runs-index entries of the kept run files, put into the runs folder's index (one read and
        # one rewrite of it, which grows with the runs folder): a sweep that keeps thousands of
        # run files (``keep: all``, or most points not stable) would otherwise spend its parent's
        # time rewriting a large index every second
        entries: list[dict] = []
        indexed = _Pace(table_every)
        # the tables, before their first write 200 times an estimate of its cost (writing the four
        # files costs about five builds)
        tables = _Pace(table_every, first=1000.0 * (t0 - b0))
        pending = [0]  # (the columns of the tables last written, if they were written before any result)
        synced = [0.0]

        def refresh(force: bool = False, built: bool = False) -> None:
            now = time.perf_counter()
            if force or now - synced[0] >= table_every:
                sd.sync()  # (the rows appended since the last sync, durable)
                synced[0] = now
            if entries and indexed.due(now, force):
                storage.record_many(root, entries)
                entries.clear()
                indexed.took(now)
            if tables.due(now, force):
                c0 = time.perf_counter()
                if written != [len(stored["points"]), making.complete(stored)]:  # (points made since)
                    stored["updated"] = utc_now_iso()
                    sd.write_spec(stored)
                    written[:] = [len(stored["points"]), making.complete(stored)]
                    built = False
                if not built:
                    res.table = _table.build(sd, doc, rows, lines if stored is doc else None)
                _table.write(sd, res.table if stored is doc else _table.build(sd, stored, rows, lines), lines)
                tables.took(c0)
                pending[0] = not done_now[0] and len(res.table.columns)

        def on_result(key: str, row: dict) -> None:
            row = {**row, "finished": _now_ms()}
            entry, data = row.pop("_index", None), row.pop("_preview", None)
            if entry:
                entries.append(entry)
            if data is not None:  # (the table's path names the file a point kept: here its preview)
                row["preview"] = sd.write_preview(key, data)
                if not row.get("path"):
                    row["path"] = str(sd.path / row["preview"])
            sd.append(row, sync=False)
            before = rows.get(key) or {}
            if before.get("state") == INTERRUPTED and before.get("run_id") and row.get("state") != INTERRUPTED \
                    and before["run_id"] != row.get("run_id"):
                res.left_runs.append(before["run_id"])  # (an earlier attempt's partial run: kept, and said)
            rows[key] = row
            lines.add(stored, key, row)  # (its table lines made now, not when the tables are written)
            done_now[0] += 1
            if row.get("state") != INTERRUPTED:
                finished[0] += 1
            if pending[0]:  # (the tables were written before any result: the next rewrite has the metrics' columns too)
                tables.grows((pending[0] + len(row.get("metrics") or {})) / pending[0])
                pending[0] = 0
            refresh()
            if on_progress:
                on_progress(done_now[0], total(), row)

        # the tables as they stand before the first result, written once the first points have
        # gone out (a resume whose stored tables already say so, nothing adopted, leaves them)
        first_tables = adopted[0] or not (sd.path / "table.csv").exists() or stored is not doc
        tables.last = time.perf_counter()

        def on_running() -> None:
            if first_tables and not done_now[0]:
                refresh(force=True, built=True)
            elif first is not None:  # (the writer's modules loaded while the workers run, not after the last point)
                _table.prepare()
                if stored is doc:  # (a resume's stored rows formatted now, while the workers come, not after its last point)
                    _table.format_rows(res.table, lines)

        if on_progress:
            on_progress(0, total(), {})
        try:
            for key, row in early:
                on_result(key, row)
            early = None
            executor.run(todo, root, on_result, on_running=on_running)
            if on_progress:  # (the total exact now: the last points made may have been duplicates)
                on_progress(done_now[0], total(), {})
        except KeyboardInterrupt:
            res.interrupted = True
        finally:
            refresh(force=True)
            sd.close()
        # (points with a result: not those interrupted, some of which never started, nor the invalid ones)
        res.ran = finished[0] - source.invalid
        res.skipped = skipped + source.skipped
        res.adopted, res.stored = adopted[0], len(stored["points"])
        res.to_make = int(stored["size"]) - int(stored["made"]) if not making.complete(stored) else 0
        res.wall_s = time.perf_counter() - t0
        res.startup_s = getattr(executor, "startup_s", 0.0)
        res.counts = res.table.counts()
        res.distinct_signals = len({r["signals_hash"] for r in (rows.get(p["key"]) for p in doc["points"])
                           if r is not None and r.get("signals_hash")})
        return res
    finally:
        close = getattr(executor, "close", None)
        if close is not None:  # (workers started early whose points never came: a refusal, an error)
            close()
        lock.close()
        if sd.path in created and not defined:  # (refused before it was written: a point that does not validate)
            sd.discard_if_empty()
            for d in (sd.path.parent, root):  # (and the runs folder and its sweeps/, if it made them)
                if d in created:
                    try:
                        d.rmdir()
                    except OSError:  # (not empty: something else is stored there now)
                        pass


class _Pace:
    """When a rewrite whose cost grows with what it holds (the tables, the runs index) is due:
    at most every ``least`` s, and no more often than 200 times its last cost, so that it stays
    a small share (0.5 %) of the parent's time, which on a machine with a worker per core is
    the workers'; ``first``: the spacing before the first rewrite (default ``least``)."""

    def __init__(self, least: float, first: float | None = None):
        self.least = least
        self.every = max(least, least if first is None else first)
        self.last = time.perf_counter()
        self.cost = 0.0

    def due(self, now: float, force: bool = False) -> bool:
        return force or now - self.last >= self.every

    def took(self, start: float) -> None:
        """The rewrite that began at ``start`` (``time.perf_counter``) has just ended."""
        self.last = time.perf_counter()
        self.cost = self.last - start
        self.every = max(self.least, 200 * self.cost)

    def grows(self, factor: float) -> None:
        """The next rewrite will cost about ``factor`` times the last one (a sweep's first tables,
        of its points alone, before the results bring their metrics' columns): space it so."""
        self.every = max(self.every, 200 * self.cost * factor)


def _prestart(executor, spec: SweepSpec, root: Path, warm=None) -> None:
    """Start the executor's workers now (if it can and they are not started yet), warmed up on
    ``warm`` (default: the base config with the fixed overrides), so their start-up overlaps
    the preparation of the points; workers started earlier (``hydroservo sweep`` starts them
    before it reads the sweep) are given ``warm`` if they have no config yet."""
    start = getattr(executor, "start", None)
    if start is None:
        return
    if warm is None:
        try:
            warm = spec.fixed_config()
        except Exception:  # (the points will say what is wrong; the workers warm up on their first point)
            warm = None
    if getattr(executor, "started", False):
        if warm is not None:
            executor.warm_up(warm)
        return
    start(root, warm)


def _now_ms() -> str:
    """The time now, ISO 8601 UTC to the millisecond (a row's ``finished``)."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _json(v) -> str:
    import json

    return json.dumps(v)


def rebuild(root: Path, name: str) -> _table.Table:
    """Rebuild the journal's results and the tables from the run files (sweep show --rebuild).

    A point's journal row stays when its run file is the one the row names, or when it kept
    no run file (keep none or preview: the row is its only record); a run file of the sweep
    whose row is lost or differs is read back into the row."""
    root = Path(root).resolve()
    sd = SweepDir(root, name)
    doc = sd.read_spec()
    if doc is None:
        raise SweepError(f"sweep {name!r}: no such sweep in {root}/sweeps/")
    lock = sd.lock()
    try:
        rows = sd.rows()
        for key, info in sd.stored_runs(indexed=bool(doc.get("files_index"))).items():
            row = file_row(info, doc.get("model_version", ""))
            have = rows.get(key)
            if have is None or have.get("state") != DONE or (row["state"] == DONE and have.get("run_id") != row["run_id"]):
                rows[key] = row
        sd.close()
        sd.journal.unlink(missing_ok=True)
        known = {p["key"] for p in doc["points"]}
        for p in doc["points"]:
            if p["key"] in rows:
                sd.append(rows[p["key"]], sync=False)
        if not making.complete(doc):  # (rows of points whose entry a kill lost: kept, as the journal had them)
            for key, row in rows.items():
                if key not in known:
                    sd.append(row, sync=False)
        sd.sync()
        t = _table.build(sd, doc, rows)
        _table.write(sd, t)
        return t
    finally:
        lock.close()


def find(root: Path, target: str) -> SweepDir:
    """A sweep by name, or by the sweep file that defines it."""
    root = Path(root).resolve()
    name = target
    p = Path(target)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        import yaml

        try:
            head = yaml.safe_load(p.read_text())
        except yaml.YAMLError:
            head = None
        name = (head or {}).get("name") or p.stem if isinstance(head, dict) else p.stem
    sd = SweepDir(root, name)
    if not sd.exists():

        have = list_sweeps(root)
        raise SweepError(f"sweep {name!r}: no such sweep in {root}/sweeps/ "
                         f"({'have: ' + ', '.join(have) if have else 'none yet; start one with hydroservo sweep'})")
    return sd


@dataclass
class Regenerated:
    """A point of a sweep run again as an ordinary run (``regenerate``)."""

    key: str
    run_id: str
    path: Path
    recorded: str                # the checksum the sweep recorded ('' if none)
    now: str                     # the regenerated run's, by the same algorithm
    recorded_version: str        # the model version the point ran with
    model_version: str           # the model version now
    config_changed: bool = False  # the point's overrides now give another key (the base config file changed)
    had_run: str = ""            # the run the point kept already, if it did ('' if none)

    @property
    def code_changed(self) -> bool:
        return self.recorded_version != self.model_version

    @property
    def equal(self) -> bool:
        return bool(self.recorded) and self.recorded == self.now


def point_of(doc: dict, prefix: str | list[str]) -> dict:
    """The stored point whose key begins with ``prefix`` (the table's ``point`` column), or, given
    ``KEY=VALUE`` settings (a list, or one text), the one point whose swept settings have those
    values (``k3=500 k4=1000``: a setting by its last part, as on the sweep's command line)."""
    texts = [prefix] if isinstance(prefix, str) else list(prefix)
    if texts and all("=" in t for t in texts):
        return _point_by_settings(doc, texts)
    if len(texts) != 1:
        raise SweepError(f"point {' '.join(texts)!r}: give one point's key, or its settings as KEY=VALUE")
    prefix = texts[0]
    hits = [p for p in doc["points"] if p["key"].startswith(prefix.strip().lower())] if prefix.strip() else []
    if len(hits) != 1:
        some = ", ".join(p["key"][:12] for p in doc["points"][:5])
        raise SweepError(f"point {prefix!r}: " + ("no such point" if not hits else f"{len(hits)} points begin so; "
                                                  "give more digits") + f" (the table's point column: {some}, ...)")
    return hits[0]


def _point_by_settings(doc: dict, texts: list[str]) -> dict:
    swept = doc.get("swept", [])
    want = {}
    for t in texts:
        k, _, v = t.partition("=")
        hits = _table.named(k.strip(), swept)
        if len(hits) != 1:
            raise SweepError(f"point {t!r}: {k.strip()!r} " + ("names " + ", ".join(hits) + " (give the full name)"
                                                              if hits else "is not a swept setting")
                             + f" (the sweep's settings: {', '.join(swept)})")
        want[hits[0]] = v.strip()
    points = [p for p in doc["points"] if not p.get("invalid")]
    found = points
    for k, v in want.items():  # (each setting's value among all points: exactly, else as printed)
        having = {id(p) for p in _table.with_value(points, lambda p: _table.swept_value(p, k), v)}
        found = [p for p in found if id(p) in having]
    if len(found) != 1:
        said = " ".join(texts)
        raise SweepError(f"point {said!r}: " + (f"{len(found)} points have these settings; give more of them "
                                                f"(the sweep's settings: {', '.join(swept)})" if found else
                                                "no point has these settings (hydroservo sweep show NAME lists them)"))
    return found[0]


def regenerate(root: Path, name: str, point: str | list[str]) -> Regenerated:
    """Run a point of a stored sweep again as an ordinary run in ``root`` (recorded in the runs
    index and the sweep's index of files, and, unless the sweep is running, in its journal),
    and compare its signals' checksum with the one recorded when the sweep ran it."""
    root = Path(root).resolve()
    sd = find(root, name)
    doc = sd.read_spec()
    p = point_of(doc, point)
    key = p["key"]
    row = sd.rows().get(key) or {}
    recorded = str(row.get("signals_hash", "") or "")
    cfg = load_config(stored_config(doc), p["overrides"])
    out = runner.execute(cfg, root, extra_attrs={"sweep": sd.name, "sweep_point": key,
                                                 "overrides": _json(p["overrides"])},
                         on_store=lambda run_id: sd.record_file(key, run_id))
    finish.index(out)
    signals = storage.load_signals(out.path)[0]
    try:
        now = policy.signals_hash(signals, policy.algorithm_of(recorded) if recorded else None)
    except ValueError as exc:  # recorded with xxh3_128, and xxhash is not installed here
        raise SweepError(f"point {key[:12]}: {exc} (the regenerated run is stored: {out.run_id})") from None
    res = Regenerated(key, out.run_id, out.path, recorded, now,
                      str(row.get("model_version") or doc.get("model_version", "")), _keys.model_version(),
                      config_changed=_keys.config_key(cfg) != key and
                      doc.get("model_version") == _keys.model_version(),
                      had_run=str(row.get("run_id") or "") if row.get("kept") == "run" else "")
    if row.get("state") == DONE and res.equal:  # the journal names the run file now (not while it runs)
        try:
            lock = sd.lock()
        except SweepError:
            return res
        try:
            sd.append({**row, "kept": "run", "run_id": out.run_id, "path": str(out.path)})
            _table.write(sd, _table.build(sd, doc, sd.rows()))
        finally:
            lock.close()
    return res
