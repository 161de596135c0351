"""Continuous controller timing (MODEL.md §5 "Controller timing"), the operating-point start,
the chapter parameter sets and ``base:`` presets."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONFIGS

from hydrocli.config import ConfigError, load_config
from hydrocli.model.params import PARAM_SETS, PlantParams
from hydrocli.model.plants import PLANTS, integrator, pack
from hydrocli.model.plants.operating_point import operating_point
from hydrocli.run.runner import simulate

REDUCED = CONFIGS / "reduced_backstepping.yaml"
BASE = ["duration=1", "metrics.settle_time=0", "controller.velocity.median=false"]


def _d(path, *ov):
    return simulate(load_config(path, list(ov))).as_dict()


@pytest.mark.slow
def test_sampled_loop_converges_to_continuous_timing_as_T_goes_to_zero():
    """On the reduced model the sampled law (ZOH, discrete LPD of x4d) approaches the
    continuous law as T -> 0, at first order in T (measured: 3.8e5, 1.1e5, 2.8e4 Pa)."""
    ref = _d(REDUCED, *BASE, "controller.timing=continuous", "substeps=20")
    errs = []
    for rate, n in ((1000, 10), (4000, 3), (16000, 1)):
        d = _d(REDUCED, *BASE, f"rate={rate}", f"substeps={n}")
        step = rate // 1000
        errs.append(np.max(np.abs(d["load_pressure"][::step] - ref["load_pressure"])))
    assert errs[0] > 3.0 * errs[1] > 9.0 * errs[2]
    assert errs[2] < 0.05 * 8e5  # within 5 % of the amplitude at T = 62.5 us


def test_continuous_timing_converges_in_its_substep():
    a = _d(REDUCED, *BASE, "controller.timing=continuous", "substeps=20")
    b = _d(REDUCED, *BASE, "controller.timing=continuous", "substeps=10")
    assert np.max(np.abs(a["load_pressure"] - b["load_pressure"])) < 1e-3 * 8e5


def test_continuous_log_is_the_same_law_at_t_k():
    cfg = load_config(CONFIGS / "sim_ch6_force_tracking_1hz.yaml", ["duration=1", "metrics.settle_time=0"])
    d = simulate(cfg).as_dict()
    u = d["u_term_x4_tau"] + d["u_term_x4d_dot"] + d["u_term_k4e4"] + d["u_term_cross"]
    free = np.abs(u) < cfg.command_limit
    assert free.all()
    np.testing.assert_allclose(d["command"], u, rtol=1e-12, atol=1e-12)
    A = cfg.controller.model.A
    np.testing.assert_allclose(d["e3"], (d["force_estimate"] - d["reference"]) / A, rtol=1e-9, atol=1e-6)
    # bumpless start: x4d' starts at 0, the LPD velocity at rest, the filtered pressure in steady state
    assert d["valve_desired_rate"][0] == 0.0 and d["velocity_estimate"][0] == 0.0
    assert d["pressure_estimate"][0] == pytest.approx(d["load_pressure"][0], rel=1e-9)
    # gamma_hat is integrated with the plant: it moves between the ticks, not by Euler steps
    g = d["gamma_hat"] / cfg.controller.model.gamma
    assert g[0] == pytest.approx(1.38) and np.all(np.isfinite(g))


@pytest.mark.parametrize("override, message", [
    ("sensors.enabled=true", "sensors do not apply with controller.timing: continuous"),
    ("controller.velocity.median=true", "the 3-tap median is a sampled filter"),
    ("controller.supervisor.enabled=true", "the pre-phase is a sampled-loop"),
])
def test_continuous_timing_refuses_what_it_would_ignore(override, message):
    with pytest.raises(ConfigError, match=message):
        cfg = load_config(CONFIGS / "sim_ch6_force_tracking_1hz.yaml", [override])
        simulate(cfg)


def test_operating_point_is_an_equilibrium_of_the_plant():
    P = PARAM_SETS["thesis_ch6_sim"]
    x0 = operating_point(P, "detailed", "force", 1013.0)
    assert x0[0] == pytest.approx(1013.0 / P.k)              # F_est = k*x1 = 1013 N
    assert P.A * x0[2] == pytest.approx(P.k * x0[0] - P.F_offset)
    dx = integrator.derivatives(PLANTS["detailed"], x0, x0[5], *pack("detailed", P))
    assert abs(dx[1]) < 1e-9 and abs(dx[2]) < 1e-3 * x0[2] and abs(dx[4]) < 1e-9
    x4 = operating_point(PlantParams(), "detailed", "pressure", 30e5)
    assert x4[2] == 30e5
    with pytest.raises(ValueError, match="voltage"):
        operating_point(P, "detailed", "voltage", 1.0)


def test_sim_presets_start_at_rest_at_the_operating_point():
    d = _d(CONFIGS / "sim_ch4_pressure_tracking.yaml", "duration=0.05", "metrics.settle_time=0")
    assert d["load_pressure_true"][0] == 30e5
    assert np.abs(d["velocity_true"][0]) == 0.0


def test_operating_point_needs_a_tracked_quantity():
    with pytest.raises(ConfigError, match="plant.initial: the operating point is defined for"):
        load_config(CONFIGS / "ch2_open_loop_sine.yaml", ["plant.initial=operating_point"])


def test_chapter_friction_sets_and_overrides_on_top():
    ch4, ch6 = PARAM_SETS["thesis_ch4_sim"], PARAM_SETS["thesis_ch6_sim"]
    assert (ch4.Fk_pos, ch4.Fk_neg, ch4.f_str, ch4.v_str, ch4.v_stick) == (200.0, 200.0, -1144.0, 0.14, 0.01)
    assert (ch6.Fk_pos, ch6.Fk_neg, ch6.f_str, ch6.v_str, ch6.v_stick) == (240.0, 220.0, -1200.0, 0.12, 0.01)
    assert ch4.Fs_pos == ch6.Fs_pos == PlantParams().Fs_pos == 225.0
    cfg = load_config(CONFIGS / "sim_ch4_pressure_tracking.yaml", ["plant.params.Fk_pos=210"])
    P = cfg.plant.parameters()
    assert P.Fk_pos == 210.0 and P.f_str == -1144.0


# ---------------------------------------------------------------- base: presets


def test_base_merges_the_other_file_under_this_one(tmp_path):
    full = load_config(CONFIGS / "sim_ch4_pressure_tracking.yaml", ["controller.gains.k3=2000", "name=sim_ch4_k3_2000",
                       "description='ch. 4 SIMULINK pressure tracking with k3 = 2000 (thesis Figs. 4.18-4.19, reported unstable)'"])
    variant = load_config(CONFIGS / "sim_ch4_k3_2000.yaml")
    assert variant == full
    # nested mappings merge key by key: k4 and rho3/rho4 come from the base
    assert variant.controller.gains.k4 == 1000.0 and variant.controller.velocity.estimator == "true"


def test_base_errors(tmp_path):
    (tmp_path / "a.yaml").write_text("base: b.yaml\nname: a\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\nname: b\n")
    with pytest.raises(ConfigError, match="cycle of base files"):
        load_config(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("base: missing.yaml\nname: c\n")
    with pytest.raises(ConfigError) as err:  # (the file that names it first: the one to fix)
        load_config(tmp_path / "c.yaml")
    assert str(err.value) == (f"{tmp_path / 'c.yaml'}: base: missing.yaml: no such config file (looked for "
                              f"{(tmp_path / 'missing.yaml').resolve()}, the path from that file's folder)")
    (tmp_path / "bad.yaml").write_text("a: [1\n")
    (tmp_path / "f.yaml").write_text("base: bad.yaml\nname: f\n")
    with pytest.raises(ConfigError, match=r"f\.yaml: base: bad\.yaml:2: malformed YAML"):
        load_config(tmp_path / "f.yaml")
    (tmp_path / "d.yaml").write_text("base: 3\nname: d\n")
    with pytest.raises(ConfigError, match="base: expected the path of another config file"):
        load_config(tmp_path / "d.yaml")
    (tmp_path / "e.yaml").write_text(f"base: {CONFIGS / 'ch2_open_loop_sine.yaml'}\nname: e\nduration: 2\n")
    cfg = load_config(tmp_path / "e.yaml", ["duration=3"])
    assert (cfg.name, cfg.duration, cfg.reference.amplitude) == ("e", 3.0, 1.0)  # override > file > base


def test_a_base_reads_its_files_from_its_own_folder_and_may_be_a_presets_name(tmp_path):
    """A base that names a parameter file or a table by a relative path is reusable from any folder:
    the paths are from the base's folder (as when it is loaded itself); the child's own paths
    stay from the child's folder; ``base:`` also takes a preset's name."""
    (tmp_path / "fit").mkdir()
    (tmp_path / "exp").mkdir()
    (tmp_path / "fit" / "params.yaml").write_text("plant:\n  params: {k: 21000}\n")
    (tmp_path / "fit" / "base.yaml").write_text(f"base: {CONFIGS / 'ch2_open_loop_sine.yaml'}\n"
                                                 "plant:\n  params: {file: params.yaml}\n")
    (tmp_path / "exp" / "child.yaml").write_text("base: ../fit/base.yaml\nname: child\nduration: 1\n")
    assert load_config(tmp_path / "exp" / "child.yaml").plant.parameters().k == 21000.0
    assert load_config(tmp_path / "fit" / "base.yaml").plant.parameters().k == 21000.0
    (tmp_path / "exp" / "params.yaml").write_text("plant:\n  params: {k: 23000}\n")
    (tmp_path / "exp" / "own.yaml").write_text("base: ../fit/base.yaml\nname: own\nduration: 1\n"
                                               "plant:\n  params: {file: params.yaml}\n")
    assert load_config(tmp_path / "exp" / "own.yaml").plant.parameters().k == 23000.0  # (the child's, from its folder)
    (tmp_path / "exp" / "preset.yaml").write_text("base: ch2_open_loop_sine\nname: preset\nduration: 2\n")
    cfg = load_config(tmp_path / "exp" / "preset.yaml")
    assert (cfg.name, cfg.duration, cfg.reference.amplitude) == ("preset", 2.0, 1.0)


def _resolved_again(cfg):
    """The config `validate --resolved` prints for cfg, read back."""
    import yaml

    from hydrocli.config import validate_dict

    return validate_dict(yaml.safe_load(cfg.resolved_yaml()))


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.stem)
def test_the_resolved_config_of_every_preset_builds(path):
    """What `validate --resolved` prints must run again (defaults such as the friction
    feed-forward's 'on unless force_feedback: estimate' survive the round trip): the same
    config, the same feed-forward gain in the built controller and, on the sim backend, the
    same rows bit for bit (both runs on this machine)."""
    from hydrocli.model.controllers.backstepping import BF
    from hydrocli.run.runner import build

    cfg = load_config(path, ["duration=0.02", "metrics.settle_time=0"])
    again = _resolved_again(cfg)
    assert again == cfg
    built, built_again = build(cfg), build(again)
    ff = getattr(cfg.controller, "friction_feedforward", None)
    if ff is not None:
        assert built_again.controller.flags[BF.ff] == built.controller.flags[BF.ff]
        if ff.enabled is None:  # the default: off with force_feedback: estimate, on otherwise
            on = cfg.controller.force_feedback != "estimate"
            assert built_again.controller.flags[BF.ff] == on
    if cfg.backend.type == "sim":  # (a rig's rows depend on its clock)
        a, b = simulate(cfg), simulate(again)
        assert (a.status, a.data.shape) == (b.status, b.data.shape) == ("complete", (20, len(a.names)))
        assert np.array_equal(a.data, b.data, equal_nan=True)


def test_the_resolved_friction_feedforward_default_follows_force_feedback():
    """The default (null) is written as null, so the round trip keeps it a default: off with
    force_feedback: estimate (F_est is the force after friction), on with pressure."""
    from hydrocli.model.controllers.backstepping import BF
    from hydrocli.run.runner import build

    path = CONFIGS / "rig_ch6_force_tracking_1hz.yaml"
    for feedback, on in (("estimate", False), ("pressure", True)):
        cfg = load_config(path, ["duration=0.02", f"controller.force_feedback={feedback}"])
        assert cfg.controller.friction_feedforward.enabled is None
        again = _resolved_again(cfg)
        assert again.controller.friction_feedforward.enabled is None
        assert build(again).controller.flags[BF.ff] == on, feedback
