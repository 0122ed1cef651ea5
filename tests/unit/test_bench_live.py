"""The live benchmark's compiled peers: the frames a compiled ingest would accept, and the
supervisor's own steady step in the one call a burst of the third peer."""

from __future__ import annotations

import numpy as np
import pytest

from fdi_service.evaluation.bench_live import _FloorParts, _frames_then_step, _good_frames
from fdi_service.ingest.layouts import crc_extra_table, dialect_layouts
from fdi_service.mavlink import dialect
from fdi_service.mavlink.codec import Codec


def test_good_frames_checks_each_frames_crc():
    module = dialect.load()
    crc_extra = crc_extra_table(dialect_layouts(module))
    codec = Codec(module, 1, 1)
    frames = [
        codec.encode(module.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
        for k in range(5)
    ]
    burst = bytearray(b"".join(frames))
    assert _good_frames(np.frombuffer(bytes(burst), np.uint8), crc_extra) == 5
    burst[len(frames[0]) + 12] ^= 0xFF  # a payload byte of the second frame
    assert _good_frames(np.frombuffer(bytes(burst), np.uint8), crc_extra) == 4
    cut = bytes(burst)[: len(burst) - 3]  # the last frame incomplete: not counted
    assert _good_frames(np.frombuffer(cut, np.uint8), crc_extra) == 3


def test_the_one_call_peer_takes_the_supervisors_own_steady_step():
    """After the third peer's call the supervisor is where ``Supervisor.step`` on the same
    sample leaves a twin; without a step the call only counts the good frames."""
    parts, twin = _FloorParts.make(seed=3), _FloorParts.make(seed=3)
    for _ in range(25):  # past the start-up hold-off: the steady case
        parts.supervisor.step(parts.measurement(), parts.control)
        twin.supervisor.step(twin.measurement(), twin.control)
    batch, other = parts.supervisor._batch, twin.supervisor._batch
    frames = np.frombuffer(parts.codec.encode(parts.status) * 2, np.uint8)
    z, u = parts.measurement()[None], parts.control[None]
    arguments = (batch.everyone, batch.j, z, u, batch.kernel_arguments.kept.held)
    before = batch.okf.x.copy()
    assert _frames_then_step(frames, parts.crc_extra, False, *arguments) == 2
    np.testing.assert_array_equal(batch.okf.x, before)
    assert _frames_then_step(frames, parts.crc_extra, True, *arguments) == 0  # nothing flagged
    twin.supervisor.step(twin.measurement(), twin.control)
    assert not np.array_equal(batch.okf.x, before)
    for name in ("x", "P", "innovation", "nqi"):  # another compiled caller: sums may reorder
        np.testing.assert_allclose(
            getattr(batch.okf, name), getattr(other.okf, name), rtol=1e-9, atol=1e-12
        )


def test_a_duration_that_is_no_positive_number_is_refused_by_name(capsys):
    from fdi_service.evaluation.bench_live import main

    for bad, said in (("abc", "invalid float value: 'abc'"), ("-3", "must be positive, got -3")):
        with pytest.raises(SystemExit) as exit_:
            main(["--", bad])
        assert exit_.value.code == 2
        assert said in capsys.readouterr().err
