"""Simulator plants, autopilot and excitation: pure, no sockets or files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdi_service.airframes import load_airframe
from sim_bridge.excitation import Manoeuvre, default_schedule, excitation
from sim_bridge.plant.autopilot import Autopilot
from sim_bridge.plant.linear import LinearPlant
from sim_bridge.plant.nonlinear import NonlinearPlant
from sim_bridge.simulator import SimConfig, Simulator


@pytest.fixture(scope="module")
def airframe():
    return load_airframe("zagi")


@pytest.fixture(scope="module")
def model(airframe):
    return airframe.linear_model()


def states(sim: Simulator) -> np.ndarray:
    return np.array([[o.truth["state"][k] for k in sim.model.state_names] for o in sim])


def test_autopilot_stabilises_the_linear_model(model):
    k = Autopilot().gains.matrix()
    open_loop = np.abs(np.linalg.eigvals(model.A)).max()
    closed = np.abs(np.linalg.eigvals(model.A - model.B @ k)).max()
    assert open_loop >= 1 - 1e-9  # the altitude integrator
    assert closed < 0.99


def test_linear_plant_is_the_model(model):
    plant = LinearPlant(model, seed=1, process_noise=False)
    rng = np.random.default_rng(0)
    x = np.zeros(9)
    for _ in range(50):
        u = rng.normal(size=4) * 0.01
        plant.step(model.trim.inputs() + u)
        x = model.A @ x + model.B @ u
        np.testing.assert_allclose(plant.state9(), x, atol=1e-13)


def test_nonlinear_trim_is_an_equilibrium(airframe, model):
    plant = NonlinearPlant(airframe.parameters, model.trim, model, process_noise=False)
    d = plant.derivative(model.trim.inputs())
    assert np.max(np.abs(d[3:])) < 1e-9  # velocities, angles and rates do not move
    assert d[0] == pytest.approx(model.trim.airspeed)  # flies north at Va
    np.testing.assert_allclose(plant.state9(), 0, atol=1e-12)
    plant.step(model.trim.inputs())
    assert np.max(np.abs(plant.state9())) < 1e-9


def test_nonlinear_plant_stays_near_trim_in_closed_loop(airframe, model):
    quiet = SimConfig(duration=60, fidelity="nonlinear", excitation=False,
                      process_noise=False, measurement_noise=False)  # fmt: skip
    plant = NonlinearPlant(airframe.parameters, model.trim, model, process_noise=False)
    x = states(Simulator(quiet, model, airframe.mavlink, plant=plant))
    # only the 1 us PWM quantisation of the trim command disturbs it
    assert np.all(np.abs(x[:, [0, 1, 2, 3]]) < 5e-3) and np.all(np.abs(x[:, 4]) < 0.1)
    assert np.all(x[:, 5:] == 0)
    noisy = SimConfig(duration=60, fidelity="nonlinear", seed=2)
    plant = NonlinearPlant(airframe.parameters, model.trim, model, seed=2)
    x = states(Simulator(noisy, model, airframe.mavlink, plant=plant))
    assert np.all(np.abs(x) < [1.5, 1.5, 0.6, 0.15, 3.0, 0.3, 0.8, 0.3, 0.3])
    # and it behaves like the linear model under the same inputs and noise
    lin = states(Simulator(noisy, model, airframe.mavlink))
    rms_nl, rms_lin = np.sqrt((x**2).mean(0)), np.sqrt((lin**2).mean(0))
    assert np.all(rms_nl < 1.5 * rms_lin + 1e-3) and np.all(rms_lin < 1.5 * rms_nl + 1e-3)


def test_nonlinear_specific_force_at_trim(airframe, model):
    plant = NonlinearPlant(airframe.parameters, model.trim, model, process_noise=False)
    fx, fy, fz = plant.specific_force(model.trim.inputs())
    g, a0 = airframe.parameters.g, model.trim.alpha
    assert fx == pytest.approx(g * math.sin(a0), abs=1e-9)
    assert fy == pytest.approx(0, abs=1e-9) and fz == pytest.approx(-g * math.cos(a0), abs=1e-9)


def test_manoeuvre_shapes():
    d = Manoeuvre("doublet", "elevator", 1.0, 0.1, 0.5)
    assert [d.value(t) for t in (0.9, 1.0, 1.4, 1.5, 1.9, 2.0)] == [0, 0.1, 0.1, -0.1, -0.1, 0]
    m = Manoeuvre("3211", "aileron", 0.0, 1.0, 1.0)
    assert [m.value(t + 0.5) for t in range(8)] == [1, 1, 1, -1, -1, 1, -1, 0]
    s = Manoeuvre("sweep", "elevator", 0.0, 0.2, 4.0)
    vals = np.array([s.value(t) for t in np.arange(0, 4, 0.01)])
    assert np.max(np.abs(vals)) <= 0.2 and np.max(vals) > 0.19 and s.value(4.0) == 0
    with pytest.raises(ValueError, match="excitation input 'flaps'"):
        Manoeuvre("doublet", "flaps", 0, 1, 1)


def test_default_schedule_is_seeded_and_moves_every_used_input():
    a, b, c = default_schedule(100, 1), default_schedule(100, 1), default_schedule(100, 2)
    assert a == b and a != c
    u = np.array([excitation(a, t) for t in np.arange(0, 100, 0.1)])
    assert np.all(np.ptp(u[:, :3], axis=0) > 0) and np.all(u[:, 3] == 0)
    assert np.max(np.abs(u[:, [0, 2]])) < math.radians(4)
    with_rudder = default_schedule(100, 1, rudder=True)
    assert [m for m in with_rudder if m.input != "rudder"] == list(a)
    assert np.ptp([excitation(with_rudder, t)[3] for t in np.arange(0, 100, 0.1)]) > 0
