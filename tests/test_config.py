"""The config language (library level): shipped presets, overrides, one-line errors that
name the key path, round trips.  The same errors through the CLI are in test_cli."""

from __future__ import annotations

import re

import pytest

from conftest import CLOSED_LOOP_SINE, CONFIGS, OPEN_LOOP_SINE, SHIPPED_CONFIGS, load
from hydrocli.config import ConfigError, from_yaml_text, load_config, parse_override
from hydrocli.model.params import NON_NEGATIVE, POSITIVE, PlantParams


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
    assert parse_override("plant.params.k=2e4") == (["plant", "params", "k"], 20000.0)  # Hydra: a float
    assert parse_override("+duration=5") == (["duration"], 5)
    assert parse_override("++duration=5") == (["duration"], 5)
    assert parse_override("~duration") == (["duration"], None)
    assert parse_override("name=a\\=b") == (["name"], "a=b")
    assert parse_override("name='a=b'") == (["name"], "a=b")
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_override("duration")
    with pytest.raises(ConfigError, match="not Hydra's override grammar"):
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


def test_gains_on_an_open_loop_config_name_the_controller_types_that_have_them(tmp_path):
    text = OPEN_LOOP_SINE.read_text().replace("  type: open_loop\n", "  type: open_loop\n  gains: {k3: 500}\n")
    assert "gains:" in text
    (tmp_path / "c.yaml").write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(tmp_path / "c.yaml")
    assert str(e.value).endswith("controller.gains: unknown key 'gains' (allowed: type, velocity); gains belong to "
                                 "closed-loop controllers: set controller.type to one of adaptive_backstepping, "
                                 "backstepping, position_p"), str(e.value)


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
    assert "plant.params.k: expected a finite number" in _error(OPEN_LOOP_SINE, "plant.params.k=nan")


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


@pytest.mark.parametrize("override", ["duration=inf", "rate=inf"])
def test_infinite_duration_or_rate_is_a_config_error(override):
    """Today an OverflowError escapes from ExperimentConfig.n_ticks (int(round(inf)))."""
    with pytest.raises(ConfigError) as ei:
        load(OPEN_LOOP_SINE, override, "metrics.settle_time=0")
    assert override.split("=")[0] in str(ei.value)


def test_controller_type_error_lists_the_registry():
    from hydrocli.model.controllers import REGISTRY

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


# ---------------------------------------------------------------- Hydra's override grammar


REDUCED = OPEN_LOOP_SINE.parent / "reduced_backstepping.yaml"
CH4 = OPEN_LOOP_SINE.parent / "rig_ch4_pressure_tracking.yaml"


def test_plain_set_needs_an_existing_key():
    assert load(OPEN_LOOP_SINE, "seed=3").seed == 3  # exists as a default
    assert load(OPEN_LOOP_SINE, "plant.params.k=2e4").plant.parameters().k == 2e4  # a parameter of the set
    msg = _error(OPEN_LOOP_SINE, "plant.initial.position=0.01")
    assert "plant.initial is 'equilibrium', not a mapping" in msg and "++plant.initial.position" in msg


def test_plus_adds_only_a_missing_key():
    cfg = load(OPEN_LOOP_SINE, "+plant.initial.position=0.01")
    assert cfg.plant.initial.position == 0.01 and cfg.plant.initial.velocity == 0.0
    msg = _error(OPEN_LOOP_SINE, "+seed=3")
    assert "seed: already in the config (value 0); use seed=3 or ++seed=3" in msg


def test_plus_plus_sets_either_way():
    assert load(OPEN_LOOP_SINE, "++seed=3").seed == 3
    assert load(OPEN_LOOP_SINE, "++plant.initial.position=0.01").plant.initial.position == 0.01


