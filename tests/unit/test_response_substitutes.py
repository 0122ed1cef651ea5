"""A state read from a substitute (a named unit's healthy partner) in the identified response
filter (fdi_service.estimation.response): the partner's spread is added to R, and the state is
forgotten when its source changes, so neither what the faulty unit told before it was named nor
the substitute's offset lingers once the unit is back; the estimate is stated no surer than the
substitute's spread."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdi_service.estimation.response import ResponseDetector, ResponseModel

NOISE_STD = 0.3  # m/s: the pitot's own
SPREAD = 2.0  # (m/s)^2: what the substitute (the airspeed triangle) adds


def _detector() -> ResponseDetector:
    """One state, the airspeed, a slow random walk measured every step."""
    model = ResponseModel(
        dt=0.1,
        states=("airspeed",),
        inputs=("none",),
        a=np.eye(1),
        b=np.zeros((1, 1)),
        process_std=np.array([0.05]),
        noise_std=np.array([NOISE_STD]),
        speed_ref=15.0,
    )
    return ResponseDetector(model)


def _step(detector, value, substitutes=None):
    prepared = (np.array([value]), np.zeros(1), 1.0)
    return detector.step({}, {}, {"airspeed": True}, prepared, substitutes)


def _flown_then_faulty(detector) -> None:
    """50 steps at 15 m/s, then 10 of a pitot reading 0, not yet named."""
    for _ in range(50):
        _step(detector, 15.0)
    for _ in range(10):
        _step(detector, 0.0)


def test_a_substitute_is_taken_afresh_with_its_own_spread():
    kept, forgetting = _detector(), _detector()
    _flown_then_faulty(kept)
    _flown_then_faulty(forgetting)
    pulled = _step(kept, 15.5)  # the partner's value read as the pitot's, nothing said
    taken = _step(forgetting, 15.5, {"airspeed": SPREAD})
    assert pulled.estimate[0] < 10.0  # the zeros linger: the filter trusts its prior
    assert taken.estimate[0] == pytest.approx(15.5, abs=0.01)  # forgotten, then measured
    assert taken.estimate_std[0] == pytest.approx(math.sqrt(NOISE_STD**2 + SPREAD), rel=0.01)
    for _ in range(30):  # and it stays a noisier measurement than the pitot's own
        steady = _step(forgetting, 15.5, {"airspeed": SPREAD})
    assert steady.estimate[0] == pytest.approx(15.5, abs=0.01)
    # stated no surer than the substitute's spread: its error (the triangle's slow disagreement)
    # does not average out over the steps, as the filter's own variance would say it does
    assert steady.estimate_std[0] == pytest.approx(math.sqrt(SPREAD), rel=1e-9)
    assert forgetting._p[0, 0] < 0.5 * SPREAD  # the filter's own, used for its gains


def test_the_unit_back_is_taken_afresh_too():
    detector = _detector()
    for _ in range(50):
        _step(detector, 15.0)
    for _ in range(30):  # the substitute reads 2 m/s high
        _step(detector, 17.0, {"airspeed": SPREAD})
    back = _step(detector, 15.0)
    assert back.estimate[0] == pytest.approx(15.0, abs=0.01)
    assert back.estimate_std[0] == pytest.approx(NOISE_STD, rel=0.01)


def test_the_adaptive_pair_started_at_the_switch_forgets_too():
    """The RKF and AKF start from the nominal posterior of the step before (the paper's tau),
    which still holds the faulty samples: they forget the switched state as the filter did,
    and eq. 6's window drops its innovations, so the RKF's scale factor does not grow on the
    partner's agreement with the truth."""
    detector = _detector()
    _flown_then_faulty(detector)
    _step(detector, 15.5, {"airspeed": SPREAD})
    started = detector.start_adaptive()
    assert started is not None
    assert started.estimate[:, 0] == pytest.approx([15.5, 15.5], abs=0.01)
    for _ in range(20):
        step = _step(detector, 15.5, {"airspeed": SPREAD})
    assert step.adaptive is not None
    assert step.adaptive.scale_factors[0] == pytest.approx(1.0)
    assert step.adaptive.estimate[:, 0] == pytest.approx([15.5, 15.5], abs=0.05)
    assert step.adaptive.variance[:, 0] == pytest.approx([SPREAD, SPREAD])  # stated as above
