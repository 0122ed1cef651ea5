"""sim-bridge end to end on files and loopback: tlog contents, faults vs truth, determinism, CLI.

Runs are short (10-20 s simulated, --fast) and in-process where no socket is involved; the
loopback tests bind 127.0.0.1 only and bound every wait.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from fdi_service.airframes import load_airframe
from fdi_service.mavlink import dialect as dialect_mod
from fdi_service.model.observables import Observables, measurement_from_observables
from sim_bridge import cli
from sim_bridge.faults import bundled_scenarios, parse_fault
from sim_bridge.telemetry import MESSAGES
from sim_bridge.tlog import read_tlog
from tests._cli import in_process

ROOT = Path(__file__).resolve().parents[2]
EPOCH = 1767225600.0
DT = 0.1
NAMES = ("u", "w", "q", "theta", "h", "beta", "p", "r", "phi")
# decoding tolerance per channel: float32 fields, AOA/SSA in degrees, altitude in whole mm
ATOL = np.array([1e-4, 1e-4, 1e-6, 1e-6, 1e-3, 1e-6, 1e-6, 1e-6, 1e-6])


@pytest.fixture(scope="module")
def dialect():
    return dialect_mod.load()


@pytest.fixture(scope="module")
def airframe():
    return load_airframe("zagi")


def simulate(tmp_path: Path, tag: str, *extra: str, duration: float = 10.0):
    tlog, truth = tmp_path / f"{tag}.tlog", tmp_path / f"{tag}.jsonl"
    argv = ["run", "--fast", "--udp", "off", "--duration", str(duration), "--seed", "5",
            "--tlog", str(tlog), "--truth", str(truth), "--quiet", *extra]  # fmt: skip
    assert cli.main(argv) == 0
    lines = truth.read_text().splitlines()
    header = json.loads(lines[0])["header"]
    rows = [json.loads(line) for line in lines[1:]]
    return header, rows, tlog


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The fault-free run the fault tests compare with (read only): (header, rows, tlog)."""
    return simulate(tmp_path_factory.mktemp("base"), "base")


def by_step(records):
    steps: dict[int, dict[str, object]] = defaultdict(dict)
    for stamp, msg in records:
        steps[round((stamp - EPOCH) / DT)][msg.get_type()] = msg
    return steps


def received_z(records, trim) -> np.ndarray:
    """What a receiver reconstructs per step from the fields (NaN where a field is missing)."""
    steps = by_step(records)
    z = np.full((max(steps) + 1, 9), np.nan)
    for j, msgs in steps.items():
        att, imu, hud = msgs.get("ATTITUDE"), msgs.get("HIGHRES_IMU"), msgs.get("VFR_HUD")
        aoa, gpi = msgs.get("AOA_SSA"), msgs.get("GLOBAL_POSITION_INT")
        nan = math.nan
        obs = Observables(
            airspeed=hud.airspeed if hud else nan,
            alpha=math.radians(aoa.AOA) if aoa else nan,
            beta=math.radians(aoa.SSA) if aoa else nan,
            roll=att.roll if att else nan,
            pitch=att.pitch if att else nan,
            p=imu.xgyro if imu else nan,
            q=imu.ygyro if imu else nan,
            r=imu.zgyro if imu else nan,
            altitude=gpi.alt / 1000.0 if gpi else nan,
        )
        z[j] = measurement_from_observables(obs, trim)
    return z


def column(rows, key) -> np.ndarray:
    names = NAMES if key not in ("commanded", "applied", "commanded_input", "applied_input") else (
        "elevator", "throttle", "aileron", "rudder")  # fmt: skip
    return np.array([[np.nan if r[key][n] is None else r[key][n] for n in names] for r in rows])