def test_tilde_deletes_back_to_the_default():
    assert load(CLOSED_LOOP_SINE, "~controller.gains.Kp").controller.gains.Kp == pytest.approx(1 / 0.0075)
    assert load(OPEN_LOOP_SINE, "~plant.valve").plant.valve == "second_order"
    assert load(OPEN_LOOP_SINE, "~seed=0").seed == 0
    assert "is 0, not 5; nothing deleted" in _error(OPEN_LOOP_SINE, "~seed=5")
    assert "nothing to delete" in _error(OPEN_LOOP_SINE, "~sede")
    assert "required key is missing" in _error(OPEN_LOOP_SINE, "~name")


@pytest.mark.parametrize("text, problem", [
    ("duration", "not Hydra's override grammar (missing EQUAL at '<EOF>'); expected KEY=VALUE"),
    ("=5", "empty key"),
    ("a..b=1", "not Hydra's override grammar (token recognition error at: '.')"),
    ("+~a=1", "not Hydra's override grammar"),
    ("plant.params.k k=1", "not Hydra's override grammar (token recognition error at: ' ')"),
    ("duration=1,2", "a sweep (a,b,c) is for hydroservo sweep"),
    ("duration='range(1,3)'", "duration: "),  # quoted: a string, which the schema refuses
    ("duration=range(1,3)", "a sweep (range()) is for hydroservo sweep"),
    ("name=${oc.env:USER}", "interpolation ${...} is not supported"),
    ("plant@p.model=reduced", "a package (key@p.model) is not supported"),
])
def test_malformed_overrides(text, problem):
    assert problem in _error(OPEN_LOOP_SINE, text)


def test_switching_the_controller_takes_the_new_types_defaults():
    """ch4 is backstepping with a pressure filter and gains k3/k4; switching to
    adaptive keeps them and adds adaptation defaults; to open_loop drops what it lacks."""
    cfg = load(CH4, "controller.type=adaptive_backstepping")
    assert cfg.controller.type == "adaptive_backstepping" and cfg.controller.adaptation.gamma0 == 0.5
    assert cfg.controller.pressure_filter.enabled is True
    cfg = load(CH4, "reference.quantity=voltage", "controller.type=open_loop", "reference.offset=0",
               "reference.amplitude=1", "plant.initial=equilibrium")
    assert cfg.controller.type == "open_loop" and not hasattr(cfg.controller, "pressure_filter")
    # switches apply first, whatever the order, so keys of the new type can be set
    cfg = load(CLOSED_LOOP_SINE, "controller.gains.k3=300", "controller.type=backstepping",
               "reference.quantity=pressure", "reference.offset=3e6", "reference.amplitude=5e5")
    assert cfg.controller.gains.k3 == 300
    # a key the user sets explicitly that the new type lacks: one line naming it
    msg = _error(CLOSED_LOOP_SINE, "controller.gains.Kp=3", "controller.type=backstepping",
                 "reference.quantity=pressure", "reference.offset=3e6")
    assert "controller.gains.Kp: unknown key 'Kp'" in msg and "allowed: k3, k4, rho3_over_rho4" in msg


def test_switching_the_plant_model_drops_what_it_lacks():
    cfg = load(OPEN_LOOP_SINE, "plant.model=reduced")  # the file sets valve and spring for the detailed plant
    assert cfg.plant.model == "reduced" and cfg.plant.valve == "first_order"
    assert load(REDUCED, "plant.model=detailed").plant.model == "detailed"
    msg = _error(OPEN_LOOP_SINE, "plant.model=reduced", "plant.valve=second_order")
    assert "override 'plant.valve=second_order': plant.valve" in msg and "allowed: first_order" in msg


@pytest.mark.parametrize("path, override, key, text", [
    (OPEN_LOOP_SINE, "++controller.pressure_filter.enabled=true", "controller.pressure_filter",
     "unknown key 'pressure_filter' (allowed: type, velocity)"),
    (OPEN_LOOP_SINE, "plant.params.b=100", "plant.params.b", "no effect on the detailed model"),
    (REDUCED, "plant.params.Fs_pos=100", "plant.params.Fs_pos", "no effect on the reduced model"),
    (OPEN_LOOP_SINE, "++reference.frequency_end=3", "reference.frequency_end", "a sine reference does not use it"),
])
def test_options_a_part_ignores_are_refused(path, override, key, text):
    msg = _error(path, override)
    assert f"{key}: " in msg and text in msg, msg


