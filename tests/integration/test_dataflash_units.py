"""The IMUs of a DataFlash log as units: read from real .bin files through the same reader and
grid as identify and replay, checked against pymavlink's DFReader.

An older ArduPilot log writes its IMUs as message types IMU and IMU2 (the shared
pymavlink_test.BIN: 45 samples each, too short to fit, enough to read); a newer one writes one
IMU type with an instance field I. A synthetic log of the newer kind, written by our own
DataFlash writer, is identified (the redundancy fit over its read-back flights) and a q bias
written into its second instance is named "gyro q, IMU 2" by the detector over the log read
through the airframe file's own signal table, and by `fdi-service replay` of the .bin with the
bundled Carbon Z airframe carrying that redundancy model."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from pymavlink import DFReader

from fdi_service import cli
from fdi_service.estimation.redundancy import UNIT_SIGNALS
from fdi_service.identification.airframe_file import (
    load_redundancy,
    redundancy_table,
    to_toml,
)
from fdi_service.identification.command_path import FlightArrays
from fdi_service.identification.logs import LogContents, read_log
from fdi_service.identification.redundancy import (
    fit_redundancy,
    gyro_copies,
    run_on_flight,
)
from tests._dataflash import DataFlashWriter, Format
from tests.integration._replay_support import ROOT, real_data_dir
from tests.unit.test_redundancy import DT, _flight

DEG = 180.0 / math.pi
IMU = Format(0x40, "IMU", "QBfff", ("TimeUS", "I", "GyrX", "GyrY", "GyrZ"), "s#EEE")
ATT = Format(0x41, "ATT", "Qfff", ("TimeUS", "Roll", "Pitch", "Yaw"), "sddd")
RCOU = Format(0x42, "RCOU", "QHHHHHHHH", ("TimeUS", *(f"C{i}" for i in range(1, 9))))


def _arrays(contents: LogContents, name: str) -> FlightArrays:
    """A read log's grid as the arrays the redundancy fit takes (no servos: none logged)."""
    values = np.vstack([s.values for s in contents.steps])
    fresh = np.vstack([s.fresh for s in contents.steps])
    column = {n: i for i, n in enumerate(contents.names) if n in UNIT_SIGNALS}
    signals = {n: values[:, i] for n, i in column.items()}
    flags = {n: fresh[:, i] for n, i in column.items()}
    time_s = np.array([s.time_s for s in contents.steps])
    return FlightArrays(name, time_s, signals, {}, flags, np.ones(len(time_s), dtype=bool))


def _dfreader(path: Path, kind: str) -> list[dict]:
    log = DFReader.DFReader_binary(str(path), zero_time_base=False)
    out = []
    while (msg := log.recv_match(type=[kind])) is not None:
        out.append(msg.to_dict())
    return out


# ----------------------------------------------------------------------------- the shared log
@pytest.fixture(scope="module")
def pymavlink_bin() -> Path:
    path = real_data_dir() / "pymavlink_test.BIN"
    if not path.is_file():
        pytest.skip(f"{path} not present (FDI_REAL_DATA)")
    return path


def test_the_shared_bins_imu_and_imu2_read_as_imu_1_and_imu_2(pymavlink_bin):
    # a grid of 10 ms keeps every 50 Hz sample in a step of its own
    contents = read_log(pymavlink_bin, UNIT_SIGNALS, [], 0.01)
    grid = _arrays(contents, pymavlink_bin.name)
    for unit, kind in (("imu1", "IMU"), ("imu2", "IMU2")):
        truth = _dfreader(pymavlink_bin, kind)
        assert len(truth) == 45
        got = grid.fresh[f"{unit}_q"]
        assert int(got.sum()) == len(truth)
        for axis, field in zip("pqr", ("GyrX", "GyrY", "GyrZ"), strict=True):
            expected = [m[field] for m in truth]
            assert grid.signals[f"{unit}_{axis}"][got] == pytest.approx(expected, abs=1e-12)
        stamps = [m["TimeUS"] * 0.001 for m in truth]
        assert grid.signals[f"{unit}_ms"][got] == pytest.approx(stamps, abs=1e-9)
    difference = grid.signals["imu2_p"] - grid.signals["imu1_p"]
    assert np.nanmax(np.abs(difference)) > 1e-3  # two sensors, not one column twice
    assert gyro_copies([grid]) == ({}, [])  # IMU2 is no copy of IMU (it disagrees by its noise)


# ----------------------------------------------------------------------------- instances
def _write_flight(path: Path, flight: FlightArrays, q_bias_on_second: float = 0.0) -> Path:
    """The synthetic flight's two IMUs as instances 0 and 1 of one IMU type at 10 Hz (from
    ``q_bias_on_second``'s onset at 60 s, a 0.05 rad/s bias on the second's q), its attitude
    as ATT in degrees when fresh, the servo outputs at 3.3 Hz (all centred: the Carbon Z
    airframe's servo map is then set); stamps half-way through each 0.1 s step."""
    writer = DataFlashWriter([IMU, ATT, RCOU])
    s = flight.signals
    for k, t in enumerate(flight.time_s):
        stamp = round(t * 1e6) + 50_000
        for instance, unit in ((0, "imu1"), (1, "imu2")):
            q = s[f"{unit}_q"][k] + (q_bias_on_second if instance == 1 and t >= 60.0 else 0.0)
            writer.add("IMU", TimeUS=stamp, I=instance, GyrX=s[f"{unit}_p"][k], GyrY=q,
                       GyrZ=s[f"{unit}_r"][k])  # fmt: skip
        if flight.fresh["att_roll"][k]:
            writer.add("ATT", TimeUS=stamp, Roll=s["att_roll"][k] * DEG,
                       Pitch=s["att_pitch"][k] * DEG, Yaw=s["att_yaw"][k] * DEG)  # fmt: skip
        if k % 3 == 0:
            writer.add("RCOU", TimeUS=stamp, **{f"C{i}": 1500 for i in range(1, 9)})
    return writer.write(path)


