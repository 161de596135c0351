"""A sweep's points made as they are needed (hydrocli.sweep.making, hydrocli.sweep.tasks):
the first ones before any runs, the rest as the executor takes them; the definition then
the one made whole, a point that does not validate a failed point, and a sweep stopped
before it made all its points resumed from where it stopped, no point run twice."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import REDUCED_OPEN_LOOP
from hydrocli.cli import app
from hydrocli.config import ConfigError
from hydrocli.sweep import making
from hydrocli.sweep import spec as sspec
from hydrocli.sweep.executors import LocalPool, run_point
from hydrocli.sweep.manifest import SweepDir, SweepError
from hydrocli.sweep.run import definition_doc, run_sweep
from hydrocli.sweep.tasks import Task, TaskQueue

#: eight points, one of them twice (the last), on the reduced plant: short and stable
DURATIONS = ["duration=0.2,0.25,0.3,0.35,0.4,0.45,0.5,0.2", "metrics.settle_time=0"]
#: columns of a table that differ between two runs of the same points
VARY = ("run_id", "path")


def _spec(overrides=DURATIONS, name="m"):
    return sspec.from_cli(REDUCED_OPEN_LOOP, list(overrides), name=name)


def _rows(table):
    return [{k: v for k, v in r.items() if k not in VARY} for r in table.rows]


class _Serial:
    """An executor that runs the points one after another in this process, and raises
    KeyboardInterrupt (a Ctrl-C) after ``stop_after`` results; it records each task it took."""

    name = "serial"

    def __init__(self, stop_after: int | None = None):
        self.stop_after = stop_after
        self.took: list[str] = []
        self.startup_s = 0.0

    def run(self, tasks, root, on_result, on_start=None, on_running=None):
        if on_running is not None:
            on_running()
        for t in tasks:
            if self.stop_after is not None and len(self.took) == self.stop_after:
                raise KeyboardInterrupt
            self.took.append(t.key)
            on_result(t.key, run_point(t, str(root)))


class _Source:
    def __init__(self, tasks):
        self.tasks = list(tasks)
        self.left = len(self.tasks)

    def __next__(self):
        while self.tasks:
            self.left -= 1
            t = self.tasks.pop(0)
            if t is not None:  # (None: a combination that gives no task, e.g. a point already done)
                return t
        raise StopIteration


def test_a_task_queue_gives_its_ready_tasks_then_its_sources_and_takes_some_back_first():
    t = [Task(str(i), None, {}) for i in range(5)]
    q = TaskQueue([t[0]], _Source([t[1], None, t[2], None, None]))
    assert len(q) == 6 and q.ready == 1 and not q.exhausted  # (at most: the source may give fewer)
    q.make(2)
    assert q.ready == 2 and len(q) == 6  # (2 made, and the 4 combinations the source has left)
    assert [x.key for x in q.take(5)] == ["0", "1"]  # (take makes none)
    q.extendleft([t[4], t[3]])  # (given back: first again, in their order)
    assert [x.key for x in q.take(1)] == ["3"] and q.peek().key == "4" and q.popleft().key == "4"
    assert q.popleft().key == "2" and bool(q) is False and len(q) == 0 and q.exhausted


def test_points_beyond_the_first_are_made_as_they_are_taken_and_the_sweep_is_the_same(tmp_path, monkeypatch):
    whole = run_sweep(_spec(), tmp_path / "whole", _Serial())
    monkeypatch.setattr(making, "UPFRONT", 3)
    ex = _Serial()
    totals = []
    lazy = run_sweep(_spec(), tmp_path / "lazy", ex, on_progress=lambda done, total, row: totals.append((done, total)))
    assert lazy.exit_code == whole.exit_code == 0 and lazy.counts == whole.counts == {"stable": 7}
    assert _rows(lazy.table) == _rows(whole.table) and lazy.ran == 7 and len(ex.took) == 7
    # the stored definition is the one made whole before anything ran (the duplicate merged)
    doc = SweepDir(tmp_path / "lazy", "m").read_spec()
    want = definition_doc(_spec())
    assert "made" not in doc and "size" not in doc
    assert doc["definition"] == want["definition"] and doc["points"] == want["points"]
    assert doc["units"] == want["units"] == {"duration": "s"}
    # the progress: at most 8 at first (the duplicate not found yet), 7 once all are made
    assert totals[0] == (0, 8) and totals[-1] == (7, 7) and all(t >= 7 for _, t in totals)


def test_a_point_made_while_the_others_run_that_does_not_validate_is_a_failed_point(tmp_path, monkeypatch):
    bad = ["duration=0.2,0.3,0.4,-1,0.5", "metrics.settle_time=0"]
    with pytest.raises(ConfigError, match="duration"):  # among the first points: the sweep is refused
        run_sweep(_spec(bad, "early"), tmp_path, _Serial())
    assert not (tmp_path / "sweeps" / "early" / "journal.jsonl").exists()
    monkeypatch.setattr(making, "UPFRONT", 2)
    ex = _Serial()
    res = run_sweep(_spec(bad, "late"), tmp_path, ex)
    assert res.exit_code == 3 and res.counts == {"stable": 4, "error": 1} and len(ex.took) == 4 and res.ran == 4
    row = res.table.rows[3]
    assert row["duration"] == -1 and row["verdict"] == "error"
    assert row["reason"].startswith("invalid config: ") and "duration" in row["reason"] and "\n" not in row["reason"]
    # the same command again: nothing to run (the invalid point has its row), the same table
    again = run_sweep(_spec(bad, "late"), tmp_path, _Serial())
    assert again.ran == 0 and again.skipped == 5 and _rows(again.table) == _rows(res.table)
    # and with --retry-failed, now among the points taken before any runs: invalid again, not a refusal
    monkeypatch.setattr(making, "UPFRONT", 1000)
    retried = run_sweep(_spec(bad, "late"), tmp_path, _Serial(), retry_failed=True)
    assert retried.ran == 0 and retried.counts == {"stable": 4, "error": 1}  # (an invalid point never runs)
    assert retried.table.rows[3]["reason"] == row["reason"]


def test_a_sweep_stopped_before_it_made_its_points_goes_on_from_there(tmp_path, monkeypatch):
    monkeypatch.setattr(making, "UPFRONT", 2)
    first = _Serial(stop_after=4)
    res = run_sweep(_spec(), tmp_path, first)
    assert res.interrupted and res.ran == 4
    sd = SweepDir(tmp_path, "m")
    doc = sd.read_spec()
    assert doc["definition"] is None and doc["size"] == 8 and 4 <= doc["made"] < 8
    assert res.to_make == 8 - doc["made"]  # (the summary: "and up to N more to make when it runs again")
    assert [p["key"] for p in doc["points"]] == [p["key"] for p in definition_doc(_spec())["points"]][:doc["made"]]
    # its status says so
    out = CliRunner().invoke(app, ["sweep", "status", "m", "--runs-dir", str(tmp_path)])
    assert out.exit_code == 0 and f"4/{doc['made']} points done (and up to {8 - doc['made']} more" in out.output
    # while it is so, a command with a point it has not made is refused in one line, and one with
    # points among those it made is a subset of it (a table of just those)
    with pytest.raises(SweepError, match="not made in full yet"):
        run_sweep(_spec(["duration=0.2,0.9", "metrics.settle_time=0"]), tmp_path, _Serial())
    subset = run_sweep(_spec(["duration=0.2,0.25,0.3", "metrics.settle_time=0"]), tmp_path, _Serial())
    assert subset.ran == 0 and len(subset.table.rows) == 3 and sd.read_spec()["made"] == doc["made"]
    # its own command again: the rest, and no point twice (only the combinations not made are made)
    rest = _Serial()
    made = []
    point = sspec.SweepSpec.point
    monkeypatch.setattr(sspec.SweepSpec, "point", lambda self, i: made.append(i) or point(self, i))
    again = run_sweep(_spec(), tmp_path, rest)
    assert made == list(range(doc["made"], 8))
    monkeypatch.setattr(sspec.SweepSpec, "point", point)
    assert again.exit_code == 0 and again.counts == {"stable": 7} and again.ran == 3 and again.skipped == 4
    assert not set(rest.took) & set(first.took)
    whole = run_sweep(_spec(), tmp_path / "whole", _Serial())
    assert _rows(again.table) == _rows(whole.table)
    assert sd.read_spec()["definition"] == whole_definition(tmp_path / "whole")


def whole_definition(root: Path) -> str:
    return SweepDir(root, "m").read_spec()["definition"]


def test_a_run_file_committed_after_the_definition_was_last_written_is_adopted_not_run_again(tmp_path, monkeypatch):
    """A kill after a point's run file was committed, before its row and before sweep.json was
    rewritten with it: the next command makes the point again and adopts its file."""
    monkeypatch.setattr(making, "UPFRONT", 3)
    res = run_sweep(_spec(), tmp_path, _Serial(), keep="all")
    assert res.counts == {"stable": 7}
    sd = SweepDir(tmp_path, "m")
    doc = sd.read_spec()
    # as the kill left it: sweep.json with its first 3 points, the journal with their rows only
    keys = [p["key"] for p in doc["points"]]
    cut = {**doc, "points": doc["points"][:3], "made": 3, "size": 8, "definition": None}
    sd.write_spec(cut)
    rows = [json.loads(x) for x in sd.journal.read_text().splitlines()]
    sd.journal.write_text("".join(json.dumps(r) + "\n" for r in rows if r["key"] in keys[:3]))
    runs = sorted(p.name for p in tmp_path.iterdir() if p.name != "sweeps")
    ex = _Serial()
    again = run_sweep(_spec(), tmp_path, ex, keep="all")
    assert again.adopted == 4 and again.ran == 0 and ex.took == [] and again.counts == {"stable": 7}
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "sweeps") == runs  # (no run file more)
    assert sd.read_spec()["definition"] == doc["definition"]


def test_the_local_pool_and_dask_take_points_made_as_they_are_needed(tmp_path, monkeypatch):
    monkeypatch.setattr(making, "UPFRONT", 2)
    whole = run_sweep(_spec(), tmp_path / "whole", _Serial())
    local = run_sweep(_spec(), tmp_path / "local", LocalPool(2))
    assert local.exit_code == 0 and _rows(local.table) == _rows(whole.table)
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    from hydrocli.sweep import executors
    from hydrocli.sweep.executors import DaskExecutor

    monkeypatch.setattr(executors, "DASK_WINDOW", 1)  # (a window of two: refilled as each finishes)
    monkeypatch.setattr(executors, "DASK_PER_THREAD", 1)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as cluster:
        dask = run_sweep(_spec(), tmp_path / "dask", DaskExecutor(cluster.scheduler_address))
    assert dask.exit_code == 0 and _rows(dask.table) == _rows(whole.table)


def test_a_sweep_stopped_before_it_made_a_late_invalid_point_resumes_with_it_a_failed_point(tmp_path, monkeypatch):
    """The invalid point is beyond the first points of the sweep: run whole, it is a failed row
    (exit 3); stopped before it was made, the same command again must give the same, not refuse."""
    bad = ["duration=0.2,0.3,-1,0.5", "metrics.settle_time=0"]
    monkeypatch.setattr(making, "UPFRONT", 2)
    res = run_sweep(_spec(bad, "late"), tmp_path, _Serial(stop_after=1))
    assert res.interrupted and SweepDir(tmp_path, "late").read_spec()["made"] == 2
    again = run_sweep(_spec(bad, "late"), tmp_path, _Serial())
    assert again.exit_code == 3 and again.counts == {"stable": 3, "error": 1}


def test_retry_failed_with_a_late_invalid_point_is_not_refused(tmp_path, monkeypatch):
    bad = ["duration=0.2,0.3,0.4,-1,0.5", "metrics.settle_time=0"]
    monkeypatch.setattr(making, "UPFRONT", 2)
    res = run_sweep(_spec(bad, "late"), tmp_path, _Serial())
    assert res.exit_code == 3 and res.counts == {"stable": 4, "error": 1}
    again = run_sweep(_spec(bad, "late"), tmp_path, _Serial(), retry_failed=True)
    assert again.exit_code == 3 and again.counts == {"stable": 4, "error": 1}


def test_a_command_with_more_points_than_made_but_fewer_than_the_sweep_does_not_replace_its_definition(tmp_path, monkeypatch):
    """Stopped with 2 of its 8 combinations made, the sweep's definition is not the 4-point
    one of another command that begins with the same points: that command is refused (or
    runs as a subset), and the sweep's own command still finishes it."""
    monkeypatch.setattr(making, "UPFRONT", 2)
    assert run_sweep(_spec(), tmp_path, _Serial(stop_after=1)).interrupted
    four = ["duration=0.2,0.25,0.3,0.35", "metrics.settle_time=0"]
    with pytest.raises(SweepError, match="not made in full yet"):
        run_sweep(_spec(four), tmp_path, _Serial())
    again = run_sweep(_spec(), tmp_path, _Serial())
    assert again.exit_code == 0 and again.counts == {"stable": 7}