def test_switching_the_reference_kind_drops_the_old_kinds_keys():
    cfg = load(OPEN_LOOP_SINE, "reference.kind=constant", "reference.offset=0.5")
    assert cfg.reference.kind == "constant" and "amplitude:" not in cfg.resolved_yaml().split("reference:")[1]


@pytest.mark.parametrize("override, key, text", [
    ("reference.frequency=1e308", "reference.frequency", "below half the loop rate (500 Hz)"),
    ("reference.frequency=600", "reference.frequency", "below half the loop rate"),
    ("++plant.initial.position=0.5", "plant.initial.position", "|position| <= x_max = 0.1 m"),
    ("++plant.initial.load_pressure=-2e7", "plant.initial.load_pressure", "<= Ps"),
    ("++plant.initial.valve_position=1", "plant.initial.valve_position", "xv_max"),
])
def test_values_that_validate_but_are_nonsense(override, key, text):
    msg = _error(OPEN_LOOP_SINE, override)
    assert f"{key}: " in msg and text in msg, msg


def test_position_reference_beyond_the_stroke():
    assert "beyond the plant's limit" in _error(CLOSED_LOOP_SINE, "reference.amplitude=0.5")


# ---------------------------------------------------------------- reference tables


def _table_cfg(tmp_path, csv_bytes: bytes, *extra):
    f = tmp_path / "ref.csv"
    f.write_bytes(csv_bytes)
    return load(OPEN_LOOP_SINE, "duration=1", "metrics.settle_time=0", "reference.kind=table",
                f"reference.file={f}", *extra)


def test_table_read_once_with_its_hash(tmp_path):
    import hashlib

    data = b"time,value\n0,0\n1,1\n"
    cfg = _table_cfg(tmp_path, data)
    assert cfg.table == ((0.0, 0.0), (1.0, 1.0)) and cfg.table_sha256 == hashlib.sha256(data).hexdigest()


def test_bom_without_a_header_keeps_the_first_row(tmp_path):
    cfg = _table_cfg(tmp_path, b"\xef\xbb\xbf0,0.5\n1,1\n")
    assert cfg.table[0] == (0.0, 0.5)


@pytest.mark.parametrize("data, text", [
    (b"0,0,9\n1,1,9\n", "3 columns; expected two"),
    (b"t,v,w\n0,0\n1,1\n", "the header has 3 columns"),
    (b"0,0\n1e-12,1\n1,1\n", "degenerate"),
    (b"0,0\n0,1\n1,1\n", "increase strictly"),
    (b"0,0\n1," + b"9" * 200000 + b"\n", "not a readable CSV table"),
    (b"0,0\n0.5,x\n1,1\n", "expected two numbers"),
    (b"\xff\xfe0,0\n", "not UTF-8"),
    (b"0,0\n", "at least two rows"),
])
def test_table_edge_cases(tmp_path, data, text):
    with pytest.raises(ConfigError) as ei:
        _table_cfg(tmp_path, data)
    msg = str(ei.value)
    assert "reference.file" in msg and text in msg and "\n" not in msg and len(msg) < 500, msg


def test_table_shorter_than_the_run(tmp_path):
    with pytest.raises(ConfigError, match=r"covers 0 .. 0.5 s but the run needs 0 .. 0.999 s.*reference.hold"):
        _table_cfg(tmp_path, b"0,0\n0.5,1\n")
    assert _table_cfg(tmp_path, b"0,0\n0.5,1\n", "++reference.hold=true").reference.hold is True


