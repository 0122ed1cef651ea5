"""Robustness figures of the link and the monitor, measured on loopback (127.0.0.1 only),
printed, not asserted.

``python -m fdi_service.evaluation.robustness [--quick] [--seed S] [--json]``

Every scenario is real: simulator logs from ``sim-bridge`` (a pitch-rate q sensor bias of
0.05 rad/s from 20 s to 40 s, or no fault), real MAVLink 2 frames and signatures (pymavlink),
the service on real UDP sockets, real .tlog bytes replayed. Each figure is printed beside its
target; nothing here decides pass or fail for a test. ``--quick`` runs short versions (the test
suite runs it); the full run takes several minutes on one core.

- spoofing: 1000 unsigned ATTITUDE frames with the autopilot's ids and random content (stamps
  included) among a signed stream, with require_signing; and 150 stamp-0 frames, no signing.
- frame loss 1 %, 5 %, 10 % of all frames, neighbour swaps (reordering) and duplicates in
  replayed .tlog bytes: false alarms (an alarm before the fault, or naming another channel,
  or any alarm in a fault-free log) and whether q was found.
- flood: foreign-id frames at 25,000/s (and as fast as this process sends) into a running
  ``fdi-service run`` fed by the simulator at real time: the autopilot's frames lost (sequence
  gaps), false alarms, and whether the service reported the loss.
- memory: resident set size of the monitor with the Rerun .rrd sink and the event report over
  hours of simulated flight (messages of a 50 s log replayed with shifted boot times).
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fdi_service.ingest.tlog import tlog_bytes, tlog_records

FAULT = "bias:q:0.05@20-40"
FAULT_START_S = 20.0
KEY = hashlib.sha256(b"robustness passphrase").digest()
Record = tuple[int, bytes]  # (.tlog stamp in microseconds, MAVLink frame)


# -- logs ---------------------------------------------------------------------------------------
def sim_log(folder: Path, name: str, duration: float, *args: str) -> Path:
    """A .tlog of the simulator (no UDP) with ``args`` (faults, seed)."""
    tlog = folder / f"{name}.tlog"
    cmd = [sys.executable, "-m", "sim_bridge.cli", "run", "--fast", "--udp", "off", "--quiet"]
    cmd += ["--duration", str(duration), "--tlog", str(tlog), *args]
    subprocess.run(cmd, check=True, timeout=600, capture_output=True)
    return tlog


def alarms(events: list[dict[str, Any]], faulty: bool) -> tuple[int, bool]:
    """(false alarms, q found) of a run's events (``time_s`` from the start of the log)."""
    false = 0
    found = False
    for event in events:
        if event["type"] == "isolated" and event["channel"] == "q" and faulty:
            found = True
        elif event["type"] == "detected":
            if not faulty or event["time_s"] < FAULT_START_S:
                false += 1
        elif event["type"] == "isolated" and event["channel"] != "q":
            false += 1
    return false, found


# -- frame loss, reordering, duplicates (replayed) -------------------------------------------
def damaged(records: list[Record], kind: str, rate: float, rng: random.Random) -> list[Record]:
    if kind == "drop":
        return [r for r in records if rng.random() >= rate]
    out = list(records)
    if kind == "swap":  # neighbours exchanged: frames arrive out of order
        for i in range(len(out) - 1):
            if rng.random() < rate:
                out[i], out[i + 1] = out[i + 1], out[i]
        return out
    if kind == "duplicate":
        return [r for rec in out for r in ([rec, rec] if rng.random() < rate else [rec])]
    raise ValueError(kind)


def replay_events(data: bytes, folder: Path) -> list[dict[str, Any]]:
    from fdi_service.replay import replay_log

    path = folder / "damaged.tlog"
    path.write_bytes(data)
    return replay_log(path).report["events"]


LOSS_CASES = (("drop", 0.01), ("drop", 0.05), ("drop", 0.10), ("swap", 0.02), ("duplicate", 0.02))


def loss_figures(
    logs: dict[str, list[Record]],
    runs: int,
    seed: int,
    folder: Path,
    cases: tuple[tuple[str, float], ...] = LOSS_CASES,
) -> list[dict]:
    rows = []
    for kind, rate in cases:
        for name, records in logs.items():
            faulty = name == "q"
            false_runs, found = 0, 0
            for run in range(runs):
                rng = random.Random(seed * 1000 + run)
                events = replay_events(tlog_bytes(damaged(records, kind, rate, rng)), folder)
                false, ok = alarms(events, faulty)
                false_runs += false > 0
                found += ok
            rows.append(
                {"kind": kind, "rate": rate, "log": name, "runs": runs,
                 "runs_with_false_alarms": false_runs, "q_found": found if faulty else None}
            )  # fmt: skip
    return rows


