"""Contract tests over every registered plant, controller and estimator (STYLE §11, the way
Gymnasium runs check_env over its registry).  A new plant, controller or filter gets these
for free; if it cannot pass them, it is not finished."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest
from pydantic import ValidationError

from conftest import REDUCED_OPEN_LOOP, SHIPPED_CONFIGS, load
from hydrocli.model import estimators as est
from hydrocli.run import runner
from hydrocli.backends.sim import SIGNALS as BACKEND_SIGNALS
from hydrocli.config import load_config, validate_dict
from hydrocli.model.controllers import REGISTRY, Controller
from hydrocli.model.params import PlantParams
from hydrocli.model.plants import PLANTS, integrator, pack
from hydrocli.model.plants.initial import initial_state

P = PlantParams()
T = 1e-3
ENGINE_NAMES = {"t", "reference", "reference_rate", "command"}

# ---------------------------------------------------------------- plants


def _x0(model: str) -> np.ndarray:
    """The runner's ``initial: equilibrium`` state of the model."""
    cfg = load(REDUCED_OPEN_LOOP, f"plant.model={model}")
    return initial_state(cfg, cfg.plant.parameters())


def test_plant_registry_matches_the_config_language():
    from hydrocli.config import ConfigError

    for model in PLANTS:
        assert load(REDUCED_OPEN_LOOP, f"plant.model={model}").plant.model == model
    with pytest.raises(ConfigError, match=r"plant.model: got 'nope' \(allowed: " + " or ".join(PLANTS) + r"\)"):
        load(REDUCED_OPEN_LOOP, "plant.model=nope")


@pytest.mark.parametrize("model", sorted(PLANTS))
def test_plant_derivatives_have_the_state_shape(model):
    p, f = pack(model, P)
    x = np.array([0.004, 0.02, 2e6, 3e-5, 1e-3, 0.5])
    dx = integrator.derivatives(PLANTS[model], x, 0.7, p, f)
    assert dx.shape == (integrator.N_STATE,) and dx.dtype == np.float64
    assert np.isfinite(dx).all()
    assert dx[0] == x[1]  # x1' = x2 in every model
    out = np.zeros(4)
    PLANTS[model].outputs(x, p, f, out)
    assert np.isfinite(out).all()


@pytest.mark.parametrize("model", sorted(PLANTS))
def test_plant_rests_at_its_equilibrium(model):
    """Zero command from the equilibrium initial state: zero derivative, and the state does not
    move at all over 1 s (reduced: the origin; detailed: x1 = F_offset/k, held by stiction)."""
    p, f = pack(model, P)
    x0 = _x0(model)
    known = {"reduced": 0.0, "detailed": P.x_s + P.F_offset / P.k}
    assert x0[0] == known.get(model, x0[0]) and (x0[1:] == 0).all()
    dx = integrator.derivatives(PLANTS[model], x0, 0.0, p, f)
    assert np.array_equal(dx, np.zeros(integrator.N_STATE)), dx
    x = x0.copy()
    work = np.zeros((5, integrator.N_STATE))
    advance = integrator.for_plant(PLANTS[model]).advance
    for _ in range(1000):
        assert advance(x, 0.0, p, f, T, 10, work)
    assert np.array_equal(x, x0), x - x0


@pytest.mark.parametrize("model", sorted(PLANTS))
def test_plant_state_stays_finite_released_off_equilibrium(model):
    p, f = pack(model, P)
    x = _x0(model)
    x[0] += 0.03  # 30 mm off: beyond breakaway for the detailed plant (k*0.03 = 480 N > 225 N)
    work = np.zeros((5, integrator.N_STATE))
    advance = integrator.for_plant(PLANTS[model]).advance
    for _ in range(2000):
        assert advance(x, 0.0, p, f, T, 10, work)
    assert np.isfinite(x).all()
    assert abs(x[0]) < 0.031 and abs(x[2]) <= P.Ps * 1.01


@pytest.mark.parametrize("model", sorted(PLANTS))
def test_plant_integration_is_pure(model):
    """advance depends only on (x, u, p, f): the same call twice gives the same bits."""
    p, f = pack(model, P)
    advance = integrator.for_plant(PLANTS[model]).advance
    a = _x0(model)
    b = a.copy()
    wa, wb = np.zeros((5, 6)), np.full((5, 6), 123.0)  # scratch content must not matter
    for k in range(200):
        u = math.sin(0.05 * k)
        advance(a, u, p, f, T, 10, wa)
        advance(b, u, p, f, T, 10, wb)
    assert np.array_equal(a, b)


def test_detailed_stiction_holds_within_breakaway():
    p, f = pack("detailed", P)
    advance = integrator.for_plant(PLANTS["detailed"]).advance
    work = np.zeros((5, 6))
    inside = (P.F_offset + 200.0) / P.k  # F_ext = -200 N: within the 225 N breakaway
    x = np.array([inside, 0.0, 0.0, 0.0, 0.0, 0.0])
    for _ in range(500):
        advance(x, 0.0, p, f, T, 10, work)
    assert x[0] == inside and x[1] == 0.0
    outside = (P.F_offset + 260.0) / P.k  # -260 N: breaks away, the spring pulls it back
    x = np.array([outside, 0.0, 0.0, 0.0, 0.0, 0.0])
    for _ in range(500):
        advance(x, 0.0, p, f, T, 10, work)
    assert x[0] < outside - 1e-4


