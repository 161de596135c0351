"""What a sweep keeps per point (hydrocli.sweep.policy), the checksum, regeneration, the
sweep's own index of files, the base config read once, and the Parquet table."""

from __future__ import annotations

import json
import random
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import CONFIGS, REDUCED_OPEN_LOOP, ROOT

from hydrocli import storage
from hydrocli.config import load_config
from hydrocli.run import runner
from hydrocli.sweep import policy, spec as sspec
from hydrocli.sweep.executors import LocalPool
from hydrocli.sweep.manifest import INTERRUPTED, SweepDir
from hydrocli.sweep.run import regenerate, run_sweep

CH4 = CONFIGS / "rig_ch4_pressure_tracking.yaml"


@pytest.fixture
def cli():
    from typer.testing import CliRunner

    from hydrocli.cli import app

    runner_ = CliRunner()
    return lambda *args: runner_.invoke(app, [str(a) for a in args], catch_exceptions=False)


def _file(path: Path):
    with h5py.File(path) as f:
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        return (attrs, {k: f["signals"][k][()].tobytes() for k in f["signals"]},
                {k: f["metrics"][k][()] for k in f["metrics"]}, {k: f["plant_params"][k][()] for k in f["plant_params"]})


def test_a_deferred_run_is_the_file_it_would_have_been_or_no_file(tmp_path):
    cfg = load_config(CH4, ["duration=1"])
    plain = runner.execute(cfg, tmp_path)
    kept = runner.execute(cfg, tmp_path, keep=lambda attrs: True)
    dropped = runner.execute(cfg, tmp_path, keep=lambda attrs: False)
    a, b = _file(plain.path), _file(kept.path)
    assert {k for k in a[0] if a[0][k] != b[0].get(k)} <= {"run_id", "created"} and a[0].keys() == b[0].keys()
    assert a[1:] == b[1:] and kept.attrs["run_id"] == kept.run_id and kept.attrs["config"] == plain.attrs["config"]
    assert not dropped.stored and dropped.run_id == "" and dropped.path is None
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([plain.run_id, kept.run_id])
    assert storage.signals_checksum(dropped.signals) == plain.attrs["signals_sha256"]
    assert dropped.metrics == plain.metrics and dropped.verdict == plain.verdict


def test_a_kept_run_whose_id_another_process_took_takes_the_next(tmp_path, monkeypatch):
    """Two sweep workers that keep a run in the same millisecond stage the same run id; the one
    whose publish finds the id taken stores under the next free id (in the runs folder)."""
    from hydrocli.storage import folders

    cfg = load_config(CH4, ["duration=0.2"])
    real = folders.publish
    raced = []

    def publish(staging, run_id):
        if not raced:  # the other worker publishes this id first
            raced.append(run_id)
            (staging.parent / run_id).mkdir()
            (staging.parent / run_id / "other").write_text("x")
        return real(staging, run_id)

    monkeypatch.setattr(folders, "publish", publish)
    out = runner.execute(cfg, tmp_path, keep=lambda attrs: True)
    assert out.stored and not out.stored_instead and out.path.parent.parent == tmp_path
    assert out.run_id != raced[0] and (tmp_path / raced[0] / "other").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".new")]


def test_the_policy_keeps_what_was_not_stable():
    keep = policy.keeps_whole("none")
    assert not keep({"status": "complete", "verdict": "stable"})
    assert keep({"status": "complete", "verdict": "limit_cycle"}) and keep({"status": "failed", "verdict": "diverged"})
    assert keep({"status": "complete", "stability": "unstable: grows"})
    assert not keep({"status": "interrupted"}) and policy.keeps_whole("all")({"status": "interrupted"})
    with pytest.raises(ValueError, match="allowed: all, preview, none"):
        policy.check("some")


