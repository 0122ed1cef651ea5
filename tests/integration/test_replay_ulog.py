"""PX4 ULog replay: the shared real PX4 log runs to the end of its data through the Monitor."""

from __future__ import annotations

from pathlib import Path

import pytest

from fdi_service.ingest.readers import log_kind
from fdi_service.replay import ReplayError, replay_log
from tests.integration._replay_support import real_data_dir

ULOG = real_data_dir() / "px4_vtol_cubeorange.ulg"  # FDI_REAL_DATA, else ../shared/data/real
needs_log = pytest.mark.skipif(not ULOG.is_file(), reason=f"{ULOG} not present")


@needs_log
def test_px4_ulog_replays_to_the_end_with_steps_and_channels() -> None:
    from pyulog import ULog

    topics = ["vehicle_attitude", "sensor_combined", "vehicle_local_position"]
    raw = ULog(str(ULOG), message_name_filter_list=topics)
    last_us = max(int(d.data["timestamp"][-1]) for d in raw.data_list)
    report = replay_log(ULOG).report
    stats = report["stats"]
    assert stats["log_kind"] == "ulog" and log_kind(ULOG) == "ulog"
    assert stats["log_duration_s"] == pytest.approx((last_us - raw.start_timestamp) * 1e-6, abs=0.2)
    assert stats["steps"] == pytest.approx(stats["log_duration_s"] / 0.1, abs=2)
    missing = stats["missing_steps"]
    # attitude, rates and height come from the log; there is no AOA/SSA topic
    assert missing["theta"] < 0.1 * stats["steps"] and missing["q"] < 0.1 * stats["steps"]
    assert missing["beta"] == stats["steps"]
    reader = stats["reader"]
    assert reader["system"] == "PX4" and reader["vehicle"]["is_vtol"] == 1
    assert reader["topics"]["vehicle_attitude.0"] == 1298
    # this PX4 (1.11) names its outputs in its mixer, not in parameters
    assert reader["output_names"] == {} and "SYS_AUTOSTART=13014" in reader["output_names_source"]


@needs_log
def test_truncated_ulog_replays_what_is_there(tmp_path: Path) -> None:
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(ULOG.read_bytes()[:300_000])
    stats = replay_log(cut).report["stats"]
    assert 0 < stats["steps"] < 66


def test_a_file_that_is_not_ulog_is_refused_by_name(tmp_path: Path) -> None:
    fake = tmp_path / "fake.ulg"
    fake.write_bytes(b"\xfe" * 100)
    with pytest.raises(ReplayError, match=r"fake\.ulg: not a ULog file"):
        replay_log(fake)
