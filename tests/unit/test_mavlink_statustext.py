"""STATUSTEXT chunking: long text goes out in MAVLink 2 chunks and comes back whole."""

from __future__ import annotations

import pytest

from fdi_service.mavlink.codec import Codec
from fdi_service.mavlink.statustext import StatusTextAssembler, StatusTextBuilder
from tests._shared import shared_dialect


@pytest.fixture(scope="module")
def fdi(tmp_path_factory):
    return shared_dialect(tmp_path_factory)  # generated once a run (tests/_shared.py)


def _over_the_wire(fdi, msgs):
    sender = Codec(fdi)
    return Codec(fdi).feed(b"".join(sender.encode(m) for m in msgs))


def test_short_text_is_one_message_with_id_zero(fdi):
    (msg,) = StatusTextBuilder(fdi).build(4, "FDI: fault detected")
    (got,) = _over_the_wire(fdi, [msg])
    assert got.id == 0 and got.text == "FDI: fault detected" and got.severity == 4


@pytest.mark.parametrize("length", [51, 99, 100, 101, 180, 250])
def test_long_text_reassembles(fdi, length):
    text = "".join(chr(ord("a") + i % 26) for i in range(length))
    msgs = StatusTextBuilder(fdi).build(2, text)
    expected_chunks = length // 50 + 1  # an exact multiple of 50 gets an empty closing chunk
    assert len(msgs) == expected_chunks
    got = _over_the_wire(fdi, msgs)
    assert {m.id for m in got} == {1}
    assert [m.chunk_seq for m in got] == list(range(expected_chunks))
    assembler = StatusTextAssembler()
    results = [assembler.add(m) for m in got]
    assert results[:-1] == [None] * (expected_chunks - 1)
    assert results[-1] == (2, text)
    assert assembler.pending == {}


def test_chunk_ids_differ_between_texts_and_assemble_interleaved(fdi):
    builder = StatusTextBuilder(fdi)
    first = builder.build(2, "x" * 120)
    second = builder.build(5, "y" * 70)
    assert first[0].id != second[0].id
    interleaved = [first[0], second[0], first[1], second[1], first[2]]
    assembler = StatusTextAssembler()
    done = [r for r in (assembler.add(m) for m in _over_the_wire(fdi, interleaved)) if r]
    assert done == [(5, "y" * 70), (2, "x" * 120)]


def test_bad_severity_is_refused(fdi):
    with pytest.raises(ValueError, match="severity"):
        StatusTextBuilder(fdi).build(9, "x")
