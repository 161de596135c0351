"""The store's two private HDF5 paths and their fallbacks give equal files.

hydrocli.storage.lowlevel writes a run file's objects through h5py's low-level API, with
h5py's high-level API as its fallback; hydrocli.storage.image makes the files from a cached
file image (the final one with its values spliced in), with plain h5py as its fallback.  For
the same run, every combination makes files equal at h5dump level: the same objects, dtypes,
shapes, chunking and filters, attributes (with their types) and data, bit for bit.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from hydrocli.storage import image, lowlevel, writer

#: (lowlevel.FAST, image.FAST): the default, the image's fallback, both fallbacks
PATHS = [(True, True), (True, False), (False, False)]

SPECS = (("t", "s", "time"), ("position", "m", "piston position x1"), ("load_pressure", "Pa", "PL"),
         ("u", "V", "the controller's command"))
PARAMS = {"Ps": (7.0e6, {"unit": "Pa", "source": "thesis", "description": "supply pressure"}),
          "m": (12.5, {"unit": "kg", "source": "override", "description": "moving mass"})}


def _attrs(run_id: str, **more) -> dict:
    return {"run_id": run_id, "created": "2026-12-23T08:00:00Z", "config": "name: x\nduration: 1.0\n",
            "seed": 7, "rate_Hz": 1000.0, "ticks_planned": 3000, "backend": "sim", "git_dirty": False,
            "overrides": "[]", **more}


def _rows(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = rng.standard_normal((n, len(SPECS)))
    rows[:, 0] = np.arange(n) * 1e-3
    rows[5, 2] = np.nan
    rows[6, 3] = -0.0
    return rows


def _plain_value(v):
    return v if isinstance(v, str) else np.asarray(v).tobytes()


def dump(path) -> dict:
    """Everything h5dump shows of a file: per object its attributes (dtype, string kind, shape,
    value) and, for a dataset, dtype, shape, maxshape, chunks, filters, layout, time tracking,
    dimension scales and its data as bytes."""
    out = {}
    with h5py.File(path, "r") as f:
        def attrs(obj):
            d = {}
            for k in obj.attrs:
                if k in ("DIMENSION_LIST", "REFERENCE_LIST"):  # (references: per file; the scales below)
                    continue
                aid = obj.attrs.get_id(k)
                d[k] = (aid.dtype.str, h5py.check_string_dtype(aid.dtype), aid.shape, _plain_value(obj.attrs[k]))
            return d

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                dcpl = obj.id.get_create_plist()
                out[name] = ("dataset", attrs(obj), obj.dtype.str, obj.shape, obj.maxshape, obj.chunks,
                             obj.compression, obj.compression_opts, obj.shuffle, obj.fletcher32,
                             dcpl.get_layout(), dcpl.get_obj_track_times(), obj.is_scale,
                             [[s.name for s in dim.values()] for dim in obj.dims], obj[()].tobytes())
            else:
                out[name] = ("group", attrs(obj))

        out["/"] = ("group", attrs(f))
        f.visititems(visit)
    return out


class _HighLevelOnly:
    """h5py as the fallback may use it: its high-level API only."""

    LOW = ("h5a", "h5d", "h5p", "h5s", "h5ds", "h5o", "h5t", "h5f", "h5g")

    def __getattr__(self, name):
        if name in self.LOW:
            raise AssertionError(f"the plain path used h5py.{name}")
        return getattr(h5py, name)


def _runs(tmp_path, monkeypatch, fast: bool, fast_image: bool) -> dict:
    """The files of a few runs written with the given paths: a short run's streamed and final
    files, a second run of the kind (from the first one's skeletons: other attributes and
    parameter values), a long run copied chunk for chunk, and a run written whole."""
    monkeypatch.setattr(lowlevel, "FAST", fast)
    monkeypatch.setattr(image, "FAST", fast_image)
    monkeypatch.setattr(image, "_SKELETONS", {})
    if not fast:  # the fallback really uses no low-level call
        monkeypatch.setattr(lowlevel, "h5py", _HighLevelOnly())
    if not fast_image:
        monkeypatch.setattr(image, "_skeleton", lambda *a, **k: 1 / 0)
    base = tmp_path / f"{int(fast)}{int(fast_image)}"
    files = {}

    def one(label, attrs, params, rows, keep, compress, metrics, tables=None):
        d = base / label
        d.mkdir(parents=True)
        w = writer.RunWriter(d, attrs, SPECS, params, tables=tables, compress=compress, durable=False, keep=keep)
        for a in range(0, len(rows), 700):
            w.append(rows[a:a + 700])
        w.close_stream()
        files[label + ".stream"] = dump(w.path)
        if keep:
            w.tail(len(rows))
        files[label] = dump(w.finish({**attrs, "status": "complete", "reason": "", "ticks": len(rows)}, metrics))

    metrics = {"position_p2p": (0.0125, "m"), "tracking_rms": (float("nan"), "Pa")}
    one("a", _attrs("a", only_a="x", changes=1), PARAMS, _rows(3000, 1), 10_000, False, metrics)
    one("b", _attrs("b", changes="one", only_b=2.5, rate_Hz=500.0),
        {**PARAMS, "Ps": (6.5e6, PARAMS["Ps"][1])}, _rows(3000, 2), 10_000, False,
        {"position_p2p": (-0.0, "m"), "tracking_rms": (3.5, "Pa")})
    one("long", _attrs("long"), PARAMS, _rows(9000, 3), 0, True, metrics,
        tables={"reference": (np.array([[0.0, 1.0], [1.0, 2.0]]), {"units": "s, m"})})
    d = base / "whole"
    d.mkdir()
    rows = _rows(500, 4)
    signals = [(name, rows[:, i], units, desc) for i, (name, units, desc) in enumerate(SPECS)]
    writer.write_run(d, _attrs("whole", status="complete"), signals, metrics, PARAMS,
                     tables={"reference": (np.array([[0.0, 1.0]]), {"units": "s, m"})})
    files["whole"] = dump(d / "run.h5")
    return files


@pytest.fixture(scope="module")
def default_files(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    try:
        yield _runs(tmp_path_factory.mktemp("paths"), mp, *PATHS[0])
    finally:
        mp.undo()


@pytest.mark.parametrize("fast,fast_image", PATHS[1:])
def test_the_fallbacks_write_the_files_the_fast_paths_write(default_files, tmp_path, monkeypatch, fast, fast_image):
    other = _runs(tmp_path, monkeypatch, fast, fast_image)
    assert set(other) == set(default_files)
    for label in default_files:
        a, b = default_files[label], other[label]
        assert set(a) == set(b), label
        for name in a:
            assert a[name] == b[name], (label, name)


def test_the_dump_sees_what_differs(default_files):
    """(The comparison is not vacuous: it tells runs, attribute types and chunking apart.)"""
    a, b = default_files["a"], default_files["b"]
    assert a["signals/position"][-1] != b["signals/position"][-1]
    assert a["/"][1]["changes"][0] != b["/"][1]["changes"][0]  # int64 vs a string
    assert default_files["long"]["signals/u"][5] == (4096,) and a["signals/u"][5] is None
    assert default_files["long"]["signals/u"][6] == "gzip" and default_files["a.stream"]["signals/u"][4] == (None,)
    assert a["signals/u"][13] == [["/signals/t"]] and a["signals/t"][12]