def test_a_sweep_whose_config_reads_a_file_and_has_a_late_invalid_point_runs_again(tmp_path, monkeypatch):
    """No inputs key (a file: key): every point is made again by the next command; the late
    invalid point, a failed row the first time, must not refuse the same command then."""
    plant = tmp_path / "plant.yaml"
    plant.write_text("plant:\n  params:\n    m: 31.2\n")
    cfg = tmp_path / "with_file.yaml"
    cfg.write_text(REDUCED_OPEN_LOOP.read_text().replace("  model: reduced\n",
                                                         f"  model: reduced\n  params: {{file: {plant}}}\n"))
    bad = ["duration=0.2,0.3,0.4,-1,0.5", "metrics.settle_time=0"]
    spec = lambda: sspec.from_cli(cfg, list(bad), name="f")  # noqa: E731
    assert spec().inputs_key() is None
    monkeypatch.setattr(making, "UPFRONT", 2)
    res = run_sweep(spec(), tmp_path, _Serial())
    assert res.exit_code == 3 and res.counts == {"stable": 4, "error": 1}
    again = run_sweep(spec(), tmp_path, _Serial())
    assert again.exit_code == 3 and again.ran == 0 and again.counts == {"stable": 4, "error": 1}


def test_the_status_of_a_running_sweep_counts_the_points_it_has_results_of(tmp_path, monkeypatch):
    """sweep.json is rewritten at the tables' pace (minutes, for a large sweep's first tables):
    the status of the running sweep must not say fewer points have a result than the journal has."""
    monkeypatch.setattr(making, "UPFRONT", 2)
    seen = []

    def on_progress(done, total, row):
        if done == 6 and row:
            out = CliRunner().invoke(app, ["sweep", "status", "m", "--json", "--runs-dir", str(tmp_path)])
            seen.append(json.loads(out.output)["with_row"])

    run_sweep(_spec(), tmp_path, _Serial(), on_progress=on_progress, table_every=60.0)
    assert seen == [6]