# ---------------------------------------------------------------- controllers


def _reference_for(quantity: str) -> dict:
    return {"voltage": {"amplitude": 1.0},
            "position": {"amplitude": 0.0075},
            "pressure": {"offset": 30e5, "amplitude": 8e5},
            "force": {"offset": 1013.0, "amplitude": 131.0}}[quantity] | {"quantity": quantity}


def controller_experiment(name: str, plant_model: str = "detailed"):
    """An ExperimentConfig that runs controller ``name``: its defaults if its Config can be built
    from them, else the first shipped config that uses it."""
    cls = REGISTRY[name]
    try:
        ctl = cls.Config(type=cls.name)
    except ValidationError:
        ctl = None
    if ctl is not None:
        raw = {"name": f"contract_{name}", "duration": 0.2, "plant": {"model": plant_model},
               "reference": {"kind": "sine", **_reference_for(cls.quantities[0])},
               "controller": ctl.model_dump(mode="json"), "metrics": {"settle_time": 0.0}}
        return validate_dict(raw, f"<contract {name}>")
    for path in SHIPPED_CONFIGS:
        cfg = load_config(path)
        if cfg.controller.type == name:
            return load_config(path, ["duration=0.2", "metrics.settle_time=0", f"plant.model={plant_model}"])
    pytest.fail(f"controller {name!r}: its Config cannot be built from defaults and no shipped config "
                f"in configs/ uses it; add a preset (configs/*.yaml with controller.type: {name})")


def _measurements(n: int) -> np.ndarray:
    """A smooth, plausible measurement stream y = [x1 m, PL Pa, xv m, v_true m/s]."""
    t = np.arange(n) * T
    w = 2 * np.pi
    return np.column_stack([
        -0.00176 + 0.004 * np.sin(w * t),
        30e5 + 5e5 * np.sin(w * t + 0.3),
        2e-5 * np.sin(w * t + 0.6),
        0.004 * w * np.cos(w * t),
    ])


def _drive(ctl, ex, n=200):
    ys = _measurements(n)
    r, r_dot = ex.reference_at(np.arange(n) * ex.cfg.T)
    ctl.init(ys[0].copy())
    us, outs = [], []
    for k in range(n):
        y = ys[k].copy()
        u = ctl.step(k, y, float(r[k]), float(r_dot[k]))
        assert np.array_equal(y, ys[k]), "step must not modify its measurement"
        us.append(u)
        outs.append(np.array(ctl.out, copy=True))
    return np.array(us), np.array(outs)


@pytest.fixture(params=sorted(REGISTRY))
def controller_name(request):
    return request.param


def test_controller_declares_itself(controller_name):
    cls = REGISTRY[controller_name]
    assert cls.name == controller_name
    assert cls.quantities and set(cls.quantities) <= {"voltage", "position", "pressure", "force"}
    assert cls._law is not Controller._law, "no control law"
    assert cls.Config.model_fields["type"].annotation.__args__ == (controller_name,)


def test_controller_config_rejects_unknown_keys(controller_name):
    cfg = controller_experiment(controller_name)
    raw = cfg.controller.model_dump(mode="json") | {"not_a_key": 1}
    with pytest.raises(ValidationError):
        REGISTRY[controller_name].Config.model_validate(raw)


def test_controller_step_returns_a_finite_float(controller_name):
    ex = runner.build(controller_experiment(controller_name))
    ctl = ex.controller
    us, outs = _drive(ctl, ex)
    assert all(isinstance(u, float) for u in us)
    assert np.isfinite(us).all()
    assert outs.shape == (len(us), len(ctl.signals))
    assert np.isfinite(outs).all(), [s[0] for s, ok in zip(ctl.signals, np.isfinite(outs).all(0)) if not ok]


def test_controller_signals_are_named_with_units(controller_name):
    ctl = runner.build(controller_experiment(controller_name)).controller
    names = [s[0] for s in ctl.signals]
    assert len(names) == len(set(names)), names
    for spec in ctl.signals:
        assert len(spec) == 3 and all(isinstance(x, str) for x in spec), spec
        assert spec[0].isidentifier(), spec
        assert spec[2], f"{spec[0]}: no description"
    clash = set(names) & ({s[0] for s in BACKEND_SIGNALS} | ENGINE_NAMES)
    assert not clash, f"controller signals clash with the run log: {clash}"