def test_the_checksum_sees_one_flipped_bit():
    sig = {"t": np.arange(1000) * 1e-3, "x": np.sin(np.arange(1000.0))}
    for algo in ("crc32",) + (("xxh3_128",) if policy.xxhash is not None else ()):
        h = policy.signals_hash(sig, algo)
        assert h.startswith(algo + ":") and h == policy.signals_hash({k: v.copy() for k, v in sig.items()}, algo)
        flipped = sig["x"].copy()
        flipped.view(np.uint64)[500] ^= 1
        assert policy.signals_hash({**sig, "x": flipped}, algo) != h
        assert policy.signals_hash({"t": sig["t"], "y": sig["x"]}, algo) != h  # names count


def test_preview_is_decimated_float32():
    sig = {"t": np.arange(10001) * 1e-3, "x": np.cos(np.arange(10001.0))}
    import io

    got = policy.load_preview(io.BytesIO(policy.preview(sig)))
    assert got.keys() == sig.keys() and got["t"].dtype == np.float32 and len(got["t"]) == policy.PREVIEW_SAMPLES
    assert got["t"][0] == 0 and got["t"][-1] == np.float32(10.0)


def test_base_config_read_once_gives_load_config():
    for path in sorted((ROOT / "sweeps").glob("*.yaml")):
        s = sspec.from_file(path)
        pts = s.build()
        for p in pts[:: max(1, len(pts) // 3)]:
            assert p.cfg.resolved() == load_config(s.config, list(p.overrides)).resolved()


def _sweep(tmp_path, runs, keep, n=6, **kw):
    sweep = tmp_path / "k.yaml"
    sweep.write_text(f"""name: k
config: {CH4}
set: [duration=1]
grid:
  controller.gains.k3: [250, 30000]
  seed: {list(range(1, n // 2 + 1))}
""")
    return run_sweep(sspec.from_file(sweep), runs, LocalPool(2), keep=keep, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("keep", ["none", "preview", "all"])
def test_regenerated_points_equal_the_sweep_and_hydroservo_run(tmp_path, cli, keep):
    runs = tmp_path / "runs"
    res = _sweep(tmp_path, runs, keep)
    rows = res.table.rows
    assert {r["verdict"] for r in rows} == {"stable", "hit_limit"} and all(r["signals_hash"] for r in rows)
    for r in rows:  # a stable point keeps what the policy says, another its run file
        assert r["kept"] == ("run" if keep == "all" or r["verdict"] != "stable" else keep)
        assert bool(r["run_id"]) == (r["kept"] == "run")
    sd = SweepDir(runs.resolve(), "k")
    previews = sorted((sd.path / "previews").glob("*.npz")) if keep == "preview" else []
    assert len(previews) == (sum(r["kept"] == "preview" for r in rows))
    doc = sd.read_spec()
    for r in random.Random(3).sample(rows, 3):
        got = regenerate(runs, "k", r["point"])
        assert got.equal and not got.code_changed and got.now == r["signals_hash"]
        # the regenerated run is an ordinary run: the same signals as `hydroservo run` of that config
        p = next(p for p in doc["points"] if p["key"].startswith(r["point"]))
        out = cli("run", CH4, *p["overrides"], "--runs-dir", tmp_path / "plain")
        assert out.exit_code == 0, out.output
        (plain,) = list((tmp_path / "plain").glob("*/run.h5"))
        assert _file(plain)[1] == _file(got.path)[1]
        assert policy.signals_hash(storage.load_signals(plain)[0], policy.algorithm_of(r["signals_hash"])) == \
            r["signals_hash"]
        plain.unlink()
        assert cli("show", got.run_id, "--runs-dir", runs).exit_code == 0
    r = cli("sweep", "regenerate", "k", rows[0]["point"], "--runs-dir", runs)
    assert r.exit_code == 0 and "signals equal the sweep's" in r.stdout
    r = cli("sweep", "regenerate", "k", "ffffffffffff", "--runs-dir", runs)
    assert r.exit_code == 2 and "no such point" in r.stderr


@pytest.mark.slow
def test_regenerate_says_when_the_code_changed_or_the_signals_differ(tmp_path, cli, monkeypatch):
    runs = tmp_path / "runs"
    res = _sweep(tmp_path, runs, "none", n=2)
    point = res.table.rows[0]["point"]
    sd = SweepDir(runs.resolve(), "k")
    rows = sd.rows()
    key = next(k for k in rows if k.startswith(point))
    sd.append({**rows[key], "signals_hash": "crc32:00000000", "model_version": "0.0.0+000000000000"})
    r = cli("sweep", "regenerate", "k", point, "--runs-dir", runs)
    assert r.exit_code == 1 and "signals differ from the sweep's" in r.stderr
    assert "the model changed since the sweep ran this point (0.0.0+000000000000 ->" in r.stderr


@pytest.mark.slow
def test_resume_never_lists_the_runs_folder(tmp_path, monkeypatch):
    """A resumed sweep finds its run files through its own index of files, whatever else the
    runs folder holds; a lost row is adopted from its file, the rest is just run."""
    runs = tmp_path / "runs"
    first = _sweep(tmp_path, runs, "all", n=4)
    sd = SweepDir(runs.resolve(), "k")
    lines = sd.journal.read_text().splitlines()
    sd.journal.write_text("\n".join(lines[:-2]) + "\n")  # two rows lost (a kill between file and row)

    def boom(*a, **k):
        raise AssertionError("the runs folder was listed")

    monkeypatch.setattr(storage, "list_runs", boom)
    loads = []
    real = sspec.BaseConfig.load
    monkeypatch.setattr(sspec.BaseConfig, "load", lambda self, *a, **k: loads.append(a) or real(self, *a, **k))
    again = _sweep(tmp_path, runs, "all", n=4)
    assert again.adopted == 2 and again.ran == 0 and loads == []  # the stored keys taken: nothing to validate
    sd.journal.write_text("\n".join(lines[:-3]) + "\n")
    sd.files_dir.rename(sd.path / "files.away")  # (their files not found either: they run again)
    third = _sweep(tmp_path, runs, "all", n=4)
    assert third.ran == 3 and len(loads) == 3  # only the points left to run are validated
    strip = lambda t: [{k: v for k, v in r.items() if k not in ("run_id", "path")} for r in t.rows]  # noqa: E731
    assert strip(again.table) == strip(first.table) == strip(third.table)
    monkeypatch.undo()
    # the kept runs are in the runs index: `list` answers without reading any file
    index = json.loads((runs / storage.INDEX).read_text())["runs"]
    assert {r["run_id"] for r in first.table.rows} <= set(index)


@pytest.mark.slow
def test_disk_per_point_by_policy(tmp_path):
    sizes = {}
    for keep in ("none", "preview", "all"):
        runs = tmp_path / keep
        sweep = tmp_path / f"{keep}.yaml"
        sweep.write_text(f"name: d\nconfig: {CH4}\nset: [duration=2]\ngrid:\n  seed: [1, 2, 3, 4]\n")
        res = run_sweep(sspec.from_file(sweep), runs, LocalPool(2), keep=keep)
        assert res.table.counts() == {"stable": 4}
        sizes[keep] = sum(f.stat().st_size for f in runs.rglob("*") if f.is_file()) / 4
    assert sizes["none"] < 20e3 < sizes["all"] and sizes["none"] < sizes["preview"] < sizes["all"]


def test_parquet_table_keeps_the_types(tmp_path):
    pa = pytest.importorskip("pyarrow")
    pd = pytest.importorskip("pandas")
    from types import SimpleNamespace

    from hydrocli.sweep import table as _table

    t = _table.Table("p", ["point", "k3", "seed", "verdict", "rms", "ok"], {"k3": "1/s", "rms": "%"},
                     {"point": "string", "k3": "float", "seed": "integer", "verdict": "string", "rms": "float",
                      "ok": "boolean"},
                     [{"point": "a", "k3": 1.0, "seed": 1, "verdict": "stable", "rms": None, "ok": True},
                      {"point": "b", "k3": 2.5, "seed": 2, "verdict": "error", "rms": 0.5, "ok": False}])
    _table.write(SimpleNamespace(name="p", path=tmp_path), t)
    df = pd.read_parquet(tmp_path / "table.parquet")
    assert list(df.columns) == t.columns
    assert str(df["k3"].dtype) == "float64" and str(df["seed"].dtype) == "int64" and str(df["ok"].dtype) == "bool"
    assert df["rms"].isna().tolist() == [True, False] and df["verdict"].tolist() == ["stable", "error"]
    import pyarrow.parquet as pq

    schema = pq.read_schema(tmp_path / "table.parquet")
    assert schema.field("k3").metadata == {b"unit": b"1/s"} and pa.types.is_float64(schema.field("rms").type)


def test_parquet_from_the_jsonl_equals_parquet_from_the_values(tmp_path):
    """The table's rows read by pyarrow's JSON reader give the table made from the Python values,
    bit for bit in every float; a row the reader cannot take typed falls back to the values."""
    pytest.importorskip("pyarrow")
    import io

    import pyarrow.parquet as pq

    from hydrocli.sweep import table as _table

    rng = np.random.default_rng(5)
    floats = [float(x) for x in rng.standard_normal(50) * 10.0 ** rng.integers(-200, 200, 50)] + [0.1, 5e-324]
    types = {"point": "string", "x": "float", "n": "integer", "ok": "boolean", "label": "string"}
    rows = [{"point": f"p{i}", "x": v, "n": i, "ok": i % 2 == 0, "label": None if i % 3 else "a"}
            for i, v in enumerate(floats)]
    t = _table.Table("p", list(types), {"x": "m"}, types, rows)
    jsonl = "".join(json.dumps(r) + "\n" for r in rows).encode()
    a = pq.read_table(io.BytesIO(_table.parquet_bytes(t, jsonl)))
    b = pq.read_table(io.BytesIO(_table.parquet_bytes(t)))
    assert a.equals(b, check_metadata=True) and a.schema.field("x").metadata == {b"unit": b"m"}
    assert np.array_equal(a.column("x").to_numpy().view(np.int64), np.array(floats).view(np.int64))
    odd = _table.Table("p", ["label"], {}, {"label": "string"}, [{"label": 5}])  # a number in a string column
    got = pq.read_table(io.BytesIO(_table.parquet_bytes(odd, b'{"label": 5}\n')))
    assert got.column("label").to_pylist() == ["5"]


@pytest.mark.slow
def test_a_sweep_of_a_preset_name_regenerates_and_extends_from_its_stored_config(tmp_path, cli, monkeypatch):
    """``hydroservo sweep PRESET ...`` (the README's spelling): sweep.json names the preset's
    file, so ``sweep regenerate`` and an extended sweep's stored points load it from anywhere
    (a sweep stored with the bare name under the working directory too)."""
    monkeypatch.chdir(tmp_path)
    runs = tmp_path / "runs"
    res = run_sweep(sspec.load(Path("reduced_backstepping"), ["duration=0.2", "k3=250,500", "k4=1000,2000"]), runs, LocalPool(1))
    sd = SweepDir(runs.resolve(), res.name)
    doc = sd.read_spec()
    assert Path(doc["config"]) == (CONFIGS / "reduced_backstepping.yaml").resolve()
    point = res.table.rows[0]["point"]
    assert regenerate(runs, res.name, point).equal
    # a sweep.json written with the bare name made absolute (no such file): the preset still
    sd.write_spec({**doc, "config": str(tmp_path / "reduced_backstepping")})
    assert regenerate(runs, res.name, point).equal
    r = cli("sweep", "regenerate", res.name, point, "--runs-dir", runs)
    assert r.exit_code == 0, r.output
    r = cli("sweep", "plot", res.name, "--predicted", "--runs-dir", runs)
    assert r.exit_code == 0 and "its config does not load" not in r.output, r.output
    # a stored point this command does not define, left to run (interrupted), runs on a resume
    other = next(p["key"] for p in doc["points"] if not p["key"].startswith(point))  # (no run file)
    sd.append({**sd.rows()[other], "state": INTERRUPTED})
    again = run_sweep(sspec.load(Path("reduced_backstepping"), ["duration=0.2", "k3=250,500", "k4=3000"]), runs, LocalPool(1),
                      extend=True)
    assert again.ran == 3 and not again.failed


def test_the_table_names_each_points_preview_and_a_missing_cell_is_null(cli, tmp_path):
    """keep preview: the table's path is the preview's file, which numpy loads as it is; a point
    without a run file has a null run_id in table.jsonl and table.parquet, an empty cell in
    table.csv."""
    runs = tmp_path / "runs"
    r = cli("sweep", REDUCED_OPEN_LOOP, "duration=0.2", "metrics.settle_time=0", "reference.amplitude=0.5,1.0",
            "--keep", "preview", "--name", "pv", "--runs-dir", runs, "-j", "1")
    assert r.exit_code == 0, r.output
    sd = runs / "sweeps" / "pv"
    rows = [json.loads(line) for line in (sd / "table.jsonl").read_text().splitlines()]
    assert [row["kept"] for row in rows] == ["preview", "preview"]
    assert [row["run_id"] for row in rows] == [None, None]
    for row in rows:
        assert Path(row["path"]).parent == sd / "previews"
        with np.load(row["path"]) as z:
            assert list(z.keys())[0] == "t" and z["t"].size == policy.PREVIEW_SAMPLES
    import csv

    with open(sd / "table.csv", newline="") as f:
        first = next(csv.DictReader(f))
    assert first["run_id"] == "" and first["path"] == rows[0]["path"]
    pq = pytest.importorskip("pyarrow.parquet")
    t = pq.read_table(sd / "table.parquet")
    assert t.column("run_id").null_count == 2 and t.column("path").to_pylist() == [row["path"] for row in rows]


def test_a_point_to_regenerate_is_named_by_its_settings_too(tmp_path, cli):
    """``regenerate NAME k3=250 seed=2`` is the one point with those settings (as the table shows
    them); too few settings, one no point has, or one that is not swept: one line, exit 2.  A
    point that kept its run already is told it gets a second copy."""
    runs = tmp_path / "runs"
    res = _sweep(tmp_path, runs, "none")
    want = next(r for r in res.table.rows if r["controller.gains.k3"] == 250 and r["seed"] == 2)
    r = cli("sweep", "regenerate", "k", "k3=250", "seed=2", "--runs-dir", runs, "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["point"].startswith(want["point"])
    assert json.loads(r.stdout)["had_run"] == ""
    again = cli("sweep", "regenerate", "k", "k3=250", "seed=2", "--runs-dir", runs)
    assert again.exit_code == 0 and "note: the point had kept its run already" in again.stderr
    for args, said in ((["k3=250"], "3 points have these settings"), (["k3=7", "seed=1"], "no point has these"),
                       (["gains=1"], "'gains' is not a swept setting")):
        r = cli("sweep", "regenerate", "k", *args, "--runs-dir", runs)
        assert r.exit_code == 2 and said in r.stderr, (args, r.stderr)


def test_a_resume_says_which_interrupted_runs_it_left_in_the_runs_folder(tmp_path, cli):
    """keep all: a point interrupted with its partial run stored runs again on the resume; the
    partial run stays (data is never deleted unasked) and the summary names it."""
    runs = tmp_path / "runs"
    args = ("sweep", CH4, "k3=250,500", "duration=0.5", "--name", "ik", "--keep", "all", "--runs-dir", runs)
    assert cli(*args).exit_code == 0
    sd = SweepDir(runs.resolve(), "ik")
    key, row = sorted(sd.rows().items())[0]
    with h5py.File(row["path"], "r+") as f:  # (as a Ctrl-C leaves it: its run file kept, marked interrupted)
        f.attrs["status"] = "interrupted"
    sd.append({**row, "state": INTERRUPTED, "class": "interrupted"})
    r = cli(*args)
    assert "ran 1, already had 1" in r.stdout
    assert f"note: 1 interrupted run(s) of earlier attempts at these points stay in the runs folder; " \
           f"'hydroservo rm {row['run_id']}' removes them" in r.stderr
    assert (runs / row["run_id"]).is_dir()
