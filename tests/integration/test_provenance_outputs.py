"""Every output names what made it: the version and the SHA-256 of the airframe file used.

Real processes and files: a simulator log replayed by `fdi-service replay` with a user's copy of
the ZAGI airframe (its hash differs from the bundled file's), the .rrd read back with the
bundled `rerun rrd print`, `fdi-service run` on a loopback UDP port (start line, event journal,
report), `fdi-service score --json` (run in this process: tests/_cli.py) and the fleet table.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from _replay_support import shared_sim_log

from fdi_service import cli
from fdi_service.config import load_config
from fdi_service.fleet.runner import run_fleet
from fdi_service.fleet.tables import FLIGHTS_FILE
from fdi_service.model.airframe import bundled_airframe_path
from fdi_service.outputs.report import events_path, read_journal
from tests._cli import in_process

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
VERSION = importlib.metadata.version("zagi-fdi")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _made_by(airframe: str, path: Path) -> dict[str, str]:
    return {"version": VERSION, "airframe": airframe, "airframe_sha256": _sha256(path)}


def _fdi(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(BIN / "fdi-service"), *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> tuple[Path, Path]:
    """A 30 s simulator log with a pitch bias, and a user's copy of the ZAGI airframe."""
    if not (BIN / "fdi-service").exists():
        pytest.skip("fdi-service is not installed in this environment")
    folder = tmp_path_factory.mktemp("provenance")
    # the flight test_rerun_rrd and test_monitor_contract_paths replay too (tests/_shared.py)
    fault = ("--fault", "bias:theta:0.3@10-20")
    tlog, _ = shared_sim_log(tmp_path_factory, "fault", *fault, duration=30.0)
    mine = folder / "my-zagi.toml"
    mine.write_bytes(bundled_airframe_path("zagi").read_bytes() + b"\n# our airframe's copy\n")
    return tlog, mine


