"""The [ingest] configuration section as a validated dataclass."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from fdi_service.config import ConfigError, section_to_dataclass
from fdi_service.ingest.fields import QUANTITIES, SERVO_FIELDS, Source, parse_source


@dataclass(frozen=True)
class SourcesConfig:
    """Per physical quantity, the message fields that carry it, best first."""

    airspeed: tuple[str, ...] = (
        "VFR_HUD.airspeed",
        "ARSP.Airspeed",
        "airspeed_validated.true_airspeed_m_s",
        "airspeed.true_airspeed_m_s",
    )
    alpha: tuple[str, ...] = ("AOA_SSA.AOA", "AOA.AOA")
    beta: tuple[str, ...] = ("AOA_SSA.SSA", "AOA.SSA")
    roll: tuple[str, ...] = ("ATTITUDE.roll", "ATT.Roll", "vehicle_attitude.roll")
    pitch: tuple[str, ...] = ("ATTITUDE.pitch", "ATT.Pitch", "vehicle_attitude.pitch")
    p: tuple[str, ...] = (
        "HIGHRES_IMU.xgyro",
        "SCALED_IMU.xgyro",
        "SCALED_IMU2.xgyro",
        "ATTITUDE.rollspeed",
        "IMU.GyrX",
        "sensor_combined.gyro_rad[0]",
    )
    q: tuple[str, ...] = (
        "HIGHRES_IMU.ygyro",
        "SCALED_IMU.ygyro",
        "SCALED_IMU2.ygyro",
        "ATTITUDE.pitchspeed",
        "IMU.GyrY",
        "sensor_combined.gyro_rad[1]",
    )
    r: tuple[str, ...] = (
        "HIGHRES_IMU.zgyro",
        "SCALED_IMU.zgyro",
        "SCALED_IMU2.zgyro",
        "ATTITUDE.yawspeed",
        "IMU.GyrZ",
        "sensor_combined.gyro_rad[2]",
    )
    altitude: tuple[str, ...] = (
        "GLOBAL_POSITION_INT.alt",
        "VFR_HUD.alt",
        "BARO.Alt",
        "vehicle_local_position.alt",
    )
    controls: tuple[str, ...] = (
        "SERVO_OUTPUT_RAW",
        "ACTUATOR_OUTPUT_STATUS",
        "RCOU",
        "actuator_outputs",
    )


@dataclass(frozen=True)
class LimitsConfig:
    """Range [min, max] per quantity (SI); values outside are refused and counted.

    These reject what no working sensor can encode (garbage, unit errors), not implausible
    flight values: a biased pitch of 2 rad must reach the fault detector, not vanish here.
    """

    airspeed: tuple[float, ...] = (0.0, 150.0)
    alpha: tuple[float, ...] = (-math.pi / 2, math.pi / 2)
    beta: tuple[float, ...] = (-math.pi / 2, math.pi / 2)
    roll: tuple[float, ...] = (-math.pi, math.pi)
    pitch: tuple[float, ...] = (-math.pi, math.pi)
    p: tuple[float, ...] = (-35.0, 35.0)
    q: tuple[float, ...] = (-35.0, 35.0)
    r: tuple[float, ...] = (-35.0, 35.0)
    altitude: tuple[float, ...] = (-1000.0, 12000.0)
    pwm: tuple[float, ...] = (800.0, 2200.0)


@dataclass(frozen=True)
class IngestConfig:
    """Settings of the sample assembler; see the [ingest] section of default.toml."""

    system_id: int = 1
    component_id: int = 1
    stale_timeout_s: float = 1.0
    control_hold_s: float = 1.0
    reboot_backstep_s: float = 1.0
    max_gap_s: float = 2.0
    altitude_ref: str | float = "trim"
    raw_imu_gyro_scale: float = 1e-3
    gps_min_fix: int = 3
    profile: str = "auto"
    sources: SourcesConfig = field(default_factory=SourcesConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)

    @classmethod
    def from_config(cls, section: Mapping[str, Any] | None) -> IngestConfig:
        section = dict(section or {})
        profile = section.get("profile", "auto")
        table = section.pop("sources", {}) or {}
        if profile != "auto":  # a named autopilot profile replaces [ingest.sources]
            from fdi_service.logs.profiles import sources as profile_sources

            table = profile_sources(str(profile))
        sources = section_to_dataclass(SourcesConfig, table, "ingest.sources")
        limits = section_to_dataclass(
            LimitsConfig, section.pop("limits", {}) or {}, "ingest.limits"
        )
        # the nested tables are already dataclasses, so the generic check accepts them
        return section_to_dataclass(
            cls, {**section, "sources": sources, "limits": limits}, "ingest"
        )

    def validate(self) -> None:
        for key in ("system_id", "component_id"):
            value = getattr(self, key)
            if not 0 <= value <= 255:
                raise ConfigError(f"ingest.{key}", value, "must be 0 (any) or a MAVLink id 1..255")
        for key in ("stale_timeout_s", "control_hold_s", "reboot_backstep_s", "max_gap_s"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"ingest.{key}", value, "must be a positive number of seconds")
        if isinstance(self.altitude_ref, str) and self.altitude_ref not in ("trim", "first"):
            raise ConfigError(
                "ingest.altitude_ref", self.altitude_ref, "must be 'trim', 'first' or metres"
            )
        if not (math.isfinite(self.raw_imu_gyro_scale) and self.raw_imu_gyro_scale > 0):
            raise ConfigError(
                "ingest.raw_imu_gyro_scale", self.raw_imu_gyro_scale, "must be > 0 (rad/s per LSB)"
            )
        if not 0 <= self.gps_min_fix <= 8:
            raise ConfigError("ingest.gps_min_fix", self.gps_min_fix, "must be a GPS_FIX_TYPE 0..8")
        self.parsed_sources()  # raises for a bad source
        for message in self.sources.controls:
            if message not in SERVO_FIELDS:
                raise ConfigError(
                    "ingest.sources.controls", message, f"must be among {', '.join(SERVO_FIELDS)}"
                )
        for name in (*QUANTITIES, "pwm"):
            bounds = getattr(self.limits, name)
            if len(bounds) != 2 or not bounds[0] < bounds[1]:
                raise ConfigError(
                    f"ingest.limits.{name}", list(bounds), "must be [min, max], min < max"
                )

    def parsed_sources(self) -> dict[str, tuple[Source, ...]]:
        """Quantity -> its sources, parsed, in priority order."""
        parsed: dict[str, tuple[Source, ...]] = {}
        for name in QUANTITIES:
            texts = getattr(self.sources, name)
            items = []
            for text in texts:
                try:
                    items.append(parse_source(text, self.raw_imu_gyro_scale))
                except ValueError as exc:
                    raise ConfigError(f"ingest.sources.{name}", text, str(exc)) from exc
            parsed[name] = tuple(items)
        return parsed