def test_table_file_override_is_relative_to_the_working_directory(tmp_path, monkeypatch):
    (tmp_path / "here.csv").write_text("0,0\n2,1\n")
    monkeypatch.chdir(tmp_path)
    cfg = load(OPEN_LOOP_SINE, "duration=1", "reference.kind=table", "reference.file=here.csv")
    assert cfg.reference.file == str(tmp_path / "here.csv")


def test_a_parameter_file_in_an_override_is_relative_to_the_working_directory_in_a_config_to_the_config(
        tmp_path, monkeypatch):
    """A path on the command line is the shell's (as ``reference.file`` is); a path in a config
    file is from the config's folder; a sweep's points read them the same way."""
    from hydrocli.sweep import spec as sspec

    (tmp_path / "sub").mkdir()
    (tmp_path / "here.yaml").write_text("plant:\n  params: {k: 21000}\n")
    (tmp_path / "sub" / "here.yaml").write_text("plant:\n  params: {k: 22000}\n")
    (tmp_path / "sub" / "c.yaml").write_text(OPEN_LOOP_SINE.read_text() + "\n")
    (tmp_path / "sub" / "f.yaml").write_text(OPEN_LOOP_SINE.read_text().replace("plant:", "plant:\n  params: {file: here.yaml}", 1))
    monkeypatch.chdir(tmp_path)
    on_line = load_config(tmp_path / "sub" / "c.yaml", ["plant.params={file: here.yaml}"])
    assert on_line.plant.parameters().k == 21000.0
    assert load_config(tmp_path / "sub" / "f.yaml").plant.parameters().k == 22000.0
    point = sspec.from_cli(tmp_path / "sub" / "c.yaml", ["plant.params={file: here.yaml}", "seed=1,2"]).point(0)
    assert point.cfg.plant.parameters().k == 21000.0
    with pytest.raises(ConfigError, match=re.escape(str(tmp_path / "nope.yaml"))):
        load_config(tmp_path / "sub" / "c.yaml", ["plant.params={file: nope.yaml}"])
    # a served rig's socket too: the commissioned config that stores it then finds the rig from anywhere
    daq = load_config(CONFIGS / "rig_ch6_force_tracking_1hz_daq.yaml", ["backend.address=unix:rig.sock"])
    assert daq.backend.address == f"unix:{tmp_path / 'rig.sock'}"


def test_a_parameter_file_is_also_a_dotted_override(tmp_path, monkeypatch):
    """``plant.params.file=F`` is ``plant.params={file: F}`` (keys beside it win, whichever
    comes first), and so is ``controller.model.file=F``; a sweep can sweep the file; a
    misspelt ``file`` is told so."""
    from hydrocli.sweep import spec as sspec

    (tmp_path / "a.yaml").write_text("plant:\n  params: {k: 21000, m: 30}\ncontroller:\n  model: {k: 19000}\n")
    (tmp_path / "b.yaml").write_text("plant:\n  params: {k: 23000}\n")
    monkeypatch.chdir(tmp_path)
    cfg = load_config(OPEN_LOOP_SINE, ["plant.params.file=a.yaml", "plant.params.m=25"])
    assert (cfg.plant.parameters().k, cfg.plant.parameters().m) == (21000.0, 25.0)
    first = load_config(OPEN_LOOP_SINE, ["plant.params.m=25", "plant.params.file=a.yaml"])
    assert first.plant.parameters().m == 25.0
    assert cfg.resolved() == load_config(OPEN_LOOP_SINE, ["plant.params={file: a.yaml, m: 25}"]).resolved()
    tracking = CONFIGS / "rig_ch4_pressure_tracking.yaml"
    assert load_config(tracking, ["controller.model.file=a.yaml"]).controller.model.k == 19000.0
    spec = sspec.from_cli(OPEN_LOOP_SINE, ["plant.params.file=a.yaml,b.yaml"])
    assert [spec.point(i).cfg.plant.parameters().k for i in range(2)] == [21000.0, 23000.0]
    with pytest.raises(ConfigError, match="unknown key 'fil'; did you mean file\\?"):
        load_config(OPEN_LOOP_SINE, ["plant.params.fil=a.yaml"])
    with pytest.raises(ConfigError, match="unknown key 'fil'; did you mean file\\?"):
        load_config(tracking, ["controller.model.fil=a.yaml"])
    with pytest.raises(ConfigError, match="plant.params.file: a setting the config has already, at its default; "
                                          "use plant.params.file=a.yaml or"):
        load_config(OPEN_LOOP_SINE, ["+plant.params.file=a.yaml"])


