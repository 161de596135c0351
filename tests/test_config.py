"""The config language (library level): shipped presets, overrides, one-line errors that
name the key path, round trips.  The same errors through the CLI are in test_cli."""

from __future__ import annotations

import pytest

from conftest import CLOSED_LOOP_SINE, OPEN_LOOP_SINE, SHIPPED_CONFIGS, load
from hydrocli.config import ConfigError, from_yaml_text, load_config, parse_override
from hydrocli.params import NON_NEGATIVE, POSITIVE, PlantParams


def _error(path=OPEN_LOOP_SINE, *overrides) -> str:
    with pytest.raises(ConfigError) as ei:
        load(path, *overrides)
    msg = str(ei.value)
    assert "\n" not in msg, msg
    return msg


# ---------------------------------------------------------------- presets


def test_there_are_shipped_configs():
    names = {p.name for p in SHIPPED_CONFIGS}
    assert {"ch2_open_loop_sine.yaml", "ch2_open_loop_square.yaml", "ch2_closed_loop_sine.yaml",
            "ch2_closed_loop_square.yaml"} <= names


@pytest.mark.parametrize("path", SHIPPED_CONFIGS, ids=lambda p: p.name)
def test_shipped_config_loads(path):
    cfg = load_config(path)
    assert cfg.name == path.stem  # run ids carry the config name: keep them in step with the file
    assert cfg.n_ticks == round(cfg.duration * cfg.rate) >= 2


def test_ch2_open_loop_preset_is_model_md_section_6():
    cfg = load(OPEN_LOOP_SINE)
    assert cfg.plant.model == "detailed" and cfg.controller.type == "open_loop"
    assert cfg.reference.kind == "sine" and cfg.reference.amplitude == 1.0 and cfg.reference.frequency == 1.0
    assert cfg.rate == 1000.0 and cfg.substeps == 10 and cfg.T == 1e-3
    assert cfg.plant.parameters() == PlantParams()


def test_closed_loop_gain_is_one_over_the_lvdt_calibration():
    cfg = load(CLOSED_LOOP_SINE)
    assert cfg.controller.gains.Kp == pytest.approx(1 / 0.0075, rel=1e-8)
    assert cfg.reference.quantity == "position" and cfg.reference.amplitude == 0.0075


# ---------------------------------------------------------------- overrides


def test_overrides_are_typed_and_nested():
    cfg = load(OPEN_LOOP_SINE, "duration=2", "metrics.settle_time=0", "plant.params.k=20000",
               "++seed=3", "sensors.enabled=true", "plant.valve=first_order")
    assert cfg.duration == 2.0 and cfg.seed == 3 and cfg.sensors.enabled is True
    assert cfg.plant.parameters().k == 20000.0 and cfg.plant.valve == "first_order"
    assert cfg.n_ticks == 2000


def test_override_with_yaml_1_1_exponent_is_still_a_number():
    # PyYAML reads 1e-16 (no dot) as a string; pydantic must still take it as a float
    cfg = load(OPEN_LOOP_SINE, "plant.params.Ch=1e-16")
    assert cfg.plant.parameters().Ch == 1e-16


def test_parse_override():
    assert parse_override("plant.params.k=2e4") == (["plant", "params", "k"], "2e4")
    assert parse_override("+duration=5") == (["duration"], 5)
    assert parse_override("++duration=5") == (["duration"], 5)
    assert parse_override("~duration") == (["duration"], None)
    assert parse_override("name=a=b") == (["name"], "a=b")
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_override("duration")
    with pytest.raises(ConfigError, match="empty key"):
        parse_override("plant..k=1")


def test_overriding_one_field_of_a_sensor_channel_keeps_its_gain():
    """``sensors.load_pressure.noise=0.01`` must add noise to the default channel, not drop its
    calibration: today it fails with 'sensors.load_pressure.gain: required key is missing'."""
    cfg = load(OPEN_LOOP_SINE, "sensors.enabled=true", "sensors.load_pressure.noise=0.01")
    assert cfg.sensors.load_pressure.noise == 0.01
    assert cfg.sensors.load_pressure.gain == -1.5232e6
    cfg = load(OPEN_LOOP_SINE, "sensors.position.bits=16")
    assert cfg.sensors.position.gain == 0.0075 and cfg.sensors.position.bits == 16


# ---------------------------------------------------------------- errors name the key path


def test_unknown_top_level_key():
    msg = _error(OPEN_LOOP_SINE, "durration=3")
    assert "durration: unknown key 'durration'" in msg and "did you mean duration" in msg
    assert "allowed:" in msg


def test_unknown_nested_key_with_suggestion():
    msg = _error(CLOSED_LOOP_SINE, "controller.gains.Kpx=3")
    assert "controller.gains.Kpx" in msg and "did you mean Kp" in msg
    msg = _error(OPEN_LOOP_SINE, "plant.modell=reduced")
    assert "plant.modell" in msg and "did you mean model" in msg