def test_rebuild_of_a_sweep_killed_before_its_definition_was_rewritten_keeps_the_results_it_has(tmp_path, monkeypatch):
    """A kill leaves sweep.json with the points made at its last rewrite and the journal with
    the rows of the points run since (keep none: the rows are their only record).  ``sweep show
    --rebuild`` must not drop those rows: the next command would run those points again."""
    from hydrocli.sweep.run import rebuild

    monkeypatch.setattr(making, "UPFRONT", 3)
    assert run_sweep(_spec(), tmp_path, _Serial()).counts == {"stable": 7}
    sd = SweepDir(tmp_path, "m")
    doc = sd.read_spec()
    sd.write_spec({**doc, "points": doc["points"][:3], "made": 3, "size": 8, "definition": None})
    rebuild(tmp_path, "m")
    ex = _Serial()
    again = run_sweep(_spec(), tmp_path, ex)
    assert ex.took == [] and again.ran == 0 and again.counts == {"stable": 7}


def test_a_map_of_a_sweep_not_made_in_full_has_both_axes(tmp_path, monkeypatch):
    """Stopped after its first points, which all have one value of the first axis, a two-axis
    sweep is still drawn as a map of both axes (the cells not made yet missing), not as curves."""
    from hydrocli.sweep import maps
    from hydrocli.sweep import table as stable

    monkeypatch.setattr(making, "UPFRONT", 2)
    two = ["duration=0.2", "metrics.settle_time=0", "reference.amplitude=0.5,1.0", "reference.frequency=1,2,3"]
    assert run_sweep(_spec(two, "two"), tmp_path, _Serial(stop_after=2)).interrupted
    sd = SweepDir(tmp_path, "two")
    doc = sd.read_spec()
    assert {p["params"]["reference.amplitude"] for p in doc["points"]} == {0.5}
    fig = maps.figure(stable.build(sd, doc, sd.rows()), doc, metric="position_p2p")
    ax = fig.axes[0]
    assert ax.get_xlabel().startswith("reference amplitude") and ax.get_ylabel().startswith("reference frequency")