def test_replay_report_and_recording_name_the_airframe_file(flight, tmp_path) -> None:
    tlog, mine = flight
    report, rrd = tmp_path / "r.json", tmp_path / "r.rrd"
    done = _fdi("replay", str(tlog), "--airframe", str(mine), "--report", str(report), "--rrd",
                str(rrd), "--no-progress")  # fmt: skip
    assert done.returncode == 0, done.stderr
    expected = _made_by(str(mine), mine)
    assert expected["airframe_sha256"] != _sha256(bundled_airframe_path("zagi"))
    written = json.loads(report.read_text())
    assert written["provenance"] == expected
    assert any(e["type"] == "isolated" for e in written["events"])  # the replay ran as before
    assert f"airframe {mine} sha256 {expected['airframe_sha256'][:12]}" in done.stdout
    rerun = BIN / "rerun"
    if not rerun.exists():
        pytest.skip("the rerun CLI of rerun-sdk is not installed in this environment")
    printed = subprocess.run(
        [str(rerun), "rrd", "print", "-vvv", str(rrd)],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout  # fmt: skip
    assert "/__properties/provenance" in printed
    for value in expected.values():
        assert f"[{value}]" in printed, value


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.network
def test_live_start_line_journal_and_report(tmp_path) -> None:
    if not (BIN / "fdi-service").exists():
        pytest.skip("fdi-service is not installed in this environment")
    report = tmp_path / "live.json"
    url = f"udpin:127.0.0.1:{_free_udp_port()}"
    argv = ["run", "--connect", url, "--report", str(report), "--duration", "30", "--quiet"]
    service = subprocess.Popen(
        [str(BIN / "fdi-service"), *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, cwd=ROOT,
    )  # fmt: skip
    lines: list[str] = []
    try:
        for line in service.stdout:  # up to the start line and "monitoring", then a clean stop
            lines.append(line.rstrip("\n"))
            if "monitoring" in line:
                break
        service.send_signal(signal.SIGTERM)
        out, err = service.communicate(timeout=30)
    finally:
        if service.poll() is None:
            service.kill()
            service.wait(10)
    assert service.returncode == 0, err
    expected = _made_by("zagi", bundled_airframe_path("zagi"))
    lines += out.splitlines()
    start = f"fdi-service {VERSION}, airframe zagi sha256 {expected['airframe_sha256'][:12]}"
    assert start in lines, lines
    assert lines.index(start) < next(i for i, t in enumerate(lines) if "monitoring" in t)
    header, events = read_journal(events_path(report))
    assert header == expected and events == []  # no autopilot: no event, still the header
    assert json.loads(report.read_text())["provenance"] == expected


def test_score_json_names_the_airframe(flight, tmp_path, capfd) -> None:
    tlog, _ = flight
    (tmp_path / tlog.name).write_bytes(tlog.read_bytes())
    (tmp_path / f"{tlog.stem}.truth.json").write_text('{"failure_type": "none"}')
    done = in_process(cli.main, ["score", str(tmp_path), "--json"], capfd)
    assert done.returncode == 0, done.stderr
    expected = _made_by("zagi", bundled_airframe_path("zagi"))
    assert json.loads(done.stdout)["provenance"] == expected


def test_fleet_rows_name_the_airframe_and_resume_only_the_same(flight, tmp_path) -> None:
    tlog, mine = flight
    logs, out = tmp_path / "logs", tmp_path / "out"
    logs.mkdir()
    (logs / tlog.name).write_bytes(tlog.read_bytes())
    config = load_config()
    run_fleet([logs], out, config, workers=1)
    (row,) = pq.read_table(out / FLIGHTS_FILE).to_pylist()
    bundled = _made_by("zagi", bundled_airframe_path("zagi"))
    assert {k: row[k] for k in bundled} == bundled
    assert run_fleet([logs], out, config, workers=1, resume=True).skipped == 1
    other = {**config, "airframe": {**config["airframe"], "name": str(mine)}}
    again = run_fleet([logs], out, other, workers=1, resume=True)  # another airframe file
    assert again.skipped == 0 and len(again.results) == 1
    (row,) = pq.read_table(out / FLIGHTS_FILE).to_pylist()
    assert {k: row[k] for k in bundled} == _made_by(str(mine), mine)


def test_every_rerun_segment_names_the_airframe(flight, tmp_path) -> None:
    from _replay_support import replay, zagi_layout

    from fdi_service.outputs.rerun_log import RerunConfig, RerunLogger
    from fdi_service.provenance import for_airframe

    rerun = BIN / "rerun"
    if not rerun.exists():
        pytest.skip("the rerun CLI of rerun-sdk is not installed in this environment")
    tlog, _ = flight
    _, steps = replay(tlog)
    made_by = for_airframe("zagi")
    config = RerunConfig(segment_minutes=0.01)  # a new segment every 0.6 s of flight
    logger = RerunLogger(
        config, layout=zagi_layout(), save=tmp_path / "seg.rrd", provenance=made_by
    )
    for step in steps[:20]:
        logger.log_step(step)
    logger.close()
    assert len(logger.segments) >= 3
    for segment in (logger.segments[0], logger.segments[-1]):
        printed = subprocess.run(
            [str(rerun), "rrd", "print", "-vvv", str(segment)],
            capture_output=True, text=True, timeout=60, check=True,
        ).stdout  # fmt: skip
        assert f"[{made_by.airframe_sha256}]" in printed, segment


@pytest.mark.parametrize(
    "command",
    [
        ["reproduce", "--json"],
        ["evaluate", "--runs", "2", "--steps", "200", "--workers", "1", "--json"],
    ],
)
def test_paper_and_monte_carlo_documents_name_the_airframe(command, capsys) -> None:
    from fdi_service.cli import main

    assert main(command) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["provenance"] == _made_by("zagi", bundled_airframe_path("zagi"))