def test_table_file_in_a_config_is_relative_to_the_config(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "r.csv").write_text("0,0\n2,1\n")
    (tmp_path / "sub" / "c.yaml").write_text("name: c\nduration: 1\nreference: {kind: table, file: r.csv}\n")
    assert load_config(tmp_path / "sub" / "c.yaml").reference.file == str(tmp_path / "sub" / "r.csv")


# ---------------------------------------------------------------- hostile files and YAML


@pytest.mark.parametrize("text, problem", [
    ("? [a, b]\n: 1\nname: x\n", "a list as a key"),
    ("a: &a [*a]\nname: x\n", "recursive alias"),
    ("name: x\nd: " + "[" * 100 + "]" * 100 + "\n", "nested deeper than"),
    pytest.param("name: x\nd: " + "[" * 3000 + "]" * 3000 + "\n", "nested deeper than", marks=pytest.mark.slow),
    ("name: x\nseed: " + "9" * 5000 + "\n", "integer with 5000 digits"),
    ("a: &a [1,1,1,1,1,1,1,1,1,1]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a]\nc: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b,*b]\n"
     "d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c,*c]\ne: [*d,*d,*d,*d,*d,*d,*d,*d,*d,*d]\nname: x\n", "alias bomb"),
    ("1: x\nname: x\n", "key '1': keys must be names"),
    ("name: x\nname: y\n", "name: given twice"),
    ("name: x\nduration: !!python/object:os.system x\n", "malformed YAML"),
    ("name: " + "x" * 100000 + "\n", "at most 80"),
], ids=["complex-key", "recursive-alias", "deep-100", "deep-3000", "huge-int", "alias-bomb", "int-key",
        "duplicate", "python-tag", "long-name"])
def test_hostile_yaml_gives_one_short_line(tmp_path, text, problem):
    p = tmp_path / "h.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    msg = str(ei.value)
    assert problem in msg and "\n" not in msg and len(msg) <= 500, msg


