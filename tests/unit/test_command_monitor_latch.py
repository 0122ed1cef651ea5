"""The identified airframe's monitor names a further part after a failure only on evidence that
holds in the new regime (frozen or pair tests), never on the nominal-flight models."""

from __future__ import annotations

import numpy as np
import pytest

from fdi_service.airframes import load_airframe
from fdi_service.command_monitor import AFTER_A_FAILURE, CommandMonitor
from fdi_service.estimation.command_path import CommandStep, Finding


@pytest.fixture
def monitor() -> CommandMonitor:
    return CommandMonitor(load_airframe("carbonz"))


def _step(*findings: Finding) -> CommandStep:
    empty = np.zeros(5)
    return CommandStep(True, empty, empty, empty, tuple(findings))


def _named(monitor: CommandMonitor, *findings: Finding) -> list[tuple[str, str | None]]:
    return [(e.type, e.channel) for e in monitor._decide(_step(*findings))]


def test_after_an_engine_failure_the_residual_and_response_tests_name_no_other_part(monitor):
    assert {"frozen", "pair"} == AFTER_A_FAILURE
    engine = Finding("throttle", "frozen", 200.0, 164.0)
    assert _named(monitor, engine) == [("detected", "throttle"), ("isolated", "throttle")]
    glide = Finding("elevator", "residual", 600.0, 490.0)  # the loop's law off in the glide
    roll = Finding("rudder", "response", 95.0, 92.0, measurement="p")
    assert _named(monitor, glide) == [] and _named(monitor, roll) == []
    stuck = Finding("elevator", "frozen", 300.0, 130.0)  # an output that stopped: still valid
    assert _named(monitor, stuck) == [("isolated", "elevator")]
    assert monitor._latch.parts == ["throttle", "elevator"]


def test_both_ailerons_in_one_step_are_named_but_not_a_residual_beside_them(monitor):
    left = Finding("aileron_left", "frozen", 36.7, 27.6)
    right = Finding("aileron_right", "frozen", 36.7, 27.6)
    rudder = Finding("rudder", "residual", 1600.0, 1456.0)  # a smaller ratio, the same step
    assert _named(monitor, left, right, rudder) == [
        ("detected", "aileron_left"),
        ("isolated", "aileron_left"),
        ("isolated", "aileron_right"),
    ]


def test_two_outputs_of_one_command_that_disagree_name_a_part_after_a_failure(monitor):
    _named(monitor, Finding("throttle", "frozen", 200.0, 164.0))
    pair = Finding("aileron_right", "pair", 170.0, 23.9)
    assert _named(monitor, pair) == [("isolated", "aileron_right")]
