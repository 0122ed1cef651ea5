"""Property: whatever arrives, the assembler never raises and every step it hands on is sane."""

from __future__ import annotations

import itertools
import math

import numpy as np
from _ingest_support import (
    aoa_ssa,
    attitude,
    global_position,
    mapping,
    scaled_imu,
    servo,
    small_model,
    vfr_hud,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from fdi_service.ingest import IngestConfig, SampleAssembler

floats = st.floats(allow_nan=True, allow_infinity=True, width=32)
stamps = st.integers(min_value=0, max_value=4_000_000)
small_ints = st.integers(min_value=-32767, max_value=32767)  # -i must fit int16 too


def _message(kind, t, a, b, i, system):
    ids = {"system": system}
    if kind == 0:
        return attitude(t, roll=a, pitch=b, q=a, **ids)
    if kind == 1:
        return scaled_imu(t, i, -i, i // 2, **ids)
    if kind == 2:
        return global_position(t, 100.0 + (i % 1000), **ids)
    if kind == 3:
        return vfr_hud(b, **ids)
    if kind == 4:
        return aoa_ssa(t * 1000, a, b, **ids)
    return servo(t * 1000, [1500 + i % 700, 1500 - i % 700, 1000 + abs(i) % 1000], **ids)


events = st.lists(
    st.tuples(
        st.integers(0, 5),
        stamps,
        floats,
        floats,
        small_ints,
        st.sampled_from([1, 1, 1, 2]),
        st.floats(0, 1e5, allow_nan=False),
    ),
    max_size=60,
)


@settings(max_examples=60, deadline=None)
@given(events)
def test_any_message_sequence_is_handled(sequence):
    asm = SampleAssembler(IngestConfig.from_config({}), small_model(), mapping())
    out = []
    for kind, t, a, b, i, system, recv in sequence:
        out += asm.feed(_message(kind, t, a, b, i, system), recv)
    out += asm.flush()
    out += asm.tick(1e6)
    stats = asm.stats()
    assert stats["steps"] == len(out)
    assert stats["messages"] == len(sequence)
    for sample in out:
        assert sample.measurement.shape == (9,) and sample.control.shape == (4,)
        assert not np.any(np.isinf(sample.measurement))  # refused, never passed on
        finite = np.isfinite(sample.measurement)
        assert set(sample.missing) == {
            c for c, ok in zip(asm.channels, finite, strict=True) if not ok
        }
        assert math.isfinite(sample.boot_time_s)
    for before, after in itertools.pairwise(out):
        # consecutive steps follow each other on the grid unless a new segment starts
        assert after.restart is not None or after.index == before.index + 1