def test_merge_keys_work(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("name: m\nplant:\n  params:\n    <<: {k: 20000, m: 30}\n    m: 25\n")
    cfg = load_config(p)
    assert cfg.plant.parameters().k == 20000 and cfg.plant.parameters().m == 25


@pytest.mark.parametrize("special", ["fifo", "/dev/zero", "dir", "big"])
def test_special_files_are_refused_before_reading(tmp_path, special):
    import os

    if special == "fifo":
        path = tmp_path / "f.yaml"
        os.mkfifo(path)
    elif special == "dir":
        path = tmp_path
    elif special == "big":
        path = tmp_path / "big.yaml"
        path.write_bytes(b"#" * (2 << 20))
    else:
        path = special
    with pytest.raises(ConfigError) as ei:
        load_config(path)  # must return at once (a FIFO would block a plain open())
    assert {"fifo": "is a FIFO, expected a config file (a regular file)",
            "/dev/zero": "is a device, expected a config file (a regular file)", "dir": "is a directory",
            "big": "larger than a config file may be"}[special] in str(ei.value)


def test_controller_model_errors_name_key_and_rule():
    assert _error(CH4, "controller.model.alpha=0").endswith("controller.model.alpha: must be > 0.0, got 0")
    msg = _error(CH4, "controller.model.alphax=1")
    assert "controller.model.alphax: unknown key 'alphax'; did you mean alpha?" in msg
    assert "ControllerModel" not in msg
    msg = _error(CH4, "controller.model=exakt")
    assert "controller.model: got 'exakt'; did you mean exact? (allowed: exact, or a mapping of alpha, beta" in msg
    assert "did you mean" not in _error(CH4, "controller.model=betta")  # (a mapping's key is no value)
    assert "plant.param_set: got 'thesis_rigg'; did you mean thesis_rig? (allowed: thesis_rig" in \
        _error(CH4, "plant.param_set=thesis_rigg")


def test_plant_parameters_are_shared_per_set_and_keep_their_sign():
    """parameters() is made once per distinct set and overrides (the same frozen object), and
    -0.0 and 0.0, which compare equal, stay apart."""
    import math

    a = load_config(OPEN_LOOP_SINE, ["plant.params.f_str=0.0"])
    b = load_config(OPEN_LOOP_SINE, ["plant.params.f_str=-0.0"])
    again = load_config(OPEN_LOOP_SINE, ["plant.params.f_str=0.0"])
    assert math.copysign(1, a.plant.parameters().f_str) == 1.0
    assert math.copysign(1, b.plant.parameters().f_str) == -1.0
    assert a.plant.parameters() is again.plant.parameters() is a.plant.parameters()
    assert load_config(OPEN_LOOP_SINE, ["plant.params.m=30"]).plant.parameters().m == 30.0


def test_another_estimator_drops_the_lpds_median_and_a_bad_one_is_named():
    """``estimator=observer`` on a config whose LPD has its median: the median goes with the LPD
    (a switch, as of a type); asked for with it, it is refused; a bad estimator is told its values."""
    tracking = CONFIGS / "rig_ch4_pressure_tracking.yaml"
    v = load_config(tracking, ["controller.velocity.estimator=observer"]).controller.velocity
    assert (v.estimator, v.median) == ("observer", False)
    assert load_config(tracking, ["controller.velocity.estimator=lpd"]).controller.velocity.median is True
    for order in (1, -1):  # (the override that asks for the median is named, whichever comes first)
        with pytest.raises(ConfigError) as err:
            load_config(tracking, ["controller.velocity.estimator=observer", "controller.velocity.median=true"][::order])
        assert str(err.value) == ("override 'controller.velocity.median=true': controller.velocity.median: applies "
                                  "to the lpd estimator only (estimator is 'observer'); remove it or set median: false")
    with pytest.raises(ConfigError, match=re.escape("got 'kalman' (allowed: lpd, observer or true)")):
        load_config(tracking, ["controller.velocity.estimator=kalman"])


@pytest.mark.parametrize("override, said", [
    ("reference.offset=300e5", "override 'reference.offset=300e5': reference.offset: with it, reference.amplitude: "
                               "the reference reaches 3.08e+07 Pa, beyond the plant's limit"),
    ("plant.params.Ps=2e6", "override 'plant.params.Ps=2e6': plant.params: with it, reference.amplitude:"),
    ("rate=1e9", "override 'rate=1e9': rate: with it, duration: 10 s at 1e+09 Hz is more than"),
    ("rate=1.5", "override 'rate=1.5': rate: with it, controller.pressure_filter.cutoff: must be below half"),
    ("reference.amplitude=300e5", "override 'reference.amplitude=300e5': reference.amplitude: the reference"),
])
def test_a_cross_check_an_override_fails_names_that_override(override, said):
    """A check that compares keys (the reference against Ps, a cutoff against the rate) names the
    override that was given, not the file's line of the key the check is about."""
    with pytest.raises(ConfigError) as exc:
        load_config(CH4, [override])
    assert str(exc.value).startswith(said), str(exc.value)
    assert "reaches" not in str(exc.value) or re.search(r"Ps = [0-9.e+]+ Pa\)$", str(exc.value))  # (its unit)