def test_tlog_decodes_with_rates_and_units(tmp_path, dialect, airframe):
    header, rows, tlog = simulate(tmp_path, "base", "--rate", "LOCAL_POSITION_NED=2")
    records = read_tlog(tlog, dialect)
    assert header["rates_hz"]["LOCAL_POSITION_NED"] == 2 and len(rows) == 101
    seqs = [msg.get_seq() for _, msg in records]
    assert seqs == [i % 256 for i in range(len(records))]  # no gaps for the receiver to count
    counts = defaultdict(int)
    for _, msg in records:
        counts[msg.get_type()] += 1
    # 10 s at dt 0.1 = steps 0..100: 101 sends at 10 Hz, 11 at 1 Hz, 21 at 2 Hz
    for name in ("ATTITUDE", "HIGHRES_IMU", "GLOBAL_POSITION_INT", "VFR_HUD", "AOA_SSA",
                 "SERVO_OUTPUT_RAW"):  # fmt: skip
        assert counts[name] == 101, name
    assert counts["LOCAL_POSITION_NED"] == 21
    for name in ("HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME"):
        assert counts[name] == 11, name
    steps = by_step(records)
    trim = airframe.linear_model().trim
    for j in (0, 37, 100):
        m = steps[j]
        t_ms = round(j * DT * 1000)
        assert m["ATTITUDE"].time_boot_ms == t_ms and m["GLOBAL_POSITION_INT"].time_boot_ms == t_ms
        assert m["HIGHRES_IMU"].time_usec == t_ms * 1000 == m["AOA_SSA"].time_usec
        assert m["SERVO_OUTPUT_RAW"].time_usec == t_ms * 1000
        assert abs(m["ATTITUDE"].pitch - trim.alpha) < 0.2  # rad: pitch = alpha0 + theta_s
        assert abs(m["AOA_SSA"].AOA - math.degrees(trim.alpha)) < 10  # degrees
        assert abs(m["VFR_HUD"].airspeed - 12.0) < 3  # m/s
        assert abs(m["GLOBAL_POSITION_INT"].alt - 1000 * trim.altitude) < 5000  # mm
        assert abs(m["GLOBAL_POSITION_INT"].relative_alt - 100_000) < 5000  # mm above home
        assert 1000 <= m["SERVO_OUTPUT_RAW"].servo1_raw <= 2000
        assert m["SERVO_OUTPUT_RAW"].servo4_raw == 0  # the ZAGI has no rudder servo
    hb = steps[0]["HEARTBEAT"]
    assert (
        hb.type == dialect.MAV_TYPE_FIXED_WING
        and hb.autopilot == dialect.MAV_AUTOPILOT_ARDUPILOTMEGA
    )
    assert steps[10]["SYSTEM_TIME"].time_unix_usec == round((EPOCH + 1.0) * 1e6)
    # the standard tool reads it too
    dump = subprocess.run(
        [str(Path(sys.executable).with_name("mavlogdump.py")), "--types", "AOA_SSA", str(tlog)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert dump.returncode == 0, dump.stderr
    lines = [line for line in dump.stdout.splitlines() if "AOA_SSA" in line]
    assert len(lines) == 101 and "2026-01-01 00:00:00" in lines[0]


def test_fields_carry_exactly_the_sent_channels(dialect, airframe, base):
    _, rows, tlog = base
    z = received_z(read_tlog(tlog, dialect), airframe.linear_model().trim)
    sent, true, noise = column(rows, "z_sent"), column(rows, "z_true"), column(rows, "noise")
    assert np.all(np.abs(z - sent) <= ATOL)
    np.testing.assert_allclose(sent, true + noise, atol=1e-12)
    # servo PWM in the log decodes to the commanded controls the plant was given
    steps = by_step(read_tlog(tlog, dialect))
    mapping = airframe.mavlink
    for j in (0, 50, 100):
        s = steps[j]["SERVO_OUTPUT_RAW"]
        pwm = {k: getattr(s, f"servo{k}_raw") for k in (1, 2, 3)}
        np.testing.assert_allclose(
            mapping.controls_from_servo_pwm(pwm), column(rows, "commanded")[j]
        )


def test_same_seed_same_bytes(tmp_path):
    _, _, a = simulate(tmp_path, "a", "--fault", "spike:q:0.2@2-6")
    _, _, b = simulate(tmp_path, "b", "--fault", "spike:q:0.2@2-6")
    assert a.read_bytes() == b.read_bytes()
    assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes()
    cli.main(["run", "--fast", "--udp", "off", "--duration", "10", "--seed", "6", "--quiet",
              "--tlog", str(tmp_path / "c.tlog"), "--fault", "spike:q:0.2@2-6"])  # fmt: skip
    assert (tmp_path / "c.tlog").read_bytes() != a.read_bytes()


SENSOR_CASES = {
    "bias:theta:2@3-6": lambda d, base, rows: np.allclose(d, 2.0, atol=1e-6),
    "noise:q:10@3-6": lambda d, base, rows: np.allclose(
        d, 9 * column(rows, "noise")[:, 2][W], atol=1e-6
    ),
    "drift:h:0.5@3-6": lambda d, base, rows: np.allclose(
        d, 0.5 * (np.arange(101)[W] * DT - 3), atol=2e-3
    ),
    "stuck:phi@3-6": lambda d, base, rows: np.allclose(d + base, base[0], atol=1e-6),
    "spike:p:0.3@3-6": lambda d, base, rows: np.all(
        np.isclose(np.abs(d), 0.3, atol=1e-6) | np.isclose(d, 0, atol=1e-6)
    ),
}
W = np.array([3 - 1e-9 <= j * DT <= 6 + 1e-9 for j in range(101)])  # the window, steps 30..60


@pytest.mark.parametrize("spec", list(SENSOR_CASES))
def test_sensor_fault_appears_in_its_window_and_channel_only(
    tmp_path, dialect, airframe, base, spec
):
    trim = airframe.linear_model().trim
    _, base_rows, base_tlog = base
    _, rows, tlog = simulate(tmp_path, "fault", "--fault", spec)
    z0 = received_z(read_tlog(base_tlog, dialect), trim)
    z1 = received_z(read_tlog(tlog, dialect), trim)
    fault = parse_fault(spec)
    ch = fault.channel
    # the truth file marks the fault active exactly in the window
    active = np.array([any(f["spec"] == fault.spec for f in r["faults"]) for r in rows])
    np.testing.assert_array_equal(active, W)
    # the plant is untouched by a sensor fault
    np.testing.assert_array_equal(column(rows, "state"), column(base_rows, "state"))
    diff = z1 - z0
    assert SENSOR_CASES[spec](diff[W, ch], z0[W, ch], rows), spec
    if fault.kind in ("bias", "noise", "drift"):
        assert np.all(np.abs(diff[W, ch][1:]) > 1e-5)  # (a drift starts from zero)
    others = np.ones(9, bool)
    others[ch] = False
    assert np.all(np.abs(diff[:, others]) <= 2 * ATOL[others])
    assert np.all(np.abs(diff[~W, ch]) <= 2 * ATOL[ch])


def test_dropout_stops_the_fields_in_its_window(tmp_path, dialect, airframe):
    _, _, tlog = simulate(tmp_path, "drop", "--fault", "dropout:h@3-6", "--fault",
                             "dropout:theta@3-6", "--allow-overlapping-faults")  # fmt: skip
    steps = by_step(read_tlog(tlog, dialect))
    for j in range(101):
        gpi, hud, att = (steps[j].get(n) for n in ("GLOBAL_POSITION_INT", "VFR_HUD", "ATTITUDE"))
        assert (gpi is None) == W[j]  # integer altitude field: the message stops
        assert math.isnan(hud.alt) == W[j] and math.isnan(att.pitch) == W[j]
        assert not math.isnan(att.roll) and not math.isnan(hud.airspeed)
        sys_status = steps[j].get("SYS_STATUS")
        if sys_status is not None:
            assert bool(sys_status.onboard_control_sensors_health & 8) != W[j]  # baro health
    z = received_z(read_tlog(tlog, dialect), airframe.linear_model().trim)
    assert np.all(np.isnan(z[W][:, [3, 4]])) and not np.any(np.isnan(z[~W]))
    assert not np.any(np.isnan(z[:, [0, 1, 2, 5, 6, 7, 8]]))


ACTUATOR_CASES = ["loe:elevator:0.001@3-6", "stuck:aileron@3-6", "hardover:elevator:-0.45@3-6",
                  "float:elevator:0.01@3-6", "hardover:throttle:1@3-6"]  # fmt: skip


@pytest.mark.parametrize("spec", ACTUATOR_CASES)
def test_actuator_fault_changes_the_plant_not_the_servo_output(tmp_path, dialect, base, spec):
    _, base_rows, _ = base
    _, rows, tlog = simulate(tmp_path, "fault", "--fault", spec)
    fault = parse_fault(spec)
    k = fault.channel
    cmd, app = column(rows, "commanded"), column(rows, "applied")
    assert np.all(cmd[~W] == app[~W])  # outside the window the plant gets the command
    if fault.kind == "loe":
        trim_e = cmd[0, 0] - column(rows, "commanded_input")[0, 0]
        np.testing.assert_allclose(app[W, k] - trim_e, 0.001 * (cmd[W, k] - trim_e))
    elif fault.kind == "hardover":
        assert np.all(app[W, k] == fault.magnitude)
    elif fault.kind == "stuck":
        assert np.all(app[W, k] == cmd[29, k])
    assert np.any(np.abs(app[W, k] - cmd[W, k]) > 1e-4)
    assert np.all(np.delete(app, k, axis=1) == np.delete(cmd, k, axis=1))
    # SERVO_OUTPUT_RAW still carries the command
    steps = by_step(read_tlog(tlog, dialect))
    for j in range(101):
        assert rows[j]["servo_pwm"]["1"] == steps[j]["SERVO_OUTPUT_RAW"].servo1_raw
    # the state is the fault-free one up to the first faulty step, then it departs
    x0, x1 = column(base_rows, "state"), column(rows, "state")
    np.testing.assert_array_equal(x0[:31], x1[:31])
    assert np.max(np.abs(x1[31:62] - x0[31:62])) > 1e-3


def test_linear_plant_matches_the_filter_model_step_for_step(tmp_path, dialect, airframe):
    model = airframe.linear_model()
    _, rows, tlog = simulate(tmp_path, "lin", "--no-process-noise", duration=20)
    x, u = column(rows, "state"), column(rows, "applied_input")
    pred = x[:-1] @ model.A.T + u[:-1] @ model.B.T
    np.testing.assert_allclose(x[1:], pred, atol=1e-12)
    assert np.ptp(u[:, 0]) > 0.03  # the excitation moves the elevator
    # the input a receiver decodes from SERVO_OUTPUT_RAW at t_j is the one applied from t_j
    steps = by_step(read_tlog(tlog, dialect))
    for j in range(0, 200, 7):
        s = steps[j]["SERVO_OUTPUT_RAW"]
        ctrl = model.trim.inputs() * 0 + airframe.mavlink.controls_from_servo_pwm(
            {k: getattr(s, f"servo{k}_raw") for k in (1, 2, 3)}
        )
        np.testing.assert_allclose(ctrl - model.trim.inputs(), u[j], atol=1e-12)
    # with process noise on, the residual x(j+1) - A x - B u has the covariance G Q G^T
    _, rows, _ = simulate(tmp_path, "noisy", duration=100)
    x, u = column(rows, "state"), column(rows, "applied_input")
    resid = x[1:] - x[:-1] @ model.A.T - u[:-1] @ model.B.T
    ratio = resid.var(axis=0) / np.diag(model.process_noise)
    assert np.all((ratio > 0.8) & (ratio < 1.2)), ratio


def test_measurement_noise_has_the_airframe_R(tmp_path, airframe):
    _, rows, _ = simulate(tmp_path, "noise", duration=100)
    v = column(rows, "noise")
    ratio = v.var(axis=0) / np.diag(airframe.linear_model().R)
    assert np.all((ratio > 0.8) & (ratio < 1.2)), ratio  # 1001 samples: +-4.5 % one sigma


def test_nonlinear_plant_flies_near_trim(tmp_path, airframe):
    _, rows, _ = simulate(tmp_path, "nl", "--fidelity", "nonlinear", duration=20)
    x = column(rows, "state")
    assert np.all(np.abs(x) < [2.0, 1.5, 0.6, 0.15, 3.0, 0.15, 0.6, 0.2, 0.2])
    assert "state12" in rows[0]


# ---- command line and sockets ------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--fault", "bias:theta@1-2"], "needs a magnitude"),
        (["--fault", "nosuch:theta:1@1-2"], "kind 'nosuch' is not known"),
        (["--scenario", "nosuch"], "no such file or bundled scenario"),
        (["--rate", "ATTITUDE=3"], "not 1/(k*dt)"),
        (["--rate", "FOO=1"], "unknown message"),
        (["--udp", "localhost"], "expected HOST:PORT"),
        (["--duration", "-1"], "--duration"),
        (["--airframe", "/nonexistent/x.toml"], "cannot be read"),
        (["--fault", "hardover:elevator:0.6@1-2"], "beyond the surface travel +-0.5236 rad"),
        (["--airframe", "example_direct"], "needs those states and H = I"),
        (["--excitation", "envelope"], "needs --fidelity nonlinear"),
        (["--turbulence", "0.5"], "--turbulence is for --excitation envelope"),
        (["--fidelity", "nonlinear", "--excitation", "envelope", "--turbulence", "-1"], ">= 0"),
        (["--fault", "bias:q:1@-1-2"], "start must be a finite time >= 0 s, got '-1'"),
        (
            ["--fault", "bias:q:1@1-5", "--fault", "bias:p:1@4-6"],
            "overlap in time: the monitor isolates one fault at a time",
        ),
    ],
)
def test_bad_input_is_refused_before_anything_runs(tmp_path, capsys, args, needle):
    tlog = tmp_path / "x.tlog"
    rc = cli.main(["run", "--fast", "--udp", "off", "--tlog", str(tlog), *args])
    assert rc == 2
    assert needle in capsys.readouterr().err
    assert not tlog.exists()


