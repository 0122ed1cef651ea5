"""Event times come from the autopilot's CRC-protected boot clock; .tlog stamps (outside the
CRC) are used only where plausible, and a bad stamp never costs a frame."""

from __future__ import annotations

import random
import struct

import pytest
from _replay_support import records, replay, shared_sim_log

from fdi_service.ingest.tlog import LogClock


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """A 50 s log with a pitch-rate (q) sensor bias from 20 s to 40 s (test_service_trust's and
    test_robustness_script's flight too: tests/_shared.py)."""
    tlog, _ = shared_sim_log(tmp_path_factory, "q", "--fault", "bias:q:0.05@20-40", duration=50.0)
    data = tlog.read_bytes()
    report, _ = replay(tlog)
    return data, report


def replayed(tmp_path, data: bytes):
    path = tmp_path / "damaged.tlog"
    path.write_bytes(data)
    report, _ = replay(path)
    return report


def events(report) -> list[tuple[int, str, str | None]]:
    return [(e["step"], e["type"], e["channel"]) for e in report["events"]]


def assert_times_in_the_log(report) -> None:
    duration = report["stats"]["log_duration_s"]
    assert duration > 0
    for event in report["events"]:
        assert 0.0 <= event["time_s"] <= duration, (event, duration)


def q_isolated(report) -> bool:
    return any(e["type"] == "isolated" and e["channel"] == "q" for e in report["events"])


@pytest.mark.parametrize("bit", [0, 20, 40, 50, 62, 63])
def test_one_flipped_bit_in_the_first_stamp_changes_nothing(tmp_path, clean, bit):
    data, clean_report = clean
    damaged = bytearray(data)
    stamp = struct.unpack_from(">Q", damaged, 0)[0] ^ (1 << bit)
    struct.pack_into(">Q", damaged, 0, stamp)
    report = replayed(tmp_path, bytes(damaged))
    assert report["stats"]["frames"] == clean_report["stats"]["frames"]
    assert events(report) == events(clean_report)
    assert [e["time_s"] for e in report["events"]] == [e["time_s"] for e in clean_report["events"]]
    assert report["stats"]["log_duration_s"] == clean_report["stats"]["log_duration_s"]
    assert report["stats"]["log_start_s"] == clean_report["stats"]["log_start_s"]


def test_corrupt_stamps_cost_no_frame_and_no_time(tmp_path, clean):
    data, clean_report = clean
    damaged = bytearray(data)
    rng = random.Random(5)
    for offset, _ in rng.sample(records(data), len(records(data)) // 20):  # 5 % of the stamps
        damaged[offset + rng.randrange(8)] ^= 1 << rng.randrange(8)
    report = replayed(tmp_path, bytes(damaged))
    assert report["stats"]["frames"] == clean_report["stats"]["frames"]
    assert report["stats"]["reader"]["bad_stamps"] > 0
    assert events(report) == events(clean_report)
    assert_times_in_the_log(report)
    assert report["stats"]["log_duration_s"] == clean_report["stats"]["log_duration_s"]


@pytest.mark.parametrize(("rate", "seed"), [(1e-5, 1), (1e-4, 2), (1e-3, 3)])
def test_bit_flips_anywhere_keep_times_in_the_log_and_find_the_fault(tmp_path, clean, rate, seed):
    data, _ = clean
    rng = random.Random(seed)
    damaged = bytearray(data)
    for _ in range(max(1, round(len(data) * 8 * rate))):
        damaged[rng.randrange(len(damaged))] ^= 1 << rng.randrange(8)
    report = replayed(tmp_path, bytes(damaged[: len(damaged) - rng.randrange(1, 200)]))
    assert_times_in_the_log(report)
    assert q_isolated(report)


def test_the_log_clock_follows_boot_time_through_a_bad_stamp_and_a_reboot():
    clock = LogClock()
    assert clock.time(1000.0, 5.0) == 1000.0
    assert clock.time(1000.1, 5.1) == pytest.approx(1000.1)
    assert clock.time(-4e8, 5.2) == pytest.approx(1000.2)  # a corrupt stamp: boot time rules
    assert clock.time(1000.3, None) == pytest.approx(1000.3)  # no boot time: a plausible stamp
    assert clock.time(9e12, None) == pytest.approx(1000.3)  # ... or the latest time
    assert clock.time(1010.0, 0.0) == pytest.approx(1010.0)  # reboot: resumes at the stamp
    assert clock.time(3e9, 0.1) == pytest.approx(1010.1)
    assert clock.jumps == 1 and clock.replaced == 3


def test_a_clean_log_keeps_its_stamps(clean):
    """Where every stamp is plausible the time line is the stamps' own."""
    data, report = clean
    first = records(data)[0][0]
    assert report["stats"]["log_start_s"] == pytest.approx(
        struct.unpack_from(">Q", data, first)[0] * 1e-6
    )
    assert report["stats"]["stamps_replaced"] == 0
