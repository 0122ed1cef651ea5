"""The batch .tlog route gives what the reference route (pymavlink messages fed one by one)
gives: the same report, counts and events, and the same steps, bit for bit; on the ALFA flights,
the same samples and counts handed to the supervisor."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from _replay_support import (
    make_sim_log,
    real_data_dir,
    record_msg_id,
    records,
    shared_replay,
)

from fdi_service.config import load_config
from fdi_service.ingest.batch import Unsupported
from fdi_service.monitor import make_monitor
from fdi_service.replay import START_RECORDS, replay_log, timed_messages
from fdi_service.replay_batch import read_batch

HIGHRES_IMU = 105
REAL = real_data_dir()
TOP_TLOGS = sorted(REAL.glob("*.tlog")) if REAL.is_dir() else []
ALFA_TLOGS = sorted(REAL.glob("alfa/*.tlog")) if REAL.is_dir() else []


def _run(path: Path, config: dict, reference: bool):
    steps = []
    result = replay_log(path, config, on_step=steps.append, reference=reference)
    return _timeless(result.report), steps


def _timeless(report: dict) -> dict:
    """The report but its wall-clock time, the one figure two replays do not share."""
    stats = {k: v for k, v in report["stats"].items() if k != "wall_time_s"}
    return {**report, "stats": stats}


def _step_record(step) -> tuple:
    events = tuple((str(e.type), e.channel, e.step) for e in step.step.events)
    return (
        step.time_s,
        step.boot_time_s,
        step.missing,
        step.stale,
        step.restart,
        step.step.rejected,
        events,
        step.measurement.tobytes(),  # bit for bit, NaN included
        step.control.tobytes(),
    )


def assert_same_replay(
    path: Path,
    config: dict | None = None,
    batch: tuple | None = None,
    reference: tuple | None = None,
) -> dict:
    """The reference route's replay of ``path`` equals the batch route's (``batch``,
    ``reference``: that route's report and steps where it has been replayed so already)."""
    config = load_config() if config is None else config
    ref_report, ref_steps = _run(path, config, reference=True) if reference is None else reference
    report, steps = _run(path, config, reference=False) if batch is None else batch
    assert report == ref_report
    assert [_step_record(s) for s in steps] == [_step_record(s) for s in ref_steps]
    return report


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("batch")
    tlog, _ = make_sim_log(folder, "qbias", "--fault", "bias:q:0.05@15-25", duration=40.0)
    return tlog


@pytest.mark.slow  # every shared log replayed twice
@pytest.mark.skipif(not TOP_TLOGS, reason="../shared/data/real is absent")
@pytest.mark.parametrize("path", TOP_TLOGS, ids=lambda p: p.stem[:40])
def test_real_logs_replay_the_same_by_both_routes(path, tmp_path_factory):
    report, steps = shared_replay(tmp_path_factory, path)  # test_replay_real_logs replays it too
    report = assert_same_replay(path, batch=(_timeless(report), steps))
    assert report["stats"]["steps"] > 0


def _sample_record(sample) -> tuple:
    return (
        sample.index,
        sample.boot_time_s,
        sample.time_s,
        sample.measurement.tobytes(),  # bit for bit, NaN included
        sample.control.tobytes(),
        sample.missing,
        sample.stale,
        sample.control_age_s,
        sample.restart,
    )


def assembled(path: Path, config: dict, reference: bool) -> dict:
    """One route's reading of ``path`` up to the supervisor: its samples, the monitor's counts
    and the ingest's, the reader's and the log clock's, and the span of its log times. The
    routes differ only in this: the reference route's ``Monitor.feed`` is ``Monitor.assemble``
    then the step the batch route's ``feed_sample`` runs (the full replays above and below
    compare the supervisor's steps too)."""
    monitor = make_monitor(config)
    backstep = float(config["ingest"]["reboot_backstep_s"])
    if reference:
        reader: dict = {}
        clock, timed = timed_messages(path, monitor, backstep, reader)
        times, samples = [], []
        for time_s, msg, _ in timed:
            times.append(time_s)
            samples += monitor.assemble(msg, time_s)
        samples += monitor.assembler.flush()
        reader = reader.get("reader", {})
    else:
        batch = read_batch(path, monitor, backstep, START_RECORDS)
        monitor.note_frames(frames=batch.frames, bad_frames=batch.bad_frames)
        times, samples, clock = batch.times.tolist(), batch.samples, batch.clock
        reader = batch.reader
    return {
        "samples": [_sample_record(s) for s in samples],
        "counts": (monitor.counts["frames"], monitor.counts["bad_frames"]),
        "ingest": monitor.assembler.stats(),
        "reader": reader,
        "clock": (clock.start_s, clock.jumps, clock.replaced),
        "span": (min(times), max(times)) if times else None,
    }


@pytest.mark.slow  # every ALFA flight read twice
@pytest.mark.skipif(not ALFA_TLOGS, reason="../shared/data/real/alfa is absent")
@pytest.mark.parametrize("path", ALFA_TLOGS, ids=lambda p: p.stem[:40])
def test_real_flights_are_assembled_the_same_by_both_routes(path):
    config = load_config()
    reference = assembled(path, config, reference=True)
    assert reference["samples"]
    assert assembled(path, config, reference=False) == reference


def test_a_simulator_log_with_a_fault_replays_the_same(sim_log):
    report = assert_same_replay(sim_log)
    assert report["events"]  # the bias is detected: events are compared too


def test_corrupt_bytes_replay_the_same(sim_log, tmp_path):
    data = np.frombuffer(sim_log.read_bytes(), dtype=np.uint8).copy()
    rng = np.random.default_rng(8)
    flips = rng.integers(0, data.size, 200)
    data[flips] ^= (1 << rng.integers(0, 8, flips.size)).astype(np.uint8)
    junk = rng.integers(0, 256, 500).astype(np.uint8)
    holes = rng.integers(0, 9_000, 30)
    data = np.concatenate([data[:40_000], junk, np.delete(data[40_000:], holes)])
    path = tmp_path / "corrupt.tlog"
    path.write_bytes(data[:-11].tobytes())  # and a cut last record
    report = assert_same_replay(path)
    reader = report["stats"]["reader"]
    assert reader["bad_crc"] > 0 and reader["bad_bytes"] > 0 and reader["truncated_bytes"] > 0


def test_reboots_gaps_duplicates_and_late_records_replay_the_same(sim_log, tmp_path):
    data = sim_log.read_bytes()
    recs = records(data)
    third = len(recs) // 3
    out = bytearray()
    for i, (offset, n) in enumerate(recs):
        if third <= i < third + 300:
            continue  # a gap of a few seconds
        out += data[offset : offset + n]
        if i % 97 == 0:
            out += data[offset : offset + n]  # a duplicate
    late = recs[2 * third]
    out += data[late[0] : late[0] + late[1]]  # far out of order
    # a second flight after a reboot: autopilot time from boot again, log time later
    for offset, n in recs[: len(recs) // 2]:
        stamp = struct.unpack(">Q", data[offset : offset + 8])[0] + 500_000_000
        out += struct.pack(">Q", stamp) + data[offset + 8 : offset + n]
    path = tmp_path / "twice.tlog"
    path.write_bytes(bytes(out))
    stats = assert_same_replay(path)["stats"]
    assert stats["reboots"] == 1 and stats["gaps"] >= 1 and stats["duplicates"] > 0


def test_failover_and_other_ingest_settings_replay_the_same(sim_log, tmp_path):
    data = sim_log.read_bytes()
    recs = records(data)
    start = len(recs) // 2
    window = range(start, start + 400)  # HIGHRES_IMU stops for a while: p, q, r fail over
    kept = [
        data[o : o + n]
        for i, (o, n) in enumerate(recs)
        if i not in window or record_msg_id(data, o) != HIGHRES_IMU
    ]
    path = tmp_path / "failover.tlog"
    path.write_bytes(b"".join(kept))
    config = load_config()
    ingest = config["ingest"]
    ingest["altitude_ref"] = "first"
    ingest["limits"]["q"] = [-0.02, 0.02]  # refusals
    ingest["limits"]["pwm"] = [1000.0, 1900.0]
    stats = assert_same_replay(path, config)["stats"]
    assert stats["dropouts"] == {"HIGHRES_IMU": 1} and stats["refused"]


def test_what_the_batch_route_cannot_read_falls_back_to_the_reference(sim_log):
    config = load_config()
    config["ingest"]["sources"]["roll"] = ["ATTITUDE.no_such_field*1.0"]
    with pytest.raises(Unsupported, match="no_such_field"):
        read_batch(sim_log, make_monitor(config), 1.0, 21)
    stats = assert_same_replay(sim_log, config)["stats"]
    assert list(stats["refused"]) == ["no_field:ATTITUDE.no_such_field*1.0"]
    assert "phi" in stats["missing_steps"]  # roll had no usable source
