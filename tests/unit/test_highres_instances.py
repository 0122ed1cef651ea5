"""An autopilot that sends HIGHRES_IMU (or RAW_IMU) for more than one IMU tells them apart by the
message's own id field (0 for IMU 1): the grid keeps each id in its own unit's columns, never
mixed, and a second HIGHRES_IMU is a gyro unit of the redundancy tests like any other. Real
pymavlink frames, encoded and parsed."""

from __future__ import annotations

import numpy as np

from fdi_service.estimation.redundancy import GYRO_UNITS, UNIT_SIGNALS, imu_signal
from fdi_service.identification.redundancy import candidates, gyro_copies
from fdi_service.identification.signals import DEFAULT_SIGNALS, SignalGrid
from fdi_service.mavlink import dialect
from fdi_service.mavlink.codec import Codec
from tests.unit.test_redundancy import _changed, _flight

MODULE = dialect.load()


def _parsed(frames: list[bytes]) -> list:
    parser = MODULE.MAVLink(None)
    return [m for m in parser.parse_buffer(b"".join(frames)) or [] if m.get_type() != "BAD_DATA"]


def _rows(messages_at: list[tuple[float, list]]) -> list[dict[str, float]]:
    """The grid's rows, an ATTITUDE beside each step's messages (the grid's clock runs on the
    monitor's own signals, not on the redundant units')."""
    grid = SignalGrid(DEFAULT_SIGNALS, servos=(), dt=0.1, extra_signals=UNIT_SIGNALS)
    codec = Codec(MODULE, 1, 1)
    rows = []
    for t, messages in messages_at:
        attitude = MODULE.MAVLink_attitude_message(round(t * 1000), 0.1, 0.0, 0.0, 0, 0, 0)
        for msg in [*_parsed([codec.encode(attitude)]), *messages]:
            rows += [dict(zip(grid.names, s.values, strict=True)) for s in grid.feed(msg, t)]
    return rows


def _highres(codec: Codec, ident: int, q: float, time_us: int) -> bytes:
    msg = MODULE.MAVLink_highres_imu_message(
        time_us, 0, 0, -9.8, 0.01 * (ident + 1), q, -0.01, 0, 0, 0, 1000, 0, 0, 20, 0, ident
    )
    return codec.encode(msg)


def test_each_highres_imu_id_reads_into_its_own_unit():
    codec = Codec(MODULE, 1, 1)
    timeline = []
    for k in range(60):  # 6 s: id 1 first in every step, then id 0 (numbered by value)
        frames = [_highres(codec, 1, -0.2, k * 100_000), _highres(codec, 0, 0.1, k * 100_000)]
        timeline.append((0.05 + 0.1 * k, _parsed(frames)))
    rows = _rows(timeline)[5:]
    column = lambda name: np.array([r[name] for r in rows])  # noqa: E731
    assert len(rows) > 40
    # float32 on the wire: equal to the sent value to its 7 digits
    np.testing.assert_allclose(column("himu_q"), 0.1, rtol=1e-6)  # id 0: IMU 1's
    np.testing.assert_allclose(column("himu2_q"), -0.2, rtol=1e-6)  # id 1: the second one
    np.testing.assert_allclose(column("himu_p"), 0.01, rtol=1e-6)
    np.testing.assert_allclose(column("himu2_p"), 0.02, rtol=1e-6)
    assert np.isnan(column("himu3_q")).all()


def test_raw_imu_of_another_id_is_not_read_as_imu_1():
    """RAW_IMU id 0 is IMU 1 (as on ALFA's logs, whose class's message id, 27, is no field);
    a RAW_IMU of id 1 beside it is left out of IMU 1's columns, not mixed in."""
    codec = Codec(MODULE, 1, 1)
    timeline = []
    for k in range(30):
        frames = [
            codec.encode(MODULE.MAVLink_raw_imu_message(k * 100_000, 0, 0, -980, 10, q, -10,
                                                         0, 0, 0, ident))
            for ident, q in ((1, -400), (0, 250))
        ]  # fmt: skip
        timeline.append((0.05 + 0.1 * k, _parsed(frames)))
    rows = _rows(timeline)[5:]
    assert rows and all(r["imu1_q"] == 0.25 for r in rows)


def _with_second_highres(seed: int):
    """A flight with HIGHRES_IMU 2 repeating IMU 2 (to within its rounding, as an autopilot's
    HIGHRES_IMU repeats the IMU it comes from)."""
    flight = _flight(seed)
    rng = np.random.default_rng(2000 + seed)
    steps = len(flight.time_s)
    extra = {
        f"himu2_{a}": flight.signals[f"imu2_{a}"] + rng.uniform(-0.0005, 0.0005, steps)
        for a in "pqr"
    }
    extra["himu2_ms"] = flight.signals["imu2_ms"].copy()
    changed = _changed(flight, **extra)
    fresh = {**changed.fresh, **{n: np.ones(steps, dtype=bool) for n in extra}}
    return type(flight)(changed.name, changed.time_s, changed.signals, {}, fresh, changed.use)


def test_a_second_highres_imu_is_a_gyro_unit_reported_as_the_imu_it_repeats():
    assert "HIGHRES_IMU 2" in GYRO_UNITS and imu_signal("HIGHRES_IMU 2", "q") == "himu2_q"
    assert UNIT_SIGNALS["himu2_q"] == ("HIGHRES_IMU[1].ygyro",)
    pairs = {(c.first, c.second) for c in candidates() if c.quantity == "gyro q"}
    assert ("HIGHRES_IMU 2", "IMU 1") in pairs or ("IMU 1", "HIGHRES_IMU 2") in pairs
    copied, lines = gyro_copies([_with_second_highres(s) for s in range(3)])
    assert copied == {"HIGHRES_IMU 2": "IMU 2"}
    assert lines and lines[0].startswith("HIGHRES_IMU 2 repeats IMU 2")
