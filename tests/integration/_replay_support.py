"""Helpers for the replay tests: simulator logs, raw .tlog records, replays that keep steps."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.ingest.tlog import tlog_records
from tests._shared import shared, shared_folder

ROOT = Path(__file__).resolve().parents[2]
MAV_AUTOPILOT_PX4 = 12


def real_data_dir() -> Path:
    explicit = os.environ.get("FDI_REAL_DATA")
    if explicit:
        return Path(explicit)
    return ROOT.parent / "shared" / "data" / "real"


def linked_flights(folder: Path, *names: str) -> Path:
    """``folder`` holding links to the shared ALFA flights ``names`` and their truth files (the
    logs are read where they are, never copied into the project)."""
    alfa = real_data_dir() / "alfa"
    for name in names:
        for suffix in (".tlog", ".truth.json"):
            (folder / f"{name}{suffix}").symlink_to(alfa / f"{name}{suffix}")
    return folder


def make_sim_log(folder: Path, name: str, *args: str, duration: float = 40.0) -> tuple[Path, Path]:
    """Fly the real simulator (``sim-bridge run``, no UDP) into ``name``.tlog and ``name``.jsonl.

    Run in this process: the same bytes as the command writes (the simulator is seeded), without
    an interpreter's start-up and imports for each flight. The command as its own process is
    tested by test_sim_bridge and the e2e tests."""
    from sim_bridge import cli

    tlog, truth = folder / f"{name}.tlog", folder / f"{name}.jsonl"
    argv = ["run", "--fast", "--udp", "off", "--quiet", "--duration", str(duration)]
    argv += ["--tlog", str(tlog), "--truth", str(truth), *args]
    code = cli.main(argv)
    if code != 0:
        raise RuntimeError(f"sim-bridge {' '.join(argv)}: exit {code}")
    return tlog, truth


def sim_frames(folder: Path, name: str, *args: str, duration: float = 40.0) -> list[bytes]:
    """The MAVLink frames of a simulator run (:func:`make_sim_log`), in the order sent."""
    tlog, _ = make_sim_log(folder, name, *args, duration=duration)
    return [frame for _stamp, frame in tlog_records(tlog.read_bytes())]


def truth_header(truth: Path) -> dict:
    with truth.open() as fh:
        return json.loads(fh.readline())["header"]


def records(data: bytes) -> list[tuple[int, int]]:
    """(offset, length) of each [8-byte stamp][frame] record of a clean .tlog."""
    out, pos = [], 0
    while pos + 10 <= len(data):
        stx, payload = data[pos + 8], data[pos + 9]
        if stx == 0xFD:
            length = 8 + 12 + payload + (13 if data[pos + 10] & 1 else 0)
        elif stx == 0xFE:
            length = 8 + 8 + payload
        else:
            raise ValueError(f"not a clean tlog at {pos}")
        out.append((pos, length))
        pos += length
    return out


def record_msg_id(data: bytes, offset: int) -> int:
    frame = offset + 8
    if data[frame] == 0xFD:
        return data[frame + 7] | data[frame + 8] << 8 | data[frame + 9] << 16
    return data[frame + 5]


def tlog_bytes(stamped_messages, mav) -> bytes:
    """A .tlog of (time_s, pymavlink message) pairs, packed as MAVLink 2 by ``mav``."""
    out = bytearray()
    for time_s, msg in stamped_messages:
        out += struct.pack(">Q", round(time_s * 1e6)) + msg.pack(mav)
    return bytes(out)


def replay(path: Path, config: dict | None = None):
    """Replay ``path``; returns (report, steps) with steps as MonitorStep objects."""
    from fdi_service.replay import replay_log

    steps = []
    result = replay_log(path, config, on_step=steps.append)
    return result.report, steps


# the third-party logs test_replay_real_logs replays (in ../shared/data/real)
REAL_LOGS = (
    "alfa_carbonZ_engine_failure.tlog",
    "uavlogviewer_vtol.tlog",
    "pymavlink_test.BIN",
    "flightcoach_pilot_0004.BIN",
)


def shared_replay(tmp_path_factory: Any, path: Path) -> tuple[dict[str, Any], list[Any]]:
    """:func:`replay` of ``path`` with the default configuration, once a run (:func:`shared`)
    for the modules that replay a log so: test_replay_real_logs, and test_replay_batch for its
    batch route (the default for a .tlog). The report's ``wall_time_s`` is that one replay's;
    its ``log`` is ``path`` as given, so the path is part of the key besides the content."""
    return shared(tmp_path_factory, "replay", lambda: replay(path), key=(path, path.resolve()))


def shared_recorded_replay(
    tmp_path_factory: Any, log: Path, airframe: str
) -> tuple[Path, dict[str, Any]]:
    """``fdi-service replay LOG --airframe AIRFRAME --rrd ... --report ...`` (the command's
    handler in this process), once a run for the modules that read the same recording and
    report (test_rerun_identified, test_monitor_contract_paths): the .rrd and the report. Read
    the recording, never write beside it."""
    import argparse

    from fdi_service.commands import replay as replay_cmd

    argv = ["replay", str(log), "--airframe", airframe, "--no-progress"]

    def record(folder: Path) -> None:
        out, report = folder / f"{airframe}.rrd", folder / f"{airframe}.json"
        parser = argparse.ArgumentParser()
        replay_cmd.add_parser(parser.add_subparsers())
        args = parser.parse_args([*argv, "--rrd", str(out), "--report", str(report)])
        assert args.func(args) == 0

    key = (argv, log.resolve(), _airframe_file(airframe))
    folder = shared_folder(tmp_path_factory, "recorded", key, record)
    return folder / f"{airframe}.rrd", json.loads((folder / f"{airframe}.json").read_text())


def _airframe_file(airframe: str) -> Path:
    """The file an ``--airframe`` argument names: a path as given, else the bundled one."""
    given = Path(airframe)
    if given.suffix == ".toml":
        return given.resolve()
    return ROOT / "fdi_service" / "airframes" / f"{airframe}.toml"


def zagi_layout():
    """The ZAGI RAKF's recording layout, as its monitor names it (rerun_logger_for)."""
    from fdi_service.model.airframe import load_model_airframe
    from fdi_service.monitor import rakf_layout

    return rakf_layout(load_model_airframe("zagi").linear_model())


