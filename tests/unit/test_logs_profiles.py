"""Autopilot profiles: chosen by HEARTBEAT autopilot or log format, or named in the config."""

from __future__ import annotations

import pytest

from fdi_service.config import ConfigError, load_config, merge
from fdi_service.ingest import IngestConfig
from fdi_service.logs.profiles import (
    HeartbeatProfile,
    follows_heartbeat,
    for_autopilot,
    for_log_kind,
    with_profile,
)


class _Heartbeat:
    def __init__(self, system: int, component: int, autopilot: int) -> None:
        self.autopilot, self._ids = autopilot, (system, component)

    def get_type(self) -> str:
        return "HEARTBEAT"

    def get_srcSystem(self) -> int:
        return self._ids[0]

    def get_srcComponent(self) -> int:
        return self._ids[1]


def test_profile_from_autopilot_field_and_log_format() -> None:
    assert for_autopilot(12) == "px4" and for_autopilot(3) == "ardupilot"
    assert for_autopilot(8) is None  # MAV_AUTOPILOT_INVALID: a GCS or companion computer
    assert for_log_kind("ulog") == "px4" and for_log_kind("dataflash") == "ardupilot"


def test_only_the_autopilots_own_heartbeat_chooses() -> None:
    chooser = HeartbeatProfile(system_id=1, component_id=1)
    assert chooser.feed(_Heartbeat(255, 190, 8)) is None  # ground station
    assert chooser.feed(_Heartbeat(1, 191, 8)) is None  # our own heartbeat
    assert chooser.feed(_Heartbeat(1, 1, 12)) == "px4"
    assert chooser.feed(_Heartbeat(1, 1, 3)) == "px4"  # the first choice stays


def test_named_profile_replaces_the_sources_and_a_bad_name_is_refused() -> None:
    px4 = IngestConfig.from_config(merge(load_config(), {"ingest": {"profile": "px4"}})["ingest"])
    assert px4.sources.alpha == () and "ALTITUDE.altitude_amsl" in px4.sources.altitude
    same = IngestConfig.from_config(with_profile(load_config(), "px4")["ingest"])
    assert same.sources == px4.sources
    with pytest.raises(ConfigError, match=r"ingest\.profile"):
        IngestConfig.from_config({"profile": "inav"})


def test_only_an_unset_profile_with_default_sources_follows_the_heartbeat() -> None:
    assert follows_heartbeat(load_config())
    assert not follows_heartbeat(merge(load_config(), {"ingest": {"profile": "ardupilot"}}))
    edited = merge(load_config(), {"ingest": {"sources": {"controls": ["SERVO_OUTPUT_RAW"]}}})
    assert not follows_heartbeat(edited)
