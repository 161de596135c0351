"""``api.run``: the stored run from what its writer stored, without reading the file back."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from conftest import CONFIGS, REDUCED_OPEN_LOOP

from hydrocli import api, storage
from hydrocli.run import runner
from hydrocli.storage import entries, readers


@pytest.mark.parametrize("preset, overrides", [
    (REDUCED_OPEN_LOOP, ["duration=0.3"]),
    (CONFIGS / "rig_ch4_pressure_tracking.yaml", ["duration=0.5", "metrics.settle_time=0"]),
    (CONFIGS / "sim_ch6_force_tracking_1hz.yaml", ["duration=0.5", "metrics.settle_time=0"]),
])
def test_api_run_is_the_run_a_reader_of_the_file_sees(tmp_path, preset, overrides):
    run = api.run(preset, overrides, tmp_path)
    back = api.load_run(run.run_id, tmp_path)  # read from the file, its checksum verified
    assert (run.run_id, run.path) == (back.run_id, back.path)
    assert run.attrs == back.attrs
    assert {k: type(v) for k, v in run.attrs.items()} == {k: type(v) for k, v in back.attrs.items()}
    assert list(run.metrics.items()) == list(back.metrics.items())  # the same values, in the same order
    assert run.attrs["signals_sha256"] == readers.signals_checksum(run.signals)
    assert run.status == "complete"


def test_api_run_reads_nothing_back_and_forks_nothing(tmp_path, monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("api.run read the run it has just written back")

    monkeypatch.setattr(readers, "read_file", refuse)
    monkeypatch.setattr(entries, "read_entries", refuse)
    run = api.run(REDUCED_OPEN_LOOP, ["duration=0.2"], tmp_path)
    assert run.status == "complete" and "rms_error" not in run.metrics and "position_p2p" in run.metrics
    monkeypatch.undo()
    assert run.signal("position").shape == (200,)


def test_api_run_signals_are_checked_against_the_writers_checksum(tmp_path):
    run = api.run(REDUCED_OPEN_LOOP, ["duration=0.2"], tmp_path)
    with h5py.File(run.path, "r") as f:
        ds = f["signals/position"]
        offset = ds.id.get_offset()
        assert offset is not None  # contiguous: its bytes are at one place in the file
        value = ds[100]
    with open(run.path, "r+b") as fh:  # one sample of the stored file changed after the run
        fh.seek(offset + 8 * 100)
        fh.write(np.float64(value + 1.0).tobytes())
    with pytest.raises(storage.StoreError, match="do not match their checksum"):
        run.signal("position")


def test_api_run_not_stored_where_asked_is_read_back_from_the_runs_folder(tmp_path, monkeypatch):
    execute, infos = runner.execute, []

    def elsewhere(*a, **k):  # the writer says the runs folder failed it
        return dataclasses.replace(execute(*a, **k), stored_instead="storing in x failed (test)")

    def spy(root, run_id):
        infos.append(run_id)
        return info(root, run_id)

    info = storage.info
    monkeypatch.setattr(runner, "execute", elsewhere)
    monkeypatch.setattr(storage, "info", spy)
    run = api.run(REDUCED_OPEN_LOOP, ["duration=0.2"], tmp_path)
    assert infos == [run.run_id] and run.status == "complete"


def test_overrides_given_as_one_string_are_refused_with_what_to_write(tmp_path):
    import pytest

    from hydrocli import api

    for call in (lambda: api.run("ch2_open_loop_sine", "duration=1", runs_dir=tmp_path),
                 lambda: api.sweep("ch2_open_loop_sine", "duration=1,2", runs_dir=tmp_path)):
        with pytest.raises(TypeError, match=r"a list of KEY=VALUE strings, e.g. \['duration=1(,2)?'\], not a string"):
            call()
    assert list(tmp_path.iterdir()) == []
