"""Field mapping and unit conversion, one message kind at a time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _ingest_support import (
    CH,
    TRIM,
    aoa_ssa,
    assembler,
    attitude,
    dataflash,
    global_position,
    highres_imu,
    mapping,
    raw_imu,
    scaled_imu,
    servo,
    vfr_hud,
)

from fdi_service.config import ConfigError
from fdi_service.ingest import IngestConfig
from fdi_service.ingest.fields import servo_field, servo_value
from fdi_service.model.observables import Observables, measurement_from_observables


def one_step(messages, **ingest):
    """Feed messages stamped in step 10, then one message in step 11 to close it."""
    asm = assembler(**ingest)
    out = []
    for msg in messages:
        out += asm.feed(msg, 1.0)
    out += asm.feed(attitude(1100), 1.1)
    assert len(out) == 1 and out[0].index == 10
    return out[0], asm


def test_attitude_angles_go_through_the_observables_contract():
    sample, _ = one_step([attitude(1000, roll=0.1, pitch=0.2, p=0.01, q=0.02, r=0.03)])
    nan = math.nan
    expected = measurement_from_observables(
        Observables(nan, nan, nan, 0.1, 0.2, 0.01, 0.02, 0.03, nan), TRIM
    )
    assert sample.measurement[CH["theta"]] == pytest.approx(0.2 - TRIM.alpha - TRIM.theta)
    assert sample.measurement[CH["phi"]] == pytest.approx(0.1)
    np.testing.assert_allclose(sample.measurement, expected, equal_nan=True)


def test_scaled_imu_gyros_are_millirad_per_second():
    sample, _ = one_step([scaled_imu(1000, 100, -250, 40)])
    a0 = TRIM.alpha
    assert sample.measurement[CH["q"]] == pytest.approx(-0.25)
    assert sample.measurement[CH["p"]] == pytest.approx(0.1 * math.cos(a0) + 0.04 * math.sin(a0))
    assert sample.measurement[CH["r"]] == pytest.approx(-0.1 * math.sin(a0) + 0.04 * math.cos(a0))


def test_highres_imu_is_rad_per_second_and_preferred_over_attitude_rates():
    sample, _ = one_step([attitude(1000, q=9.0), highres_imu(1_000_000, 0.0, 0.3, 0.0)])
    assert sample.measurement[CH["q"]] == pytest.approx(0.3, abs=1e-6)


def test_raw_imu_uses_the_configured_scale():
    sources = {"q": ["RAW_IMU.ygyro"], "p": ["RAW_IMU.xgyro"], "r": ["RAW_IMU.zgyro"]}
    sample, _ = one_step([raw_imu(1_000_000, 0, 200, 0)], raw_imu_gyro_scale=2e-3, sources=sources)
    assert sample.measurement[CH["q"]] == pytest.approx(0.4)


def test_global_position_altitude_is_millimetres_against_the_trim_altitude():
    sample, _ = one_step([global_position(1000, alt_m=103.25)])
    assert sample.measurement[CH["h"]] == pytest.approx(3.25)


def test_airspeed_and_aoa_ssa_in_degrees_give_u_w_beta():
    sample, _ = one_step([aoa_ssa(1_000_000, 5.0, -2.0), vfr_hud(13.0)])
    alpha, beta = math.radians(5.0), math.radians(-2.0)
    assert sample.measurement[CH["beta"]] == pytest.approx(beta)
    u = 13.0 * math.cos(beta) * math.cos(alpha - TRIM.alpha) - TRIM.airspeed
    w = 13.0 * math.cos(beta) * math.sin(alpha - TRIM.alpha)
    assert sample.measurement[CH["u"]] == pytest.approx(u, rel=1e-6)
    assert sample.measurement[CH["w"]] == pytest.approx(w, rel=1e-6)


def test_u_and_w_are_missing_without_angle_of_attack():
    sample, _ = one_step([attitude(1000), vfr_hud(13.0)])
    assert {"u", "w", "beta"} <= set(sample.missing)


def test_servo_pwm_maps_through_the_airframe_calibration_to_perturbations():
    pwm = [1600, 1450, 1700]
    sample, _ = one_step([servo(1_000_000, pwm)])
    controls = mapping().controls_from_servo_pwm({1: 1600.0, 2: 1450.0, 3: 1700.0})
    np.testing.assert_allclose(sample.control, np.asarray(controls) - TRIM.inputs())
    per_rad = 500.0 / math.radians(30.0)
    assert sample.control[0] == pytest.approx((100 - 50) / 2 / per_rad - TRIM.elevator)
    assert sample.control[2] == pytest.approx((100 + 50) / 2 / per_rad)
    assert sample.control[1] == pytest.approx(0.7 - TRIM.throttle)


def test_dataflash_names_and_units():
    messages = [
        dataflash("ATT", TimeUS=1_000_000, Roll=10.0, Pitch=-5.0),
        dataflash("IMU", TimeUS=1_000_100, GyrX=0.0, GyrY=0.25, GyrZ=0.0, I=0),
        dataflash("BARO", TimeUS=1_000_200, Alt=104.0),
        dataflash("ARSP", TimeUS=1_000_300, Airspeed=12.5),
        dataflash("AOA", TimeUS=1_000_400, AOA=3.0, SSA=1.0),
        dataflash("RCOU", TimeUS=1_000_500, C1=1500, C2=1500, C3=1400, C4=1500),
    ]
    asm = assembler()
    out = []
    for msg in messages:
        out += asm.feed(msg, 1.0)
    out += asm.feed(dataflash("ATT", TimeUS=1_100_000, Roll=0.0, Pitch=0.0), 1.1)
    (sample,) = out
    z = sample.measurement
    assert z[CH["phi"]] == pytest.approx(math.radians(10.0))
    assert z[CH["theta"]] == pytest.approx(math.radians(-5.0) - TRIM.alpha)
    assert z[CH["q"]] == pytest.approx(0.25)
    assert z[CH["h"]] == pytest.approx(4.0)
    assert z[CH["beta"]] == pytest.approx(math.radians(1.0))
    assert sample.missing == ()
    assert sample.control[1] == pytest.approx(0.4 - TRIM.throttle)


def test_explicit_factor_for_a_source_outside_the_table():
    sources = {"pitch": ["ATTITUDE.pitch*2.0"]}
    sample, _ = one_step([attitude(1000, pitch=0.1)], sources=sources)
    assert sample.measurement[CH["theta"]] == pytest.approx(0.2 - TRIM.alpha)


@pytest.mark.parametrize(
    ("section", "key"),
    [
        ({"sources": {"q": ["NOPE.x"]}}, "ingest.sources.q"),
        ({"sources": {"q": ["ATTITUDE"]}}, "ingest.sources.q"),
        ({"sources": {"controls": ["RC_CHANNELS"]}}, "ingest.sources.controls"),
        ({"stale_timeout_s": -1.0}, "ingest.stale_timeout_s"),
        ({"system_id": 300}, "ingest.system_id"),
        ({"altitude_ref": "sea"}, "ingest.altitude_ref"),
        ({"limits": {"q": [1.0, -1.0]}}, "ingest.limits.q"),
        ({"bogus": 1}, "ingest.bogus"),
    ],
)
def test_bad_ingest_config_is_refused_naming_the_key(section, key):
    with pytest.raises(ConfigError) as info:
        IngestConfig.from_config(section)
    assert info.value.key == key


def test_default_toml_ingest_section_validates_and_matches_the_dataclass():
    from fdi_service.config import default_config
    from fdi_service.ingest import LimitsConfig, SourcesConfig

    config = IngestConfig.from_config(default_config()["ingest"])
    assert config.sources == SourcesConfig()
    for name, bounds in vars(LimitsConfig()).items():
        assert getattr(config.limits, name) == pytest.approx(bounds, rel=1e-6)
    assert config.stale_timeout_s == 1.0 and config.altitude_ref == "trim"


class _ActuatorStatus:
    def __init__(self) -> None:
        self.actuator = [1100.0, 1500.0, 1900.0]


def test_servo_numbers_index_an_array_field_from_zero() -> None:
    assert servo_field("ACTUATOR_OUTPUT_STATUS", 1) == "actuator[0]"
    assert servo_field("SERVO_OUTPUT_RAW", 1) == "servo1_raw"
    assert servo_value(_ActuatorStatus(), "ACTUATOR_OUTPUT_STATUS", 3) == 1900.0
    assert servo_value(_ActuatorStatus(), "ACTUATOR_OUTPUT_STATUS", 4) is None
