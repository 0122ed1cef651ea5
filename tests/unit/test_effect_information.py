"""The information a flight carries about a part's effect (EffectInformation), on a linear
plant with a known control gain: the noncentrality it reports is exactly what a loss does to
the filter's normalised innovations, and nothing where the part never leaves the deflection
the loss is about."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdi_service.estimation.response import (
    EffectInformation,
    ResponseDetector,
    ResponseModel,
    loss_noncentrality,
    trim_free_noncentrality,
)
from fdi_service.evaluation.effect_information import FlightInformation, main, summarise

INPUTS = ("servo:elevator", "servo_q:elevator", "bias")
B = np.array([[0.03, 0.02, 0.001]])  # q's response to u, u x (V / V_ref)^2, the bias


def _model() -> ResponseModel:
    return ResponseModel(
        dt=0.1,
        states=("q",),
        inputs=INPUTS,
        a=np.array([[0.8]]),
        b=B,
        process_std=np.array([0.01]),
        noise_std=np.array([0.02]),
        speed_ref=15.0,
    )


def _flight(deflection: np.ndarray, loss: float, about: float, seed: int) -> np.ndarray:
    """q measured on the plant whose part keeps (1 - loss) of its effect about ``about``."""
    rng = np.random.default_rng(seed)
    applied = about + (1.0 - loss) * (deflection - about)
    x, z = 0.0, []
    for u in applied:
        z.append(x + 0.02 * rng.standard_normal())
        x = 0.8 * x + float(B[0] @ (u, u, 1.0)) + 0.01 * rng.standard_normal()
    return np.array(z)


def _run(model: ResponseModel, z: np.ndarray, deflection: np.ndarray):
    """(normalised innovations, J summed, rho summed) of the filter over a flight."""
    detector, tracker = ResponseDetector(model), EffectInformation(model, "elevator")
    innovations, info, rho = [], np.zeros((2, 2)), np.zeros(2)
    for value, u in zip(z, deflection, strict=True):
        detector.step({}, {}, {"q": True}, (np.array([value]), np.array([u, u, 1.0]), 1.0))
        record = detector.last_record
        step_rho, step_info = tracker.add(record)
        rho, info = rho + step_rho, info + step_info
        if record is not None:
            innovations.append(record.updates[0][1])
    return np.array(innovations), info, rho


def _deflection(steps: int, offset: float, amplitude: float) -> np.ndarray:
    t = np.arange(steps) * 0.1
    return offset + amplitude * np.sign(np.sin(2 * math.pi * t / 4.0))  # doublets, 4 s period


def test_noncentrality_is_what_the_loss_does_to_the_innovations() -> None:
    """Same noise, with and without a 10 % loss about -3: the innovations differ by exactly
    the signature's effect (the filter is linear), so their squared difference sums to f'Jf."""
    model, u = _model(), _deflection(600, -2.0, 0.5)
    nominal, info, _ = _run(model, _flight(u, 0.0, -3.0, seed=4), u)
    lossy, _, _ = _run(model, _flight(u, 0.1, -3.0, seed=4), u)
    expected = loss_noncentrality(info, 0.1, -3.0)
    assert expected > 1.0
    assert float(np.sum((lossy - nominal) ** 2)) == pytest.approx(expected, rel=1e-9)


def test_the_loss_is_estimated_from_the_innovations() -> None:
    """rho and J give the fault's (l u_0, -l) back: a 10 % loss about -3 found, none without."""
    model, u = _model(), _deflection(3000, -2.0, 0.5)
    for loss in (0.1, 0.0):
        _, info, rho = _run(model, _flight(u, loss, -3.0, seed=9), u)
        c, minus_loss = np.linalg.solve(info, rho)
        assert -minus_loss == pytest.approx(loss, abs=0.02)
        assert c == pytest.approx(-3.0 * loss, abs=0.05)


def test_no_information_where_the_part_stays_at_the_deflection_the_loss_is_about() -> None:
    """A part held at -3 loses nothing about -3; a loss about the centre is then plain to see,
    and the deflection's spread, none here, is all that is left without knowing -3."""
    model, u = _model(), np.full(300, -3.0)
    _, info, _ = _run(model, _flight(u, 0.0, -3.0, seed=1), u)
    assert loss_noncentrality(info, 0.1, -3.0) == pytest.approx(0.0, abs=1e-9)
    assert loss_noncentrality(info, 0.1, 0.0) > 10.0
    assert trim_free_noncentrality(info, 0.1) == pytest.approx(0.0, abs=1e-6)


def test_a_part_the_model_does_not_have_is_named() -> None:
    with pytest.raises(ValueError, match=r"'rudder'.*elevator"):
        EffectInformation(_model(), "rudder")


def test_the_command_says_when_the_airframe_has_no_response_model(capsys, tmp_path) -> None:
    log = tmp_path / "x.tlog"
    log.write_bytes(b"")
    assert main(["zagi", str(log)]) == 2
    assert "not an identified airframe" in capsys.readouterr().err


def test_the_summary_says_when_the_information_reaches_twice_the_threshold() -> None:
    """J of 100 per step for the gain alone, a 10 % loss about the centre: f'Jf grows by 1 a
    step (0.1 s), so 2 h = 20 is reached at the 20th step from the start; at h = 100, never."""
    steps = 200
    info = np.zeros((steps, 2, 2))
    info[:, 1, 1] = 100.0
    flight = FlightInformation(np.arange(steps) * 0.1, np.full(steps, 2.0), info)
    found = summarise(flight, 0.1, 0.0, 5.0, [1.0, 10.0], nats=10.0)
    assert found["noncentrality"] == pytest.approx({"1": 10.0, "10": 100.0})
    assert found["seconds_to_2h"] == pytest.approx(1.9)  # the 20th step from 5 s: 5.0 + 1.9
    assert found["kl_per_s"] == pytest.approx(5.0)
    assert found["rms_deflection_about"] == pytest.approx(200.0)
    assert found["trim_free_noncentrality"] == 0.0  # J_00 is 0: no bias column seen
    assert summarise(flight, 0.1, 0.0, 5.0, [10.0], nats=100.0)["seconds_to_2h"] is None
