"""The fixed-rate loop (MODEL.md §3): what row k holds, zero-order hold, determinism,
sensor quantisation, command clipping and faults."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CLOSED_LOOP_SINE, OPEN_LOOP_SINE, REDUCED_OPEN_LOOP, short, simulate
from hydrocli.run import runner
from hydrocli.model.controllers import REGISTRY
from hydrocli.model.params import PlantParams
from hydrocli.model.plants import integrator, reduced

P = PlantParams()
NOISY = ("sensors.enabled=true", "sensors.load_pressure.noise=0.01",
         # the channel's gain spelt out as well: see test_config's channel-override test
         "sensors.load_pressure.gain=-1523200.0")


def _step_reference(path=REDUCED_OPEN_LOOP, duration=0.05, level=1.0, *extra):
    return short(path, duration, "reference.kind=constant", f"reference.offset={level}", *extra)


# ---------------------------------------------------------------- what row k holds


def test_row_k_is_the_state_before_the_advance():
    """Row 0 is the initial state; row 1 is row 0 advanced under the command of row 0."""
    res = simulate(_step_reference())
    s = res.as_dict()
    assert s["command"][0] == 1.0
    assert s["position_true"][0] == 0.0 and s["velocity_true"][0] == 0.0 and s["valve_position_true"][0] == 0.0
    assert s["load_pressure_true"][0] == 0.0
    # over [t_0, t_1) the valve opened under u_0 = 1 V: x4(T) = K*(1 - exp(-T/tau)) to RK4 accuracy
    assert s["valve_position_true"][1] == pytest.approx(P.K * (1.0 - np.exp(-1e-3 / P.tau)), rel=1e-6)
    assert s["velocity_true"][1] > 0.0 and s["load_pressure_true"][1] > 0.0


def test_every_row_is_the_previous_row_advanced_under_its_command():
    """On the reduced plant (whose whole state is logged) row k+1 = advance(row k, u_k), bit for bit,
    also when the command changes between ticks (a square reference)."""
    cfg = short(REDUCED_OPEN_LOOP, 0.3, "reference.kind=square", "reference.frequency=10")
    res = simulate(cfg)
    s = res.as_dict()
    assert len(np.unique(s["command"])) == 2
    p, f = reduced.pack(cfg.plant.parameters())
    work = np.zeros((5, integrator.N_STATE))
    for k in range(len(s["t"]) - 1):
        x = np.array([s["position_true"][k], s["velocity_true"][k], s["load_pressure_true"][k], s["valve_position_true"][k],
                      0.0, s["command_applied"][k]])
        assert integrator.for_plant(reduced).advance(x, s["command"][k], p, f, cfg.T, cfg.substeps, work)
        got = np.array([s["position_true"][k + 1], s["velocity_true"][k + 1], s["load_pressure_true"][k + 1],
                        s["valve_position_true"][k + 1]])
        assert np.array_equal(x[:4], got), k


def test_command_changes_act_one_tick_later():
    """A reference edge at tick j shows in the command row j and in the state only from row j+1."""
    cfg = short(REDUCED_OPEN_LOOP, 0.1, "reference.kind=square", "reference.frequency=10",
                "reference.phase=3.141592653589793")  # starts low, steps up at t = 0.05 s
    s = simulate(cfg).as_dict()
    j = int(np.argmax(s["command"] > 0))
    assert s["command"][j - 1] == -1.0 and s["command"][j] == 1.0
    # before the edge the valve closes in (x4 falling towards -K); it turns only after u_j is applied
    dx4 = np.diff(s["valve_position_true"])
    assert dx4[j - 2] < 0 and dx4[j - 1] < 0 and dx4[j] > 0


def test_detailed_row_zero_is_the_equilibrium():
    cfg = _step_reference(OPEN_LOOP_SINE, 0.02, 1.0)
    s = simulate(cfg).as_dict()
    assert s["position_true"][0] == P.F_offset / P.k
    assert s["velocity_true"][0] == 0.0 and s["load_pressure_true"][0] == 0.0 and s["valve_position_true"][0] == 0.0
    assert s["command"][0] == 1.0
    assert s["command_applied"][0] == 0.0                     # the rate limiter starts at 0
    assert s["command_applied"][1] == pytest.approx(0.8)      # 800 V/s over one 1 ms tick
    assert s["command_applied"][2] == pytest.approx(1.0)      # reached the command


def test_time_column_is_k_times_T():
    cfg = short(OPEN_LOOP_SINE, 0.5, "rate=2000")
    res = simulate(cfg)
    t = res.signal("t")
    assert t.size == cfg.n_ticks == 1000
    assert np.array_equal(t, np.arange(1000) * (1.0 / 2000.0))


def test_reference_row_is_r_of_t_k():
    cfg = short(OPEN_LOOP_SINE, 0.5)
    s = simulate(cfg).as_dict()
    t = s["t"]
    np.testing.assert_allclose(s["reference"], np.sin(2 * np.pi * t), rtol=0, atol=1e-15)
    np.testing.assert_allclose(s["reference_rate"], 2 * np.pi * np.cos(2 * np.pi * t), rtol=0, atol=1e-12)
    assert np.array_equal(s["command"], s["reference"])  # open loop: u = r


def test_command_is_clipped_to_the_limit():
    s = simulate(_step_reference(REDUCED_OPEN_LOOP, 0.01, 20.0)).as_dict()
    assert (s["command"] == 9.95).all()
    s = simulate(_step_reference(REDUCED_OPEN_LOOP, 0.01, -20.0, "command_limit=5")).as_dict()
    assert (s["command"] == -5.0).all()


def test_logged_names_are_unique_with_units():
    res = simulate(short(CLOSED_LOOP_SINE, 0.01))
    assert len(set(res.names)) == len(res.names)
    assert len(res.units) == len(res.names) == len(res.descriptions) == res.data.shape[1]
    for name, unit in {"t": "s", "position": "m", "velocity_true": "m/s", "load_pressure": "Pa",
                       "valve_position": "m", "command": "V", "force": "N", "friction": "N",
                       "reference": "m", "velocity_estimate": "m/s"}.items():
        assert res.units[res.names.index(name)] == unit, name


def test_logged_force_is_pressure_force_minus_friction():
    s = simulate(short(OPEN_LOOP_SINE, 1.0)).as_dict()
    np.testing.assert_allclose(s["force"], s["load_pressure_true"] * P.A - s["friction"], rtol=1e-12, atol=1e-9)


# ---------------------------------------------------------------- determinism


def _equal_runs(a, b):
    assert a.names == b.names and a.data.shape == b.data.shape
    for i, name in enumerate(a.names):
        assert np.array_equal(a.data[:, i], b.data[:, i]), name
    assert a.data.tobytes() == b.data.tobytes()


@pytest.mark.parametrize("path, extra", [
    (OPEN_LOOP_SINE, ()),
    (OPEN_LOOP_SINE, NOISY),
    (CLOSED_LOOP_SINE, NOISY + ("sensors.position.noise=0.01", "sensors.position.gain=0.0075")),
])
def test_same_config_and_seed_give_identical_signals(path, extra):
    cfg = short(path, 1.0, "seed=7", *extra)
    _equal_runs(simulate(cfg), simulate(cfg))


def test_noise_is_on_and_seeded():
    a = simulate(short(OPEN_LOOP_SINE, 1.0, "seed=7", *NOISY)).as_dict()
    b = simulate(short(OPEN_LOOP_SINE, 1.0, "seed=8", *NOISY)).as_dict()
    clean = simulate(short(OPEN_LOOP_SINE, 1.0, "seed=7", "sensors.enabled=true")).as_dict()
    lsb_p = 1.5232e6 * 20 / 4096
    assert np.abs(a["load_pressure"] - clean["load_pressure"]).max() >= lsb_p
    assert not np.array_equal(a["load_pressure"], b["load_pressure"])
    # 0.01 V of noise on a 1.5232e6 Pa/V channel: about 15 kPa standard deviation
    resid = a["load_pressure"] - a["load_pressure_true"]
    assert 0.5 * 0.01 * 1.5232e6 < resid.std() < 2.0 * 0.01 * 1.5232e6
    # open loop: the noise reaches only the measurement, never the plant
    assert np.array_equal(a["position_true"], b["position_true"])


def test_a_different_seed_changes_a_noisy_closed_loop():
    extra = ("sensors.enabled=true", "sensors.position.noise=0.01", "sensors.position.gain=0.0075")
    a = simulate(short(CLOSED_LOOP_SINE, 0.5, "seed=1", *extra)).as_dict()
    b = simulate(short(CLOSED_LOOP_SINE, 0.5, "seed=2", *extra)).as_dict()
    assert not np.array_equal(a["command"], b["command"])
    assert not np.array_equal(a["position_true"], b["position_true"])


def test_sensor_quantisation():
    s = simulate(short(OPEN_LOOP_SINE, 1.0, "sensors.enabled=true")).as_dict()
    q = 0.0075 * 20 / 4096  # 37 um per count of the 12-bit +/-10 V converter
    counts = s["position"] / q
    assert np.abs(counts - np.round(counts)).max() < 1e-9
    assert len(np.unique(np.round(counts))) > 100  # really moving through many counts
    assert np.abs(s["position"] - s["position_true"]).max() <= q / 2 * (1 + 1e-9)
    qp = 1.5232e6 * 20 / 4096
    cp = s["load_pressure"] / qp
    assert np.abs(cp - np.round(cp)).max() < 1e-9
    # the controller reads the measured channel (velocity estimate is the LPD of the counts)
    assert np.abs(s["velocity_estimate"]).max() > 0


def test_sensors_off_measure_the_true_state():
    s = simulate(short(OPEN_LOOP_SINE, 0.5)).as_dict()
    assert np.array_equal(s["position"], s["position_true"])
    assert np.array_equal(s["load_pressure"], s["load_pressure_true"])


def test_sensor_saturates_at_the_converter_range():
    # a 0.1 mm/V channel spans +/-1 mm: the +/-8 mm swing of the piston clips at both ends
    s = simulate(short(OPEN_LOOP_SINE, 2.0, "sensors.enabled=true", "sensors.position.gain=0.0001",
                       "sensors.position.offset=0.0")).as_dict()
    lo = 0.0001 * (-2048) * (20 / 4096)
    hi = 0.0001 * 2047 * (20 / 4096)
    assert s["position"].min() >= lo - 1e-15 and s["position"].max() <= hi + 1e-15
    assert np.isclose(s["position"], lo, rtol=1e-12, atol=0).mean() > 0.1
    assert np.isclose(s["position"], hi, rtol=1e-12, atol=0).mean() > 0.1


# ---------------------------------------------------------------- faults


def test_non_finite_command_fails_the_run(monkeypatch):
    cls = REGISTRY["open_loop"]
    law = cls._law

    def bad_law(self, k, z, r, r_dot, log, row):
        return float("nan") if k == 10 else law(self, k, z, r, r_dot, log, row)

    monkeypatch.setattr(cls, "_law", bad_law)
    res = simulate(short(OPEN_LOOP_SINE, 0.1))
    assert res.status == "failed"
    assert "non-finite command" in res.reason and "0.0100 s" in res.reason
    assert res.ticks_done == 11 and res.data.shape[0] == 11
    assert np.isnan(res.signal("command")[10]) and np.isfinite(res.signal("command")[:10]).all()


def test_diverging_plant_fails_the_run():
    res = simulate(short(REDUCED_OPEN_LOOP, 0.5, "plant.params.m=1e-6"))
    assert res.status == "failed" and "diverg" in res.reason
    assert 0 < res.ticks_done < 500
    assert np.isfinite(res.data[:, res.names.index("position")]).all()


def test_interrupt_keeps_the_rows_so_far(interrupt_at):
    interrupt_at(100)
    res = runner.simulate(short(OPEN_LOOP_SINE, 1.0))
    assert res.status == "interrupted" and "0.1000 s" in res.reason
    assert res.ticks_done == 100 and res.data.shape == (100, len(res.names))
    assert np.isfinite(res.data).all()
