"""The part contract, by name: every registered part's vectors are declared layouts (plants,
controllers, the observer, the sim backend), packed by name with a completeness check, and the
kernels' flags are integers, not floats compared with 0.5."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import SHIPPED_CONFIGS, load
from hydrocli.run import runner  # (first: hydrocli.config and the controllers import each other)
from hydrocli.backends import sim
from hydrocli.model import estimators as est
from hydrocli.model import sensors
from hydrocli.model.controllers import REGISTRY
from hydrocli.model.layout import layout, pack, pack_flags, segments, unpack
from hydrocli.model.params import PlantParams
from hydrocli.model.plants import PLANTS, integrator
from hydrocli.model.plants.state import N_STATE, OUT, X

P = PlantParams()


def _refused(lay, good: dict, packer) -> None:
    """A missing and an unknown name are both refused, each named in the error."""
    name = lay._fields[0]
    missing = {k: v for k, v in good.items() if k != name}
    with pytest.raises(ValueError, match=f"missing \\['{name}'\\]"):
        packer(lay, missing)
    with pytest.raises(ValueError, match="unknown \\['no_such_name'\\]"):
        packer(lay, {**good, "no_such_name": good[name]})


def test_pack_refuses_a_missing_an_unknown_or_a_float_flag():
    L = layout("L", ("a", "b"))
    _refused(L, {"a": 1.0, "b": 2.0}, pack)
    _refused(L, {"a": True, "b": 0}, pack_flags)
    with pytest.raises(TypeError, match="L.a"):
        pack_flags(L, {"a": 0.7, "b": True})
    with pytest.raises(ValueError, match="duplicate"):
        layout("D", ("a", "a"))
    S = segments("S", (("ring", 3), ("y", 1)))
    assert (S.ring, S.ring_end, S.y, S.y_end, S.size) == (0, 3, 3, 4, 4)


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_every_plant_packs_by_name_and_round_trips(name):
    plant = PLANTS[name]
    assert set(plant.P._fields) <= set(PlantParams.names())  # every parameter is a PlantParams field
    p, f = plant.pack(P.replace(m=31.0, tau=2e-3), "first_order", "contact")
    assert p.dtype == np.float64 and p.shape == (len(plant.P),)
    assert f.dtype == np.int64 and f.shape == (len(plant.F),)
    back = unpack(plant.P, p)
    assert back["m"] == 31.0 and back["tau"] == 2e-3
    assert all(back[n] == getattr(P.replace(m=31.0, tau=2e-3), n) for n in plant.P._fields)
    assert np.array_equal(pack(plant.P, back), p)
    if len(plant.F):
        assert np.array_equal(pack_flags(plant.F, unpack(plant.F, f)), f)
        _refused(plant.F, unpack(plant.F, f), pack_flags)
    _refused(plant.P, back, pack)
    # the plant contract: the same kernels in every plant module, and its integrator made from them
    assert all(callable(getattr(plant, k, None)) for k in integrator.KERNELS)
    assert integrator.for_plant(plant).plant is plant


def test_detailed_flags_name_the_options():
    d = PLANTS["detailed"]
    assert unpack(d.F, d.pack(P)[1]) == {"second_order_valve": 1, "contact_spring": 0}
    assert unpack(d.F, d.pack(P, "first_order", "contact")[1]) == {"second_order_valve": 0, "contact_spring": 1}


def test_a_module_without_the_plant_kernels_is_no_plant():
    with pytest.raises(TypeError, match="lacks the kernels"):
        integrator.for_plant(sensors)


def test_shared_layouts_match_their_signal_names():
    assert len(X) == N_STATE == 6 and len(OUT) == 4
    assert Y_NAMES == sensors.CHANNELS
    assert sim.ROW._fields == tuple(s[0] for s in sim.SIGNALS)
    assert est.OL._fields == tuple(s[0] for s in est.Observer.signals)
    assert est.OS.size == est.N_OBS_STATE


Y_NAMES = sensors.Y._fields


def _controllers():
    """(preset, controller) for one shipped preset of every registered controller type."""
    seen = {}
    for path in SHIPPED_CONFIGS:
        cfg = load(path)
        seen.setdefault(cfg.controller.type, cfg)
    return seen


CONTROLLERS = _controllers()


def test_every_registered_controller_has_a_preset():
    assert set(CONTROLLERS) == set(REGISTRY)


@pytest.mark.parametrize("kind", sorted(REGISTRY))
def test_every_controller_packs_by_name_and_round_trips(kind):
    cfg = CONTROLLERS[kind]
    ex = runner.build(cfg)
    c, b = ex.controller, ex.backend
    ob = c.observer
    assert ob.params.shape == (len(est.OP),) and ob.flags.dtype == np.int64 and ob.flags.shape == (len(est.OF),)
    assert ob.state.shape == (est.OS.size,) and ob.z.shape == (len(est.Z),)
    assert np.array_equal(pack(est.OP, unpack(est.OP, ob.params)), ob.params)
    assert np.array_equal(pack_flags(est.OF, unpack(est.OF, ob.flags)), ob.flags)
    _refused(est.OP, unpack(est.OP, ob.params), pack)
    _refused(est.OF, unpack(est.OF, ob.flags), pack_flags)
    if hasattr(c, "flags"):  # backstepping: its own parameter and flag layouts
        from hydrocli.model.controllers.backstepping import BF, BS

        assert c.params.shape == (len(BS),) and c.flags.dtype == np.int64 and c.flags.shape == (len(BF),)
        assert np.array_equal(pack(BS, unpack(BS, c.params)), c.params)
        assert np.array_equal(pack_flags(BF, unpack(BF, c.flags)), c.flags)
        _refused(BF, unpack(BF, c.flags), pack_flags)
    # the sim backend: the plant module's own layouts, its bounds by name
    plant = PLANTS[cfg.plant.model]
    assert b.plant is plant and b.p.shape == (len(plant.P),) and b.f.shape == (len(plant.F),)
    assert unpack(sim.BOUNDS, b.bounds)["x1"] == b.bounds[sim.BOUNDS.x1]