def z_by_index(steps) -> dict[float, np.ndarray]:
    return {round(s.boot_time_s, 3): s.measurement for s in steps}


def as_px4(tlog: Path, out: Path, actuator_status: bool = False) -> None:
    """The same frames as from a PX4 autopilot: every HEARTBEAT says MAV_AUTOPILOT_PX4; with
    ``actuator_status`` each SERVO_OUTPUT_RAW becomes ACTUATOR_OUTPUT_STATUS (float PWM)."""
    from fdi_service.mavlink import dialect
    from sim_bridge.tlog import iter_tlog

    module = dialect.load()
    stamped = []
    for stamp, msg in iter_tlog(tlog.read_bytes(), module):
        mav = module.MAVLink(None, msg.get_srcSystem(), msg.get_srcComponent())
        mav.seq = msg.get_seq()  # no sequence gap where a frame is re-encoded
        if msg.get_type() == "HEARTBEAT":
            msg = module.MAVLink_heartbeat_message(
                msg.type, MAV_AUTOPILOT_PX4, msg.base_mode, msg.custom_mode,
                msg.system_status, msg.mavlink_version,
            )  # fmt: skip
        elif msg.get_type() == "SERVO_OUTPUT_RAW" and actuator_status:
            pwm = [float(getattr(msg, f"servo{n}_raw")) for n in range(1, 17)]
            msg = module.MAVLink_actuator_output_status_message(msg.time_usec, 16, pwm + [0.0] * 16)
        else:
            stamped.append(struct.pack(">Q", round(stamp * 1e6)) + bytes(msg.get_msgbuf()))
            continue
        stamped.append(struct.pack(">Q", round(stamp * 1e6)) + bytes(msg.pack(mav)))
    out.write_bytes(b"".join(stamped))


ALFA_SERVOS = "2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right"


def shared_sim_log(
    tmp_path_factory: Any, name: str, *args: str, duration: float = 40.0
) -> tuple[Path, Path]:
    """:func:`make_sim_log` flown once a run for each name, arguments and duration, its .tlog
    and truth shared by the modules that fly the same (the simulator is seeded: the same
    arguments fly the same bytes, whatever the file is named or which process flies it) in a
    folder of the run's (tests/_shared.py); read them, never write beside them."""

    def fly(folder: Path) -> None:
        make_sim_log(folder, name, *args, duration=duration)

    folder = shared_folder(tmp_path_factory, "sim", (name, list(args), duration), fly)
    return folder / f"{name}.tlog", folder / f"{name}.jsonl"


def shared_sim_frames(
    tmp_path_factory: Any, name: str, *args: str, duration: float = 40.0
) -> list[bytes]:
    """The MAVLink frames of :func:`shared_sim_log`'s flight, in the order sent."""
    tlog, _ = shared_sim_log(tmp_path_factory, name, *args, duration=duration)
    return [frame for _stamp, frame in tlog_records(tlog.read_bytes())]


