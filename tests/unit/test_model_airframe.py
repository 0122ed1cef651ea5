"""Airframe files: bundled and path loading, direct linear models, strict refusal of bad input."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fdi_service.airframes import bundled_airframe_path, load_airframe
from fdi_service.config import ConfigError
from fdi_service.model import load_model

DATA = Path(__file__).resolve().parents[1] / "data"
ZAGI = tomllib.loads(bundled_airframe_path("zagi").read_text())
EXAMPLE = tomllib.loads(bundled_airframe_path("example_direct").read_text())


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else repr(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)


def dump(doc: dict) -> str:
    """Minimal TOML writer for these files (scalars, arrays and one level of tables)."""
    lines = [f"{k} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for name, table in doc.items():
        if isinstance(table, dict):
            lines.append(f"\n[{name}]")
            lines += [f"{k} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def write(tmp_path: Path, doc: dict, name: str = "airframe.toml") -> Path:
    path = tmp_path / name
    path.write_text(dump(doc))
    return path


def copy(doc: dict) -> dict:
    return {k: dict(v) if isinstance(v, dict) else v for k, v in doc.items()}


def refused(tmp_path: Path, doc: dict) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_airframe(write(tmp_path, doc))
    return info.value


ALL_KEYS = [(t, k) for t, v in ZAGI.items() if isinstance(v, dict) for k in v]
ALL_KEYS += [(None, k) for k, v in ZAGI.items() if not isinstance(v, dict)]


# --- loading ---------------------------------------------------------------------------------


def test_bundled_name_and_path_give_the_same_model(tmp_path):
    by_name = load_model("zagi")
    by_path = load_model(bundled_airframe_path("zagi"))
    by_text_path = load_model(str(write(tmp_path, ZAGI)))
    for other in (by_path, by_text_path):
        np.testing.assert_array_equal(other.A, by_name.A)
        np.testing.assert_array_equal(other.B, by_name.B)
    assert by_name.name == "zagi"


def test_writer_round_trips_the_bundled_file(tmp_path):
    assert tomllib.loads(dump(ZAGI)) == ZAGI


def test_airframe_contract_fields():
    af = load_airframe()
    assert af.name == "zagi" and af.format == "physical"
    assert list(af.sensor_noise_std) == ["u", "w", "q", "theta", "h", "beta", "p", "r", "phi"]
    assert list(af.process_noise_std) == list(af.sensor_noise_std)
    assert all(v > 0 for v in af.sensor_noise_std.values())
    assert af.mavlink.pwm_per_rad == pytest.approx(500 / math.radians(30))
    assert af.mavlink.rudder_servo is None
    with pytest.raises(TypeError):
        af.sensor_noise_std["u"] = 1.0  # read-only mapping


def test_unknown_bundled_name_lists_the_known_ones():
    with pytest.raises(ConfigError) as info:
        load_airframe("zagii")
    assert info.value.key == "airframe" and "zagi" in info.value.allowed
    assert "./" not in info.value.allowed  # no file of that name here


def test_a_file_named_without_toml_is_not_read_as_a_name_but_said_how_to_give_it(
    tmp_path, monkeypatch
):
    (tmp_path / "myplane").write_text('format = "identified"\n')
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_airframe("myplane")
    assert "unknown bundled airframe" in info.value.allowed
    assert "give it as ./myplane" in info.value.allowed


def test_each_format_loads_through_the_registry_and_the_model_refuses_identified():
    from fdi_service.identification.airframe_file import IdentifiedAirframe
    from fdi_service.model.airframe import Airframe, load_model_airframe

    assert isinstance(load_airframe("carbonz"), IdentifiedAirframe)
    assert isinstance(load_airframe("example_direct"), Airframe)
    assert load_model_airframe("zagi").linear_model().A.shape == (9, 9)
    with pytest.raises(ConfigError, match="identified airframe"):
        load_model_airframe("carbonz")
    with pytest.raises(ConfigError, match="identified airframe"):
        load_model("carbonz")


def test_missing_path_and_bad_toml_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="cannot be read"):
        load_airframe(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("format = 'physical'\n[geometry\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_airframe(bad)


# --- strict validation of the physical format ------------------------------------------------


@pytest.mark.parametrize(("table", "key"), ALL_KEYS)
def test_every_missing_key_is_named(tmp_path, table, key):
    doc = copy(ZAGI)
    if table is None:
        del doc[key]
        full = key
    else:
        del doc[table][key]
        full = f"{table}.{key}"
    err = refused(tmp_path, doc)
    assert err.key == full
    assert "missing" in err.allowed


@pytest.mark.parametrize("table", [t for t, v in ZAGI.items() if isinstance(v, dict)])
def test_unknown_key_in_every_table_is_named(tmp_path, table):
    doc = copy(ZAGI)
    doc[table]["colour"] = 1.0
    err = refused(tmp_path, doc)
    assert err.key == f"{table}.colour" and "unknown key" in err.allowed


def test_missing_table_and_unknown_top_level_key(tmp_path):
    doc = copy(ZAGI)
    del doc["stall"]
    assert refused(tmp_path, doc).key == "stall"
    doc = copy(ZAGI)
    doc["extra"] = 1
    assert refused(tmp_path, doc).key == "extra"


@pytest.mark.parametrize(
    ("table", "key", "value", "phrase"),
    [
        ("mass_properties", "mass", -1.56, "> 0"),
        ("mass_properties", "Jx", 0.0, "> 0"),
        ("geometry", "S", "big", "number"),
        ("geometry", "b", True, "number"),
        ("environment", "rho", math.nan, "finite"),
        ("environment", "g", math.inf, "finite"),
        ("drag_polar", "e", 1.5, "(0, 1]"),
        ("stall", "alpha0", 2.0, "pi/2"),
        ("longitudinal", "C_La", -3.5, "> 0"),
        ("lateral", "C_lp", 1500.0, "<= 100"),
        ("mass_properties", "mass", 1e30, "<= 100000"),
        ("sensor_noise_std", "q", 1e300, "<= 1000"),
        ("trim", "dt", 1e300, "<= 10"),
        ("options", "rudder", "big", "'none'"),
        ("options", "dw_dq", "u0+zq", "'u0+Zq'"),
        ("trim", "airspeed", 0.0, "> 0"),
        ("trim", "dt", -0.1, "> 0"),
        ("limits", "throttle_max", 1.2, "<= 1"),
        ("limits", "throttle_min", -0.1, ">= 0"),
        ("sensor_noise_std", "theta", 0.0, "> 0"),
        ("process_noise_std", "h", -0.1, "> 0"),
        ("matrices", "G", "eye", "'identity'"),
        ("matrices", "H", [[1.0, 0.0]], "9"),
        ("matrices", "measurement_names", ["u"] * 9, "distinct"),
        ("mavlink", "elevon_left_servo", 0, "1..16"),
        ("mavlink", "rudder_servo", "yes", "1..16"),
        ("mavlink", "throttle_servo", 2.0, "integer"),
        ("mavlink", "elevon_throw_deg", 0.0, "> 0"),
        (None, "format", "nonlinear", "'physical'"),
    ],
)
def test_bad_values_are_refused_with_key_value_and_rule(tmp_path, table, key, value, phrase):
    doc = copy(ZAGI)
    (doc if table is None else doc[table])[key] = value
    err = refused(tmp_path, doc)
    assert err.key == (key if table is None else f"{table}.{key}")
    assert phrase in err.allowed
    assert str(tmp_path) in err.allowed  # names the file
    assert err.key in str(err)


@pytest.mark.parametrize(
    ("table", "key", "value", "names"),
    [
        ("mass_properties", "Jxz", 0.5, "mass_properties.Jx, Jz, Jxz"),
        ("mavlink", "throttle_servo", 1, "mavlink.elevon_left_servo, elevon_right_servo"),
        ("mavlink", "pwm_center_us", 2500.0, "mavlink.pwm_min_us, pwm_center_us, pwm_max_us"),
        ("mavlink", "throttle_pwm_max_us", 900.0, "mavlink.throttle_pwm_min_us, throttle_pwm"),
        ("limits", "throttle_min", 1.0, "limits.throttle_min, throttle_max"),
    ],
)
def test_broken_relations_name_every_key_involved(tmp_path, table, key, value, names):
    doc = copy(ZAGI)
    doc[table][key] = value
    err = refused(tmp_path, doc)
    assert err.key.startswith(names) and key in err.key
    assert "need" in err.allowed or "must" in err.allowed


def test_rank_deficient_measurement_matrix_is_refused(tmp_path):
    doc = copy(ZAGI)
    h = np.eye(9)
    h[8] = h[7]
    doc["matrices"]["H"] = h.tolist()
    assert refused(tmp_path, doc).key == "matrices.H"


def test_physical_file_with_non_identity_h(tmp_path):
    """Seven sensors (no AOA and sideslip vanes): H 7 x 9 selects rows, R follows the names."""
    doc = copy(ZAGI)
    keep = ["u", "q", "theta", "h", "p", "r", "phi"]
    names = doc["matrices"]["measurement_names"]
    doc["matrices"]["H"] = np.eye(9)[[names.index(k) for k in keep]].tolist()
    doc["matrices"]["measurement_names"] = keep
    doc["sensor_noise_std"] = {k: doc["sensor_noise_std"][k] for k in keep}
    model = load_model(write(tmp_path, doc))
    assert model.H.shape == (7, 9) and model.measurement_names == tuple(keep)
    np.testing.assert_allclose(
        np.sqrt(np.diag(model.R)), [ZAGI["sensor_noise_std"][k] for k in keep]
    )


def test_untrimmable_airspeed_is_refused_when_the_model_is_built(tmp_path):
    """ZAGI.md note 2: 10 m/s needs -31.8 deg elevator; 20 m/s runs out of thrust."""
    for airspeed, phrase in ((10.0, "-31.80 deg exceeds"), (20.0, "throttle")):
        doc = copy(ZAGI)
        doc["trim"]["airspeed"] = airspeed
        airframe = load_airframe(write(tmp_path, doc))
        with pytest.raises(ConfigError) as info:
            airframe.linear_model()
        assert info.value.key == "trim.airspeed" and phrase in info.value.allowed


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    where=st.sampled_from(ALL_KEYS),
    value=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(2**40), 2**40),
        st.booleans(),
        st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=8),
        st.lists(st.floats(-10, 10), max_size=3),
    ),
)
def test_any_replaced_value_loads_or_is_refused_naming_that_key(tmp_path, where, value):
    table, key = where
    doc = copy(ZAGI)
    (doc if table is None else doc[table])[key] = value
    try:
        load_airframe(write(tmp_path, doc))
    except ConfigError as err:
        full = key if table is None else f"{table}.{key}"
        # a broken relation (min < max, distinct servos, Jxz^2 < Jx Jz) names all its keys
        relation = err.key.startswith(f"{table}.") and key in err.key.split(".", 1)[1].split(", ")
        assert err.key == full or relation


# --- direct linear models --------------------------------------------------------------------


def test_bundled_direct_example_with_non_square_h():
    model = load_model("example_direct")
    assert model.A.shape == (4, 4) and model.B.shape == (4, 2) and model.H.shape == (5, 4)
    assert model.measurement_names == ("u", "w", "q", "theta", "theta_2")
    assert model.state_names == ("u", "w", "q", "theta")
    assert model.input_names == ("elevator", "throttle")
    assert model.trim.throttle == 0.716134 and model.dt == 0.1
    assert np.linalg.matrix_rank(model.H) == 4
    af = load_airframe("example_direct")
    assert af.sensor_noise_std["theta_2"] == pytest.approx(0.01)
    assert af.parameters is None
    with pytest.raises(ValueError, match="linear model directly"):
        af.stability_derivatives()


def test_direct_model_with_fewer_sensors_and_default_names():
    af = load_airframe(DATA / "direct_fewer_sensors.toml")
    model = af.linear_model()
    assert model.H.shape == (2, 3) and model.G.shape == (3, 1) and model.Q.shape == (1, 1)
    assert model.state_names == ("x1", "x2", "x3") and model.input_names == ("u1",)
    assert model.measurement_names == ("z1", "z2")
    assert dict(af.sensor_noise_std) == pytest.approx({"z1": 0.2, "z2": 0.3})
    assert dict(af.process_noise_std) == pytest.approx({"w1": 0.1})
    assert af.mavlink.rudder_servo == 4 and af.mavlink.pwm_min_us == 1100.0


def test_zagi_model_written_as_a_direct_file_loads_identically(tmp_path):
    """The direct format carries a full 9-state model (the filter sees no difference)."""
    m = load_model("zagi")
    doc = copy(EXAMPLE)
    doc["model"] = {
        "dt": m.dt,
        **{k: getattr(m, k).tolist() for k in ("A", "B", "G", "H", "Q", "R")},
    }
    doc["trim"] = {k: getattr(m.trim, k) for k in ("airspeed", "alpha", "elevator", "throttle")}
    direct = load_model(write(tmp_path, doc))
    for key in ("A", "B", "G", "H", "Q", "R"):
        np.testing.assert_array_equal(getattr(direct, key), getattr(m, key))
    assert direct.state_names == m.state_names and direct.input_names == m.input_names
    assert direct.trim == m.trim


@pytest.mark.parametrize(
    ("key", "value", "phrase"),
    [
        ("A", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], "square"),
        ("A", [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0]], "rectangular"),
        ("B", [[1.0], [1.0], [1.0]], "4 x"),
        ("H", [[1.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]], "rank"),
        ("Q", [[1.0, 0.5, 0, 0], [0.0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]], "symmetric"),
        ("Q", [[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]], "positive"),
        ("R", [[1.0]], "5 x 5"),
        ("dt", 0.0, "> 0"),
        ("state_names", ["u", "w"], "4 distinct"),
        ("G", "identity", "list of rows"),
    ],
)
def test_bad_direct_model_is_refused(tmp_path, key, value, phrase):
    doc = copy(EXAMPLE)
    doc["model"][key] = value
    err = refused(tmp_path, doc)
    assert err.key == f"model.{key}" and phrase in err.allowed


def test_direct_file_missing_matrix_and_unknown_trim_key(tmp_path):
    doc = copy(EXAMPLE)
    del doc["model"]["R"]
    assert refused(tmp_path, doc).key == "model.R"
    doc = copy(EXAMPLE)
    doc["trim"]["speed"] = 12.0
    assert refused(tmp_path, doc).key == "trim.speed"
    doc = copy(EXAMPLE)
    del doc["mavlink"]
    assert refused(tmp_path, doc).key == "mavlink"