def test_controller_has_explicit_state(controller_name):
    """Run twice from the same start: identical output.  Two instances stepped in turn: the
    same as each alone (no module-level or class-level state shared between instances)."""
    cfg = controller_experiment(controller_name)
    ex1, ex2, ex3 = runner.build(cfg), runner.build(cfg), runner.build(cfg)
    u1, o1 = _drive(ex1.controller, ex1)
    u2, o2 = _drive(ex2.controller, ex2)
    assert np.array_equal(u1, u2) and np.array_equal(o1, o2)
    # interleaved: a second controller fed a different stream between the steps of the first
    ys = _measurements(200)
    a, b = ex3.controller, runner.build(cfg).controller
    a.init(ys[0].copy())
    b.init(ys[0][::-1].copy() * 0.5)
    ua = []
    r, r_dot = ex3.reference_at(np.arange(200) * cfg.T)
    for k in range(200):
        ua.append(a.step(k, ys[k].copy(), float(r[k]), float(r_dot[k])))
        b.step(k, ys[k].copy() * 0.5, -float(r[k]), 0.0)
    assert np.array_equal(np.array(ua), u1)


@pytest.mark.parametrize("plant_model", sorted(PLANTS))
def test_controller_runs_in_the_loop(controller_name, plant_model):
    cfg = controller_experiment(controller_name, plant_model)
    res = runner.simulate(cfg)
    assert res.status == "complete", res.reason
    assert len(set(res.names)) == len(res.names)
    assert np.isfinite(res.data).all()
    assert res.data.shape == (cfg.n_ticks, len(res.names))


# ---------------------------------------------------------------- estimators


@dataclass
class Filt:
    """An estimator as (state size, init(state, x0), step(state, x) -> y)."""

    n_state: int
    init: Callable
    step: Callable


_B, _A = est.butter_coefficients(3, 10.0, 1000.0)
_POLE, _GAIN = est.lpd_coefficients(70.0, T)


def _observer_filter(cfg: est.ObserverConfig) -> Filt:
    op, of = cfg.pack(T), cfg.flags()
    log = np.zeros((1, 3))

    def init(st, x0):
        est.observe_init(op, of, st, np.array([x0, 1e3 * x0, 1e-3 * x0, 0.0]))

    def step(st, x):
        z = np.zeros(est.N_Z)
        est.observe_step(op, of, st, np.array([x, 1e3 * x, 1e-3 * x, 0.0]), z, log, 0)
        return float(z[1] + z[2] + z[4])

    return Filt(est.N_OBS_STATE, init, step)


ESTIMATORS = {
    "lpd": Filt(2, est.lpd_init, lambda st, x: est.lpd_step(st, x, _POLE, _GAIN)),
    "median": Filt(1 + est.MEDIAN_LEN, est.median_init, est.median_step),
    "butterworth": Filt(6, lambda st, x0: est.iir_init(st, x0, _B, _A), lambda st, x: est.iir_step(st, x, _B, _A)),
    "observer_lpd_median": _observer_filter(est.ObserverConfig()),
    "observer_lpd_raw": _observer_filter(est.ObserverConfig(median=False)),
    "observer_filtered_pressure": _observer_filter(est.ObserverConfig(pressure_filter=True)),
}


@pytest.fixture(params=sorted(ESTIMATORS))
def estimator(request):
    return ESTIMATORS[request.param]


def _stream(n=300, seed=0):
    rng = np.random.default_rng(seed)
    return 0.01 * np.sin(np.arange(n) * 0.02) + 1e-4 * rng.standard_normal(n)


def test_estimator_output_is_finite(estimator):
    x = _stream()
    st = np.zeros(estimator.n_state)
    estimator.init(st, x[0])
    assert np.isfinite(st).all()
    ys = [estimator.step(st, v) for v in x]
    assert np.isfinite(ys).all() and np.isfinite(st).all()


def test_estimator_state_is_all_in_the_array(estimator):
    """Snapshot the state mid-stream and resume from the copy: the same outputs."""
    x = _stream()
    st = np.zeros(estimator.n_state)
    estimator.init(st, x[0])
    for v in x[:150]:
        estimator.step(st, v)
    snap = st.copy()
    a = [estimator.step(st, v) for v in x[150:]]
    st2 = np.full(estimator.n_state, np.nan)
    st2[:] = snap
    b = [estimator.step(st2, v) for v in x[150:]]
    assert np.array_equal(a, b)


def test_estimators_do_not_share_state(estimator):
    x = _stream()
    solo = np.zeros(estimator.n_state)
    estimator.init(solo, x[0])
    ref = [estimator.step(solo, v) for v in x]
    a, b = np.zeros(estimator.n_state), np.zeros(estimator.n_state)
    estimator.init(a, x[0])
    estimator.init(b, -x[0])
    out = []
    for v in x:
        out.append(estimator.step(a, v))
        estimator.step(b, -3 * v)
    assert np.array_equal(out, ref)


def test_estimator_bumpless_start(estimator):
    """A constant input gives a constant output from the first sample."""
    st = np.zeros(estimator.n_state)
    estimator.init(st, 0.0123)
    ys = np.array([estimator.step(st, 0.0123) for _ in range(30)])
    assert np.ptp(ys) <= 1e-10 * max(abs(ys[0]), 1.0), ys[:5]