def alfa_nominal_inputs(tmp_path_factory: Any) -> tuple[list[tuple[Path, Any]], Any]:
    """Every shared ALFA flight with ground truth and all of them read to their nominal parts
    (``nominal_parts``: no-failure flights whole, failure flights up to their onset), read once
    for the run (:func:`shared`); skips when the flights are absent. A subset of these is what
    ``nominal_parts`` of those flights alone reads (:func:`alfa_subset`): each log is read on
    its own."""
    import pytest

    from fdi_service.evaluation.scoring import find_flights
    from fdi_service.identification.identify import IdentifyOptions
    from fdi_service.identification.leave_one_out import nominal_parts
    from fdi_service.identification.servo_map import parse_servo_map

    alfa = real_data_dir() / "alfa"
    flights = find_flights(alfa) if alfa.is_dir() else []
    if not flights:
        pytest.skip("the shared ALFA logs are not here")

    dt = IdentifyOptions().dt

    def read() -> Any:
        return nominal_parts(flights, parse_servo_map(ALFA_SERVOS), dt)

    key = (ALFA_SERVOS, dt, [(path, path.with_suffix(".truth.json")) for path, _ in flights])
    return flights, shared(tmp_path_factory, "alfa-nominal-parts", read, key=key)


def alfa_subset(inputs: Any, flights: list[tuple[Path, Any]], keep: list[str]) -> Any:
    """The flights of ``inputs`` (read from ``flights``) whose log names hold one of ``keep``,
    in ``keep``'s order."""
    from fdi_service.identification.identify import Inputs

    index = [next(i for i, (p, _) in enumerate(flights) if name in p.name) for name in keep]
    return Inputs(
        [inputs.flights[i] for i in index], inputs.servo_map, [inputs.sources[i] for i in index]
    )


def held_out_fold(
    tmp_path_factory: Any, held_out: str, *unseen: str
) -> tuple[Path, dict[str, Any], dict[str, Any]]:
    """An ALFA flight (``carbonZ_2018-<held_out>.tlog``), its ground truth, and the airframe
    document identified on the nominal parts of the other shared flights but ``unseen`` (held
    out too, for another module's fault: both modules then share the one identification);
    skips when absent."""
    from fdi_service.identification.identify import IdentifyOptions
    from fdi_service.identification.leave_one_out import fold_document

    flights, inputs = alfa_nominal_inputs(tmp_path_factory)
    names = sorted((held_out, *unseen))  # whichever module asks first, the same fold
    found = [[i for i, (p, _) in enumerate(flights) if n in p.name] for n in names]
    if not all(len(f) == 1 for f in found):
        import pytest

        pytest.skip(f"not each of {names} names one shared ALFA flight")
    out = [i for (i,) in found]
    # fold 0 of these: the first held-out flight, then every flight not held out, in order
    keep = [out[0], *(i for i in range(len(flights)) if i not in out)]
    fold = alfa_subset(inputs, flights, [flights[i][0].name for i in keep])

    def identify() -> dict[str, Any]:
        return fold_document(fold, (0,), IdentifyOptions())

    key = (names, [path for path, _ in flights], repr(IdentifyOptions()))
    stamps = "-".join(name[:14] for name in names)  # each flight's time: a file name's length
    doc = shared(tmp_path_factory, "alfa-fold-without-" + stamps, identify, key=key)
    (mine,) = [i for i, (p, _) in enumerate(flights) if held_out in p.name]
    return flights[mine][0], flights[mine][1], doc


def fold_replay(
    tmp_path_factory: Any, doc: dict[str, Any], path: Path, truth: dict[str, Any]
) -> tuple[list[str], list[str | None]]:
    """``path`` replayed with the airframe ``doc`` (written to a file, as an owner would run it):
    the detail of each event before its failure's onset (``truth``), and the channel of each
    isolation, in order."""
    from fdi_service.config import load_config, with_airframe
    from fdi_service.identification.airframe_file import to_toml
    from fdi_service.replay import replay_log

    airframe = tmp_path_factory.mktemp("fold") / "fold.toml"
    airframe.write_text(to_toml(doc))
    events = replay_log(path, with_airframe(load_config(), str(airframe))).report["events"]
    onset = truth["failure_start_s"]
    before = [e["detail"] for e in events if onset is None or e["time_s"] < onset]
    return before, [e["channel"] for e in events if e["type"] == "isolated"]