# -- the service in this process (spoofing) --------------------------------------------------
def signed(module: Any, frames: list[bytes], key: bytes) -> list[bytes]:
    from fdi_service.mavlink.codec import Codec
    from fdi_service.mavlink.signing import Signing

    codec, mav = Codec(module), module.MAVLink(None, srcSystem=1, srcComponent=1)
    Signing(key).apply(mav)
    out = []
    for msg in (m for f in frames for m in codec.feed(f)):
        mav.seq = msg.get_seq()
        out.append(bytes(msg.pack(mav)))
    return out


def spoof_frames(module: Any, count: int, rng: random.Random, stamp: int | None) -> list[bytes]:
    """Unsigned ATTITUDE frames with the autopilot's ids: random content, stamp 0 or random."""
    mav = module.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for _ in range(count):
        boot = rng.randrange(2**32) if stamp is None else stamp
        values = [rng.uniform(-3.0, 3.0) for _ in range(6)] if stamp is None else [0.0] * 6
        out.append(bytes(module.MAVLink_attitude_message(boot, *values).pack(mav)))
    return out


def interleave(good: list[bytes], bad: list[bytes]) -> list[bytes]:
    every = max(1, len(good) // max(1, len(bad)))
    out, bad = [], list(bad)
    for i, frame in enumerate(good):
        out.append(frame)
        if i % every == every - 1 and bad:
            out.append(bad.pop())
    return out + bad


async def serve_frames(module: Any, config: dict, datagrams: list[bytes]) -> tuple[dict, list]:
    """Run the service on 127.0.0.1, send ``datagrams`` to it (paced so the socket buffer never
    overflows), stop it; returns its summary and its events (time_s from the first step)."""
    from fdi_service.service import Service

    config["link"].update(connect="udpin:127.0.0.1:0", out=[])
    config["outputs"]["print_alerts"] = False
    service = Service(config, module=module)
    events: list[dict[str, Any]] = []
    origin: list[float] = []

    class Events:
        def log(self, step: Any) -> None:
            origin.append(step.boot_time_s) if not origin else None
            for e in step.step.events:
                events.append({"type": e.type, "channel": e.channel,
                               "time_s": step.boot_time_s - origin[0]})  # fmt: skip

        def close(self) -> None:
            pass

    service.sinks.append(Events())
    stop = asyncio.Event()
    task = asyncio.create_task(service.run(stop))
    await asyncio.wait_for(service.started.wait(), 5)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = service.source.local_address
    loop = asyncio.get_running_loop()
    try:
        for i, frame in enumerate(datagrams):
            sock.sendto(frame, target)
            if i % 20 == 19:
                deadline = loop.time() + 5
                while service.source.stats.reads <= i and loop.time() < deadline:
                    await asyncio.sleep(0.0005)
        await asyncio.sleep(0.3)
    finally:
        stop.set()
        summary = await asyncio.wait_for(task, 20)
        sock.close()
    return summary, events


def spoof_figures(module: Any, q: list[bytes], key_file: Path, seed: int, count: int) -> list:
    from fdi_service.config import load_config

    rng = random.Random(seed)
    config = load_config()
    config["link"].update(signing_key=str(key_file), require_signing=True)
    stream = interleave(signed(module, q, KEY), spoof_frames(module, count, rng, None))
    summary, events = asyncio.run(serve_frames(module, config, stream))
    signed_row = _spoof_row("signed, require_signing", count, summary, events)
    stream = interleave(q, spoof_frames(module, 150, rng, 0))
    summary, events = asyncio.run(serve_frames(module, load_config(), stream))
    return [signed_row, _spoof_row("unsigned, stamp 0", 150, summary, events)]


def _spoof_row(name: str, count: int, summary: dict, events: list) -> dict[str, Any]:
    false, found = alarms(events, faulty=True)
    return {"case": name, "spoofed": count, "restarts": summary["monitor"]["restarts"],
            "false_alarms": false, "q_found": found, "refused": summary["refused"]}  # fmt: skip


# -- flood: processes on loopback ---------------------------------------------------------------
FLOODER = r"""
import os, socket, sys, time
os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as m
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
mav = m.MAVLink(None, srcSystem=2, srcComponent=1)
att = m.MAVLink_attitude_message
frames = [bytes(att(i, .1, .2, .3, .4, .5, .6).pack(mav)) for i in range(256)]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
target, sent, start = ("127.0.0.1", port), 0, time.monotonic()
while (now := time.monotonic() - start) < seconds:
    due = int(now * rate) if rate > 0 else sent + 64
    while sent < due:
        try:
            s.sendto(frames[sent & 255], target)
        except OSError:
            pass
        sent += 1
    if rate > 0:
        time.sleep(0.001)
print(sent)
"""


def flood_run(folder: Path, seconds: float, rate: float) -> dict[str, Any]:
    """``fdi-service run`` fed by sim-bridge at real time for ``seconds`` of fault-free
    flight, with ``rate`` foreign frames/s (0: as fast as possible) from another process."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    report = folder / f"flood-{rate:g}.json"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    service = subprocess.Popen(
        [sys.executable, "-m", "fdi_service.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
         "--report", str(report), "--summary-json", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
    )  # fmt: skip
    procs = [service]
    try:
        _wait_for_line(service, "monitoring", 30)
        sim = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.cli", "run", "--duration", str(seconds + 2),
             "--udp", f"127.0.0.1:{port}", "--quiet", "--seed", "3"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        )  # fmt: skip
        procs.append(sim)
        time.sleep(1.0)
        flooder = subprocess.run(
            [sys.executable, "-c", FLOODER, str(port), str(rate), str(seconds)],
            capture_output=True, text=True, timeout=seconds + 60,
        )  # fmt: skip
        sim.wait(seconds + 60)
        service.send_signal(signal.SIGTERM)
        out, _ = service.communicate(timeout=30)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
    summary = json.loads(out.strip().splitlines()[-1])
    events = json.loads(report.read_text())["events"]
    got, lost = summary["autopilot_frames"], summary["autopilot_frames_lost"]
    false, _ = alarms(events, faulty=False)
    sent = int(flooder.stdout.strip() or 0)
    dropouts = sum(1 for e in events if e["type"] == "dropout")  # channels left out, not faults
    return {"rate_asked": rate, "foreign_sent_per_s": round(sent / seconds), "seconds": seconds,
            "autopilot_lost_percent": round(100.0 * lost / max(1, got + lost), 2),
            "false_alarms": false, "loss_reports": summary["loss_reports"],
            "dropout_events": dropouts}  # fmt: skip


def _wait_for_line(proc: subprocess.Popen, needle: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if needle in line:
            return
        if not line and proc.poll() is not None:
            break
    raise RuntimeError(f"fdi-service did not start (no {needle!r} line)")


# -- memory over hours of flight ----------------------------------------------------------------
def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def memory_figures(
    tlog: Path, hours: float, folder: Path, segment_minutes: float = 10.0
) -> dict[str, Any]:
    """The monitor + Rerun save + event report over ``hours`` of flight: the messages of a
    fault-free log again and again, boot times shifted so the flight goes on."""
    from fdi_service.config import load_config
    from fdi_service.mavlink import dialect
    from fdi_service.monitor import make_monitor
    from fdi_service.outputs.report import EventJournal, ReportBuilder
    from fdi_service.outputs.rerun_factory import rerun_logger_for

    module = dialect.load()
    codec_mav = module.MAVLink(None)
    msgs = [codec_mav.decode(bytearray(f)) for _, f in tlog_records(tlog.read_bytes())]
    span_ms = 1000 * (max(getattr(m, "time_boot_ms", 0) for m in msgs) + 100) // 1000
    config = load_config()
    config["rerun"]["segment_minutes"] = segment_minutes
    monitor = make_monitor(config)
    rerun = rerun_logger_for(monitor, config["rerun"], save=folder / "mem.rrd")
    builder, journal = ReportBuilder(), EventJournal(folder / "mem.events.jsonl")
    samples = []
    loops = int(hours * 3600_000 / span_ms)
    per_sample = max(1, int(900_000 / span_ms))  # a sample every quarter of an hour
    now = 0.0  # the receive clock of a live link: the latest boot time seen
    for k in range(loops):
        for msg in msgs:
            _shift(msg, k * span_ms)
            now = max(now, getattr(msg, "time_boot_ms", 0) * 1e-3)
            for step in monitor.feed(msg, now):
                rerun.log_step(step)
                journal.write(builder.add(step))
            _shift(msg, -k * span_ms)
        if k % per_sample == 0 or k == loops - 1:
            samples.append((round(k * span_ms / 3600_000, 2), round(rss_mb(), 1)))
    rerun.close()
    journal.close()
    # warm-up: the first quarter of the flight (filter, caches, the first segment)
    warm = [mb for h, mb in samples if h >= min(0.25, hours / 2)] or [samples[-1][1]]
    return {"hours": hours, "rss_mb": samples, "segments": len(rerun.segments),
            "growth_mb": round(samples[-1][1] - samples[0][1], 1),
            "growth_mb_after_warmup": round(max(warm) - min(warm), 1)}  # fmt: skip


def _shift(msg: Any, ms: int) -> None:
    if hasattr(msg, "time_boot_ms"):
        msg.time_boot_ms += ms
    if hasattr(msg, "time_usec"):
        msg.time_usec = (msg.time_usec + 1000 * ms) & (
            0xFFFFFFFF if msg.get_type() == "SERVO_OUTPUT_RAW" else 0xFFFFFFFFFFFFFFFF)  # fmt: skip


# -- the whole run ------------------------------------------------------------------------------
def _say(text: str) -> None:
    print(text, flush=True)  # a long run shows each figure as it is measured


def measure(quick: bool, seed: int, out: Callable[[str], None] = _say) -> dict[str, Any]:
    from fdi_service.mavlink import dialect

    module = dialect.load()
    results: dict[str, Any] = {"quick": quick, "seed": seed}
    with tempfile.TemporaryDirectory(prefix="fdi-robustness-") as tmp:
        folder = Path(tmp)
        q = sim_log(folder, "q", 50.0, "--fault", FAULT, "--seed", str(seed))
        ok = sim_log(folder, "ok", 50.0, "--seed", str(seed + 1))
        logs = {"q": tlog_records(q.read_bytes()), "ok": tlog_records(ok.read_bytes())}
        key_file = folder / "key"
        key_file.write_text("robustness passphrase\n")
        q_frames = [f for _, f in logs["q"]]
        results["spoofing"] = spoof_figures(module, q_frames, key_file, seed, 1000)
        _print_spoofing(results["spoofing"], out)
        results["loss"] = loss_figures(logs, 2 if quick else 20, seed, folder)
        _print_loss(results["loss"], out)
        flood_s = 3.0 if quick else 30.0
        results["flood"] = [flood_run(folder, flood_s, 25_000.0), flood_run(folder, flood_s, 0.0)]
        _print_flood(results["flood"], out)
        results["memory"] = memory_figures(ok, 0.25 if quick else 3.0, folder)
        _print_memory(results["memory"], out)
    return results


def _print_spoofing(rows: list[dict], out: Callable[[str], None]) -> None:
    out("spoofing (target: 0 restarts and 0 false alarms signed; <= 1 restart unsigned; q found)")
    for r in rows:
        out(f"  {r['case']:<24} {r['spoofed']:>5} frames: restarts {r['restarts']}, false alarms "
            f"{r['false_alarms']}, q found {r['q_found']}, refused {r['refused']}")  # fmt: skip


def _print_loss(rows: list[dict], out: Callable[[str], None]) -> None:
    out("frame loss / reordering / duplicates (target: 0 runs with false alarms; q found at "
        "1 % and 5 %)")  # fmt: skip
    for r in rows:
        found = "" if r["q_found"] is None else f", q found {r['q_found']}/{r['runs']}"
        out(f"  {r['kind']:<9} {100 * r['rate']:4.0f} % {r['log']:<3}: false alarms in "
            f"{r['runs_with_false_alarms']}/{r['runs']} runs{found}")  # fmt: skip


def _print_flood(rows: list[dict], out: Callable[[str], None]) -> None:
    out("flood of foreign frames (target at 25,000/s: <= 1 % of the autopilot's data lost, 0 false "
        "alarms; at the maximum rate: no false alarm, a loss report)")  # fmt: skip
    for r in rows:
        asked = "max" if not r["rate_asked"] else f"{r['rate_asked']:,.0f}/s"
        out(f"  asked {asked:>9}, sent {r['foreign_sent_per_s']:,}/s for {r['seconds']:g} s: "
            f"autopilot frames lost {r['autopilot_lost_percent']} %, false alarms "
            f"{r['false_alarms']}, loss reports {r['loss_reports']}, channel dropouts "
            f"{r['dropout_events']}")  # fmt: skip


def _print_memory(r: dict, out: Callable[[str], None]) -> None:
    out(
        f"memory with Rerun save over {r['hours']:g} h of flight (target: flat within 10 MB): "
        f"growth {r['growth_mb']} MB in all, {r['growth_mb_after_warmup']} MB after the first "
        f"quarter hour; {r['segments']} segments; RSS (h, MB) {r['rss_mb']}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fdi_service.evaluation.robustness")
    parser.add_argument("--quick", action="store_true", help="short versions (the test suite)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="also print the figures as JSON")
    args = parser.parse_args(argv)
    results = measure(args.quick, args.seed)
    if args.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