def test_rebuild_gives_and_writes_the_table_of_the_results_it_keeps(tmp_path):
    """``sweep show --rebuild`` returns and writes the table of the journal it rewrote: a sweep
    whose points all have a result has no point missing after it (every row came out missing:
    the rows were taken out of the mapping the table is then built from)."""
    from hydrocli.sweep import table as stable
    from hydrocli.sweep.run import rebuild

    res = run_sweep(_spec(), tmp_path, _Serial())
    assert res.counts == {"stable": 7}
    t = rebuild(tmp_path, "m")
    assert t.counts() == {"stable": 7}
    assert "missing" not in (tmp_path / "sweeps" / "m" / "table.csv").read_text()
    sd = SweepDir(tmp_path, "m")
    assert stable.build(sd, sd.read_spec(), sd.rows()).counts() == {"stable": 7}


def test_show_of_a_running_sweep_has_the_points_its_status_counts(tmp_path, monkeypatch):
    """sweep.json is rewritten only as often as the tables: ``sweep show`` (and api.load_table)
    of the running sweep must not list fewer points with a result than ``sweep status`` counts
    (it listed the 3 points of the definition's last rewrite while 5 had their rows)."""
    from hydrocli import api

    monkeypatch.setattr(making, "UPFRONT", 3)
    seen = []

    def on_progress(done, total, row):
        if done == 5 and row:
            st = json.loads(CliRunner().invoke(app, ["sweep", "status", "m", "--json", "--runs-dir", str(tmp_path)]).output)
            sh = json.loads(CliRunner().invoke(app, ["sweep", "show", "m", "--json", "--runs-dir", str(tmp_path)]).output)
            seen.append((st["with_row"], sum(1 for r in sh if r["verdict"] != "missing"),
                         sum(1 for r in api.load_table("m", tmp_path).rows if r["verdict"] != "missing")))

    run_sweep(_spec(), tmp_path, _Serial(), on_progress=on_progress, table_every=60.0)
    assert seen == [(5, 5, 5)]