def fly_envelope(folder: Path, name: str, seed: int, *extra: str, duration: str) -> Path:
    """A 6-DOF envelope flight of the simulator (in this process) into ``folder/name.tlog``."""
    from sim_bridge import cli

    tlog = folder / f"{name}.tlog"
    argv = ["run", "--fast", "--udp", "off", "--quiet", "--fidelity", "nonlinear",
            "--excitation", "envelope", "--duration", duration, "--seed", str(seed),
            "--tlog", str(tlog), *extra]  # fmt: skip
    assert cli.main(argv) == 0
    return tlog


def shared_envelope(
    tmp_path_factory: Any, name: str, seed: int, *extra: str, duration: str
) -> Path:
    """:func:`fly_envelope` flown once a run for each name, seed, arguments and duration, for
    the modules that fly the same 6-DOF flight (tests/_shared.py); read it, never write beside
    it."""

    def fly(folder: Path) -> None:
        fly_envelope(folder, name, seed, *extra, duration=duration)

    key = (name, seed, list(extra), duration)
    return shared_folder(tmp_path_factory, "envelope", key, fly) / f"{name}.tlog"


def without_redundant_units(tlog: Path, out: Path) -> Path:
    """Into ``out``, the .tlog the simulator writes without ``--redundant-units`` for the flight
    ``tlog`` flew with them. The units read the true state each from a random stream of its
    own (sim_bridge.simulator), so the flight and every other message are the same; dropping
    the units' messages (telemetry.REDUNDANT_RATES) and numbering the rest again (each frame's
    sequence byte, and so its CRC) gives the same bytes (test_sim_response checks it)."""
    from pymavlink.generator.mavcrc import x25crc

    from fdi_service.mavlink import dialect
    from sim_bridge.telemetry import REDUNDANT_RATES

    module = dialect.load()
    dropped = {i for i, cls in module.mavlink_map.items() if cls.msgname in REDUNDANT_RATES}
    chunks, seq = [], None
    for stamp, frame in tlog_records(tlog.read_bytes()):
        if frame[0] != 0xFD or frame[2] & 1:
            raise ValueError(f"{tlog}: not an unsigned MAVLink 2 frame at stamp {stamp}")
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        if msg_id in dropped:
            continue
        seq = frame[4] if seq is None else (seq + 1) & 0xFF  # the first frame keeps its own
        renumbered = bytearray(frame)
        renumbered[4] = seq
        crc = x25crc(bytes(renumbered[1:-2]))
        crc.accumulate(bytes([module.mavlink_map[msg_id].crc_extra]))
        renumbered[-2:] = struct.pack("<H", crc.crc)
        chunks.append(struct.pack(">Q", stamp) + bytes(renumbered))
    out.write_bytes(b"".join(chunks))
    return out


def in_mode(tlog: Path, out: Path, mode: int) -> Path:
    """A copy of an ALFA ``tlog`` (MAVLink 1) whose every autopilot heartbeat (system 1) says
    ``custom_mode`` = ``mode``, each re-packed with its CRC: the same flight flown in another
    mode, to the monitor."""
    from pymavlink.dialects.v20 import ardupilotmega

    from fdi_service.evaluation.log_faults import repack
    from fdi_service.ingest.tlog import tlog_bytes

    heartbeat = ardupilotmega.MAVLink_heartbeat_message
    out.write_bytes(
        tlog_bytes(
            (stamp, repack(frame, heartbeat, {"custom_mode": mode}))
            if frame[0] == 0xFE and frame[5] == 0 and frame[3] == 1  # MAVLink 1, id 0: HEARTBEAT
            else (stamp, frame)
            for stamp, frame in tlog_records(tlog.read_bytes())
        )
    )
    return out


def identified_from(tlog: Path, folder: Path | None = None) -> Path:
    """``fdi-service identify`` of one simulator log with the simulator's configuration, into
    ``sim.toml`` in ``folder`` (beside the log unless given: a shared log's own folder is not
    written)."""
    from fdi_service import cli
    from sim_bridge import IDENTIFY_CONFIG

    out = (tlog.parent if folder is None else folder) / "sim.toml"
    argv = ["identify", str(tlog), "--config", str(IDENTIFY_CONFIG), "--out", str(out)]
    assert cli.main(argv) == 0
    return out


def replayed_events(airframe: Path, tlog: Path) -> list[dict[str, Any]]:
    """The events of ``fdi-service replay`` of ``tlog`` with ``airframe`` (its report beside)."""
    from fdi_service import cli

    report = tlog.with_suffix(".json")
    argv = ["replay", str(tlog), "--airframe", str(airframe), "--report", str(report)]
    assert cli.main(argv) == 0
    return json.loads(report.read_text())["events"]
