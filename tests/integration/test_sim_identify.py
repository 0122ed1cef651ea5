"""The identification pipeline on the simulator: an envelope flight identifies from its own
parameters (elevons split), runs are seeded, and the fault site decides what the log shows."""

from __future__ import annotations

import json
import tomllib

from fdi_service import cli as fdi_cli
from fdi_service.mavlink import dialect as dialect_mod
from sim_bridge import IDENTIFY_CONFIG, cli
from sim_bridge.tlog import read_tlog


def fly(tmp_path, name, *extra, duration="90"):
    tlog, truth = tmp_path / f"{name}.tlog", tmp_path / f"{name}.jsonl"
    argv = ["run", "--fast", "--udp", "off", "--quiet", "--fidelity", "nonlinear",
            "--excitation", "envelope", "--duration", duration, "--seed", "3",
            "--tlog", str(tlog), "--truth", str(truth), *extra]  # fmt: skip
    assert cli.main(argv) == 0
    return tlog, truth


def test_identify_finds_the_elevon_map_from_the_parameters(tmp_path, capsys):
    tlog, _ = fly(tmp_path, "nominal")
    out = tmp_path / "sim.toml"
    argv = ["identify", str(tlog), "--config", str(IDENTIFY_CONFIG), "--out", str(out), "--json"]
    assert fdi_cli.main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    doc = tomllib.loads(out.read_text())
    assert doc["servos"] == {"1": "elevon_left", "2": "elevon_right", "3": "throttle"}
    assert doc["provenance"]["servo_map_source"] == "parameters"
    assert {c["name"] for c in doc["command_path"]["channel"]} == {
        "elevator",
        "aileron",
        "throttle",
    }
    assert doc["command_path"]["modes"] == [10]  # AUTO, from the heartbeat
    assert set(report["channels"]) == {"elevator", "aileron", "throttle"}


def test_envelope_run_is_deterministic_and_flies_a_range(tmp_path):
    a, truth = fly(tmp_path, "a", duration="60")
    b, _ = fly(tmp_path, "b", duration="60")
    assert a.read_bytes() == b.read_bytes()
    c, _ = fly(tmp_path, "c", "--seed", "4", duration="60")
    assert c.read_bytes() != a.read_bytes()
    navs = [
        m for _, m in read_tlog(a, dialect_mod.load()) if m.get_type() == "NAV_CONTROLLER_OUTPUT"
    ]
    assert len(navs) == 601
    assert max(abs(m.nav_roll) for m in navs) > 5  # degrees: it turns
    rows = [json.loads(line) for line in truth.read_text().splitlines()[1:]]
    assert any(r.get("wind_ned") and abs(r["wind_ned"][2]) > 0.05 for r in rows)  # turbulence


def test_fault_site_decides_whether_the_servo_output_shows_the_failure(tmp_path):
    throttle = {}
    for site in ("actuator", "autopilot"):
        tlog, _ = fly(tmp_path, site, "--fault", "hardover:throttle:0@20-", "--fault-site", site,
                      duration="30")  # fmt: skip
        raws = [(t, m.servo3_raw) for t, m in read_tlog(tlog, dialect_mod.load())
                if m.get_type() == "SERVO_OUTPUT_RAW"]  # fmt: skip
        throttle[site] = [pwm for t, pwm in raws[-50:]]
    assert set(throttle["autopilot"]) == {1000}  # the failed output, as in the ALFA logs
    assert min(throttle["actuator"]) > 1000  # the command: the loop asks for power