def test_extend_refusal_of_a_sweep_not_made_in_full_says_why(tmp_path, monkeypatch):
    """--extend of a sweep not made in full is refused; with points that are among those made,
    the line must not say they are not among them."""
    monkeypatch.setattr(making, "UPFRONT", 3)
    assert run_sweep(_spec(), tmp_path, _Serial(stop_after=1)).interrupted
    with pytest.raises(SweepError) as exc:
        run_sweep(_spec(["duration=0.2,0.25", "metrics.settle_time=0"]), tmp_path, _Serial(), extend=True)
    assert "not among them" not in str(exc.value)


def test_a_sweep_not_made_in_full_goes_on_after_its_files_metrics_changed(tmp_path, monkeypatch):
    """A sweep file's ``metrics:`` (the table's columns) changes no point: a sweep made in full
    goes on with it; one stopped before its points were all made must too (it was refused, as
    if its config, overrides or axes differed, and could never be finished with the new file)."""
    monkeypatch.setattr(making, "UPFRONT", 2)
    f = tmp_path / "s.yaml"

    def write(metrics):
        f.write_text(f"name: m\nconfig: {REDUCED_OPEN_LOOP}\nset: ['metrics.settle_time=0']\n"
                     f"grid:\n  duration: [0.2, 0.25, 0.3, 0.35, 0.4]\nmetrics: {metrics}\n")

    write("[position_p2p, stable]")
    assert run_sweep(sspec.load(f, [], None), tmp_path, _Serial(stop_after=1)).interrupted
    assert "made" in SweepDir(tmp_path, "m").read_spec()
    write("[position_p2p, stable, command_rms]")
    res = run_sweep(sspec.load(f, [], None), tmp_path, _Serial())
    assert res.counts == {"stable": 5}


class _Window(_Serial):
    """As the Dask executor: tasks taken a window at a time; on Ctrl-C those taken and not
    reported get an interrupted row."""

    def run(self, tasks, root, on_result, on_start=None, on_running=None):
        from hydrocli.sweep.executors import failure

        if on_running is not None:
            on_running()
        tasks.make(4)
        out = tasks.take(4)
        try:
            while out:
                t = out.pop(0)
                if self.stop_after is not None and len(self.took) == self.stop_after:
                    raise KeyboardInterrupt
                self.took.append(t.key)
                on_result(t.key, run_point(t, str(root)))
                tasks.make(1)
                out.extend(tasks.take(1))
        except KeyboardInterrupt:
            for t in out:
                on_result(t.key, failure(t.key, "interrupted", "interrupted (Ctrl-C)"))
            raise


def test_ran_counts_the_points_run_not_the_interrupted_ones(tmp_path):
    """A Ctrl-C gives the points sent and not reported an interrupted row: they did not run,
    and the summary's ``ran`` must not count them (it said 90 of a Dask sweep of 30 results)."""
    ex = _Window(stop_after=2)
    res = run_sweep(_spec(), tmp_path, ex)
    assert res.interrupted and res.counts.get("interrupted", 0) > 0
    assert res.ran == len(ex.took) == 2


