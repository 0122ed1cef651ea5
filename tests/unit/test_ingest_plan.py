"""The assembler's public plan: what it reads and its step rules, read-only, as configured."""

from __future__ import annotations

import dataclasses

import pytest
from _ingest_support import assembler, attitude

from fdi_service.ingest.fields import QUANTITIES


def test_the_plan_says_what_is_read_and_cannot_be_changed():
    asm = assembler(max_gap_s=0.42, altitude_ref="first")
    plan = asm.plan
    assert plan.max_gap_steps == 4 and plan.altitude_first  # 0.42 s at dt 0.1: 4 steps
    assert set(plan.streams_of) <= set(QUANTITIES)
    for quantity, messages in plan.streams_of.items():
        for rank, message in enumerate(messages):
            assert (quantity, rank) in {(q, r) for q, r, _ in plan.sources[message]}
    assert plan.limits.keys() == set(QUANTITIES)
    assert set(plan.depends) == set(asm.channels)
    assert asm.wanted_messages >= set(plan.sources) | set(plan.controls)
    with pytest.raises(TypeError):
        plan.sources["ATTITUDE"] = ()  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.max_gap_steps = 1  # type: ignore[misc]


def test_fed_turns_true_with_the_first_message():
    asm = assembler()
    assert not asm.fed
    asm.feed(attitude(100), 0.1)
    assert asm.fed