def test_unknown_plant_parameter_names_its_full_key_path():
    msg = _error(OPEN_LOOP_SINE, "plant.params.kk=1")
    assert "did you mean k?" in msg
    assert "plant.params.kk" in msg, msg  # today: "plant.params: unknown parameter 'kk'"


@pytest.mark.parametrize("name", POSITIVE)
def test_non_positive_plant_parameter(name):
    msg = _error(OPEN_LOOP_SINE, f"plant.params.{name}=0")
    assert f"plant.params.{name}: must be > 0 [{PlantParams.unit(name)}]" in msg


@pytest.mark.parametrize("name", NON_NEGATIVE)
def test_negative_plant_parameter(name):
    from conftest import REDUCED_OPEN_LOOP
    from hydrocli.config import REDUCED_ONLY

    msg = _error(REDUCED_OPEN_LOOP if name in REDUCED_ONLY else OPEN_LOOP_SINE, f"plant.params.{name}=-1")
    assert f"plant.params.{name}: must be >= 0" in msg


def test_non_finite_plant_parameter():
    assert "plant.params.k: expected a finite number" in _error(OPEN_LOOP_SINE, "plant.params.k=.nan")


def test_boolean_is_not_a_plant_parameter():
    """PlantParams rejects booleans itself; the config layer must not turn `true` into 1 kg first."""
    msg = _error(OPEN_LOOP_SINE, "plant.params.m=true")
    assert "plant.params.m" in msg


@pytest.mark.parametrize("override, key, text", [
    ("duration=abc", "duration", "expected a number, got 'abc'"),
    ("duration=0", "duration", "must be > 0"),
    ("duration=-1", "duration", "must be > 0"),
    ("rate=0", "rate", "must be > 0"),
    ("substeps=0", "substeps", "must be >= 1"),
    ("substeps=2.5", "substeps", "expected an integer"),
    ("seed=-1", "seed", "must be >= 0"),
    ("controller.type=foo", "controller.type", "unknown controller 'foo' (allowed: "),
    ("plant.model=big", "plant.model", "got 'big' (allowed: reduced or detailed)"),
    ("reference.quantity=pressure", "reference.quantity", "open_loop tracks voltage"),
    ("duration=0.001", "duration", "need >= 2"),
    ("sensors.position.gain=0", "sensors.position.gain", "non-zero"),
    ("name=bad/name", "name", "letters, digits"),
])
def test_bad_values_name_their_key(override, key, text):
    msg = _error(OPEN_LOOP_SINE, override, "metrics.settle_time=0")
    assert f"{key}: " in msg and text in msg, msg


@pytest.mark.parametrize("override", ["duration=.inf", "rate=.inf"])
def test_infinite_duration_or_rate_is_a_config_error(override):
    """Today an OverflowError escapes from ExperimentConfig.n_ticks (int(round(inf)))."""
    with pytest.raises(ConfigError) as ei:
        load(OPEN_LOOP_SINE, override, "metrics.settle_time=0")
    assert override.split("=")[0] in str(ei.value)


def test_controller_type_error_lists_the_registry():
    from hydrocli.controllers import REGISTRY

    msg = _error(OPEN_LOOP_SINE, "controller.type=foo")
    for name in REGISTRY:
        assert name in msg


# ---------------------------------------------------------------- files


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "nope.yaml")


def test_malformed_yaml_gives_the_line(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("name: broken\nduration: 2\nplant:\n  model: [detailed\nseed: 1\n")
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}:") and "malformed YAML" in msg
    assert int(msg[len(str(p)) + 1:].split(":")[0]) in (4, 5)


def test_file_error_carries_the_line_number(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("name: bad\n"
                 "duration: 2\n"
                 "controller:\n"
                 "  type: position_p\n"
                 "  gains: {Kpx: 3}\n"
                 "reference: {quantity: position}\n")
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert str(ei.value).startswith(f"{p}:5: controller.gains.Kpx: unknown key")


def test_empty_file_and_non_mapping(tmp_path):
    p = tmp_path / "empty.yaml"
    p.write_text("")
    with pytest.raises(ConfigError, match="empty"):
        load_config(p)
    p.write_text("- a\n- b\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(p)


# ---------------------------------------------------------------- resolved config


@pytest.mark.parametrize("path", SHIPPED_CONFIGS, ids=lambda p: p.name)
def test_resolved_config_round_trips(path):
    cfg = load_config(path)
    again = from_yaml_text(cfg.resolved_yaml())
    assert again == cfg
    assert again.sha256() == cfg.sha256()


def test_sha_tracks_the_config():
    a = load(OPEN_LOOP_SINE)
    assert a.sha256() == load(OPEN_LOOP_SINE).sha256()
    assert a.sha256() != load(OPEN_LOOP_SINE, "plant.params.k=20000").sha256()
    assert len(a.sha256()) == 64