def test_a_late_point_with_a_mistyped_value_leaves_the_other_points_numeric_column(tmp_path, monkeypatch):
    """A point made while the others run whose value is not a number (a typo: ``0.3O``) is a
    failed point; the swept column of the points that ran stays numeric in table.parquet (the
    one string made every value of it a string: '0.2', '0.25', ...)."""
    import pyarrow.parquet as pq

    monkeypatch.setattr(making, "UPFRONT", 2)
    res = run_sweep(_spec(["duration=0.2,0.25,0.3O,0.35", "metrics.settle_time=0"]), tmp_path, _Serial())
    assert res.counts == {"stable": 3, "error": 1}
    col = pq.read_table(tmp_path / "sweeps" / "m" / "table.parquet").column("duration").to_pylist()
    assert [v for v in col if v is not None][:2] == [0.2, 0.25]


def test_plot_of_a_sweep_with_a_late_point_of_a_list_value_is_one_line(tmp_path, monkeypatch):
    """``sweep plot`` of a sweep one of whose late points does not validate (a list where a
    number goes) says what it can or cannot draw in one line, no traceback (TypeError:
    unhashable type: 'list')."""
    monkeypatch.setattr(making, "UPFRONT", 2)
    res = run_sweep(_spec(["duration=0.2,0.25,[1,2],0.35", "metrics.settle_time=0"]), tmp_path, _Serial())
    assert res.counts == {"stable": 3, "error": 1}
    out = CliRunner().invoke(app, ["sweep", "plot", "m", "--metric", "position_p2p", "--runs-dir", str(tmp_path),
                                   "-o", str(tmp_path / "m.png")])
    assert out.exception is None or isinstance(out.exception, SystemExit), repr(out.exception)


def test_the_summary_of_a_sweep_with_invalid_points_says_so_and_offers_no_retry_for_them(tmp_path, monkeypatch):
    """A sweep whose only failures are points that do not validate: the warning says how many,
    and does not offer --retry-failed (they would stay invalid); --json gives the count."""
    monkeypatch.setattr(making, "UPFRONT", 2)
    args = ["sweep", str(REDUCED_OPEN_LOOP), "duration=0.2,0.3,-1", "metrics.settle_time=0", "-j", "1",
            "--runs-dir", str(tmp_path), "--name", "w"]
    out = CliRunner().invoke(app, args)
    assert out.exit_code == 3, out.output
    assert "1 point(s) failed, 1 of them with a config that does not validate" in out.stderr
    assert "--retry-failed" not in out.stderr
    js = CliRunner().invoke(app, [*args, "--json"])
    assert json.loads(js.stdout)["invalid"] == 1 and json.loads(js.stdout)["to_make"] == 0


def test_a_resume_formats_its_stored_rows_before_its_first_result_and_writes_the_same_tables(tmp_path, monkeypatch):
    """A resume's stored rows get their table lines while its workers start (``on_running``), so
    its last rewrite only writes them; the tables are the bytes an uninterrupted sweep writes
    (but for the columns that differ between two runs of a point)."""
    from hydrocli.sweep import table as stable

    whole = run_sweep(_spec(name="whole"), tmp_path, _Serial())
    run_sweep(_spec(name="cut"), tmp_path, _Serial(stop_after=3))
    formatted: list[tuple[int, int]] = []  # (rows formatted, results so far)
    results = [0]
    real = stable.format_rows

    def recording(t, lines):
        formatted.append((len(t.rows), results[0]))
        real(t, lines)

    class _Counting(_Serial):
        def run(self, tasks, root, on_result, on_start=None, on_running=None):
            def counted(key, row):
                results[0] += 1
                on_result(key, row)
            super().run(tasks, root, counted, on_start, on_running)

    monkeypatch.setattr(stable, "format_rows", recording)
    res = run_sweep(_spec(name="cut"), tmp_path, _Counting())
    assert res.ran == 4 and formatted == [(7, 0)]
    assert _rows(res.table) == _rows(whole.table)
    cut, full = SweepDir(tmp_path, "cut").path, SweepDir(tmp_path, "whole").path
    strip = [res.table.columns.index(c) for c in VARY]
    for f in ("table.csv",):
        a = [[c for i, c in enumerate(line.split(",")) if i not in strip] for line in (cut / f).read_text().splitlines()]
        b = [[c for i, c in enumerate(line.split(",")) if i not in strip] for line in (full / f).read_text().splitlines()]
        assert a == b