@pytest.fixture(scope="module")
def instanced(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dataflash")
    logs = [_write_flight(folder / f"nominal-{s}.bin", _flight(s)) for s in range(12)]
    flights = [_arrays(read_log(p, UNIT_SIGNALS, [], DT), p.name) for p in logs]
    model, report = fit_redundancy(flights, DT)
    return folder, logs, flights, load_redundancy(redundancy_table(model)), report


def test_our_writer_reads_back_with_dfreader(instanced):
    _, logs, _, _, _ = instanced
    records = _dfreader(logs[0], "IMU")
    assert len(records) == 2 * 1200
    assert {m["I"] for m in records} == {0, 1}
    first = _flight(0).signals
    assert records[1]["GyrY"] == pytest.approx(first["imu2_q"][0], abs=1e-6)
    assert records[0]["TimeUS"] == records[1]["TimeUS"] == 50_000


def test_each_instance_is_its_own_unit_on_the_grid(instanced):
    _, _, flights, _, _ = instanced
    written = _flight(0).signals
    grid = flights[0]
    assert grid.fresh["imu1_q"].sum() == grid.fresh["imu2_q"].sum() == 1200
    for unit in ("imu1", "imu2"):  # instance 0 and 1, never mixed in one column
        assert grid.signals[f"{unit}_q"] == pytest.approx(written[f"{unit}_q"], abs=1e-6)
    assert grid.signals["imu2_ms"] == pytest.approx(grid.signals["imu1_ms"])
    assert np.isfinite(grid.signals["att_roll"]).mean() > 0.99


def test_identify_pairs_the_two_instances_and_lists_what_the_log_lacks(instanced):
    _, _, _, model, report = instanced
    labels = {p.label for p in model.pairs}
    assert {f"gyro {a}: IMU 2 / IMU 1" for a in "pqr"} <= labels
    q = next(p for p in model.pairs if p.label == "gyro q: IMU 2 / IMU 1")
    assert q.offset == pytest.approx(0.01, abs=0.002) and q.lag == 0
    missing = " | ".join(report["missing"])
    assert "no third IMU" in missing and "no pitot airspeed" in missing
    assert "no baro or no GPS altitude" in missing
    assert "IMU[1].GyrY" in model.signals["imu2_q"]


def test_a_q_bias_on_the_second_instance_is_named_imu_2(instanced):
    folder, _, _, model, _ = instanced
    nominal = _write_flight(folder / "nominal-20.bin", _flight(20))
    biased = _write_flight(folder / "biased-20.bin", _flight(20), q_bias_on_second=0.05)

    def events(path: Path) -> list[tuple[float, str, str]]:
        flight = _arrays(read_log(path, model.signals, [], DT), path.name)
        return [(t, f.kind, f.name) for t, f in run_on_flight(model, flight)["findings"]]

    assert events(nominal) == []
    found = events(biased)
    detected = [e for e in found if e[1] == "detected"]
    assert detected and 60.0 <= detected[0][0] <= 62.0, found
    isolated = [e for e in found if e[1] == "isolated"]
    assert isolated and isolated[0][2] == "gyro q, IMU 2", found


def test_replay_of_the_bin_names_the_second_instance(instanced):
    """`fdi-service replay` of a .bin with a q bias on instance 1 from 60 s: the bundled Carbon Z
    airframe with the redundancy fitted on the synthetic logs. The log holds no airspeed or
    autopilot demands, so the command path is never observable there (exit 2, said); the gyro
    pair still tests and names the unit."""
    folder, _, _, model, _ = instanced
    doc = tomllib.loads((ROOT / "fdi_service/airframes/carbonz.toml").read_text())
    doc["redundancy"] = redundancy_table(model)
    airframe = folder / "carbonz_synthetic_imus.toml"
    airframe.write_text(to_toml(doc))
    biased = _write_flight(folder / "replayed-21.bin", _flight(21), q_bias_on_second=0.05)
    report = folder / "replayed-21.json"
    argv = ["replay", str(biased), "--airframe", str(airframe), "--report", str(report)]
    assert cli.main(argv) == 2  # the command path never observable: no airspeed in the log
    events = json.loads(report.read_text())["events"]
    detected = [e for e in events if e["type"] == "detected"]
    assert detected and 60.0 <= detected[0]["time_s"] <= 62.0, events
    isolated = [e for e in events if e["type"] == "isolated"]
    assert isolated and (isolated[0]["fault_class"], isolated[0]["channel"]) == (
        "sensor", "gyro q, IMU 2"), events  # fmt: skip
    assert isolated[0]["time_s"] <= 65.0
