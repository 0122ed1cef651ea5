"""What sim-bridge does with alerts it receives: decoding, printing, --expect (no sockets)."""

from __future__ import annotations

import io

import pytest

from fdi_service.mavlink import dialect as dialect_mod
from fdi_service.mavlink.statustext import StatusTextBuilder
from sim_bridge.bridge import BridgeOptions, Expectation, Receiver


@pytest.fixture(scope="module")
def dialect():
    return dialect_mod.load()


def status(mav, step, state, fault_class, channel, name=b""):
    return mav.fdi_status_encode(step * 100, step, state, 0, fault_class, channel, name, 1.0,
                                 16.9, 2.0, 30.0, 0.0, 0.0, 0.9, [1.0] * 9, [1.0] * 9, 0,
                                 0).pack(mav)  # fmt: skip


def test_expectation_parsing():
    e = Expectation.parse("sensor fault@35.5")
    assert (e.pattern, e.by_s) == ("sensor fault", 35.5)
    assert Expectation.parse("a@b").pattern == "a@b"  # not a time: part of the pattern
    for bad, needle in [("@3", "empty pattern"), ("(unclosed", "not a valid regular expression")]:
        with pytest.raises(ValueError, match=needle):
            Expectation.parse(bad)


def test_receiver_prints_alerts_and_checks_expectations(dialect):
    out = io.StringIO()
    expects = [Expectation.parse("FDI_STATUS.*state=sensor_fault.*channel=theta@40"),
               Expectation.parse("isolated: theta@10"), Expectation.parse("x" * 60)]  # fmt: skip
    rx = Receiver(dialect, BridgeOptions(expects=expects), out)
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=191)
    for step in range(3):  # unchanged status: printed once
        rx.feed(status(mav, step, 0, 0, 0), sim_time=step * 0.1)
    rx.feed(status(mav, 320, 2, 1, 4, b"theta"), sim_time=32.0)
    long_text = "FDI: sensor fault isolated: theta " + "x" * 60  # needs two chunks
    for msg in StatusTextBuilder(dialect).build(4, long_text):
        rx.feed(msg.pack(mav), sim_time=33.0)
    lines = out.getvalue().splitlines()
    assert len(lines) == 3, lines
    assert "state=sensor_fault" in lines[1] and "fault_class=sensor" in lines[1]
    assert "channel=theta" in lines[1] and lines[1].startswith("[sim t=   32.00 s] FDI_STATUS")
    assert lines[2].endswith(f"STATUSTEXT sev=4 {long_text}")
    assert expects[0].met_at == 32.0
    assert expects[1].met_at is None  # arrived at 33 s, after its deadline of 10 s
    assert expects[2].met_at == 33.0  # matched the reassembled text
    assert rx.pending() == [expects[1]]