def test_bad_scenario_file_names_the_field(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text('[[fault]]\nkind = "bias"\ntarget = "theta"\nmagnitude = 1\nstrat = 3\n')
    assert cli.main(["run", "--fast", "--udp", "off", "--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert "fault[0]: unknown key(s) strat" in err and str(path) in err


@pytest.mark.network
def test_socket_errors_exit_nonzero_with_a_clear_message(tmp_path, capsys):
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    try:
        port = holder.getsockname()[1]
        rc = cli.main(["run", "--fast", "--duration", "1", "--bind", f"127.0.0.1:{port}"])
        assert rc == 1 and "address already in use" in capsys.readouterr().err
    finally:
        holder.close()
    rc = cli.main(["run", "--fast", "--duration", "1", "--udp", "no-such-host.invalid:14550"])
    assert rc == 1 and "cannot resolve host" in capsys.readouterr().err
    tlog = tmp_path / "x.tlog"  # broadcast without SO_BROADCAST: refused before the first step
    rc = cli.main(["run", "--fast", "--duration", "1", "--udp", "255.255.255.255:14550",
                   "--tlog", str(tlog)])  # fmt: skip
    assert rc == 1 and "cannot send there" in capsys.readouterr().err and not tlog.exists()


@pytest.mark.network
def test_live_udp_sends_and_receives_alerts(dialect, capfd):
    """Real UDP on loopback: the simulator's datagrams decode; a STATUSTEXT sent back is
    printed and satisfies --expect; an alert that never comes makes it exit 3 (the command run
    in this process: tests/_cli.py)."""
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(10)
    port = gcs.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "run", "--speed", "4", "--duration", "4",
         "--udp", f"127.0.0.1:{port}", "--bind", "127.0.0.1:0",
         "--expect", "sensor fault.*theta@3.5", "--expect-timeout", "2"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        mav = dialect.MAVLink(None, srcSystem=1, srcComponent=191)
        types, peer = set(), None
        while not set(MESSAGES) <= types:
            data, peer = gcs.recvfrom(65535)
            for msg in mav.parse_buffer(data) or []:
                types.add(msg.get_type())
        reply = mav.statustext_encode(4, b"FDI: sensor fault isolated: theta").pack(mav)
        gcs.sendto(reply, peer)
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
        gcs.close()
    assert proc.returncode == 0, err
    assert "STATUSTEXT sev=4 FDI: sensor fault isolated: theta" in out
    assert "met at" in out
    # nobody answers: the expectation fails and the exit code says so
    argv = ["run", "--fast", "--duration", "1", "--udp", "127.0.0.1:9", "--expect", "never",
            "--expect-timeout", "0.3"]  # fmt: skip
    res = in_process(cli.main, argv, capfd)
    assert res.returncode == 3 and "did not arrive" in res.stderr


def test_list_and_scenario_plus_command_line_faults(tmp_path, capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    assert "paper_bias       bias:theta:2@30-60" in out and "hardover" in out
    header, rows, _ = simulate(tmp_path, "mix", "--scenario", "paper_noise", "--fault",
                               "loe:aileron:0.5@1-2")  # fmt: skip
    assert [f["spec"] for f in header["faults"]] == ["noise:theta:10@30-60", "loe:aileron:0.5@1-2"]
    assert header["duration_s"] == 10.0 and header["scenario"] == "paper_noise"
    assert [f["spec"] for f in rows[15]["faults"]] == ["loe:aileron:0.5@1-2"]
    for name in bundled_scenarios():  # every bundled scenario passes validation and runs
        header, rows, _ = simulate(tmp_path, name, "--scenario", name, duration=1)
        assert header["scenario"] == name and len(rows) == 11


@pytest.mark.parametrize(
    ("target", "lost"),
    [("u", {"u", "w"}), ("w", {"u", "w"}), ("beta", {"u", "w", "beta"}), ("p", {"p", "r"}),
     ("q", {"q"}), ("phi", {"phi"})],
)  # fmt: skip
def test_dropout_of_coupled_channels(tmp_path, dialect, airframe, target, lost):
    """u, w come from airspeed + AOA + SSA together, and the stability-axis p, r from both body
    gyros: a receiver loses exactly these channels while the dropout lasts."""
    _, _, tlog = simulate(tmp_path, "drop", "--fault", f"dropout:{target}@3-6")
    z = received_z(read_tlog(tlog, dialect), airframe.linear_model().trim)
    gone = [NAMES.index(n) for n in sorted(lost)]
    kept = [i for i in range(9) if i not in gone]
    assert np.all(np.isnan(z[W][:, gone])) and not np.any(np.isnan(z[~W]))
    assert not np.any(np.isnan(z[:, kept]))
