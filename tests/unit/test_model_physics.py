"""Forces, moments and the 6-DOF equations of motion (Beard & McLain chs. 3-4)."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fdi_service.airframes import load_airframe
from fdi_service.model import aerodynamics as aero
from fdi_service.model.dynamics import state_derivative
from fdi_service.model.trim import TrimError, level_flight_state, solve_trim

AF = load_airframe("zagi")
P = AF.parameters
TRIM = AF.trim()


def beard_sigma(a, m, a0):
    """Beard eq. 4.10 as printed (overflows for large |alpha|; used only where it does not)."""
    e1, e2 = math.exp(-m * (a - a0)), math.exp(m * (a + a0))
    return (1 + e1 + e2) / ((1 + e1) * (1 + e2))


@given(st.floats(-0.9, 0.9))
def test_stall_blend_equals_beard_form(alpha):
    assert aero.stall_blend(alpha, P.M, P.alpha0) == pytest.approx(
        beard_sigma(alpha, P.M, P.alpha0), abs=1e-12
    )


@given(st.floats(-math.pi, math.pi))
def test_stall_blend_is_bounded_symmetric_and_finite(alpha):
    s = aero.stall_blend(alpha, P.M, P.alpha0)
    assert 0.0 <= s <= 1.0
    assert s == pytest.approx(aero.stall_blend(-alpha, P.M, P.alpha0), abs=1e-15)
    assert math.isfinite(aero.lift_coefficient(P, alpha))


def test_stall_blend_regions():
    assert aero.stall_blend(TRIM.alpha, P.M, P.alpha0) < 1e-5  # linear lift at trim
    assert aero.stall_blend(P.alpha0, P.M, P.alpha0) == pytest.approx(0.5, abs=1e-6)
    assert aero.stall_blend(P.alpha0 + 0.2, P.M, P.alpha0) > 0.9999
    # past the stall C_L follows the flat plate 2 sin^2 a cos a
    a = 0.9
    assert aero.lift_coefficient(P, a) == pytest.approx(2 * math.sin(a) ** 2 * math.cos(a), 1e-6)


@pytest.mark.parametrize("drag_model", ["polar", "linear"])
@pytest.mark.parametrize("alpha", [-0.5, -0.2, 0.05, TRIM.alpha, 0.45, 0.47, 0.6])
def test_analytic_slopes_equal_finite_differences(alpha, drag_model):
    p = dataclasses.replace(P, drag_model=drag_model)
    h = 1e-6

    def fd(f):
        return (f(alpha + h) - f(alpha - h)) / (2 * h)

    assert aero.lift_slope(p, alpha) == pytest.approx(
        fd(lambda a: aero.lift_coefficient(p, a)), rel=1e-6, abs=1e-6
    )
    assert aero.drag_slope(p, alpha) == pytest.approx(
        fd(lambda a: aero.drag_coefficient(p, a)), rel=1e-6, abs=1e-6
    )
    assert aero.stall_blend_slope(alpha, p.M, p.alpha0) == pytest.approx(
        fd(lambda a: aero.stall_blend(a, p.M, p.alpha0)), rel=1e-5, abs=1e-6
    )


def test_drag_polar_and_propeller_balance_at_trim():
    """C_D = C_Dp + C_L^2/(pi e AR) = 0.0506 at 10.7 deg; T cos(alpha) carries that drag."""
    cd = aero.drag_coefficient(P, TRIM.alpha)
    assert cd == pytest.approx(0.0506, abs=1e-4)
    drag = 0.5 * P.rho * 12.0**2 * P.S * cd
    thrust = aero.thrust(P, 12.0, TRIM.throttle)
    assert thrust == pytest.approx(0.5 * 1.2682 * 0.0314 * ((20 * TRIM.throttle) ** 2 - 144))
    assert thrust * math.cos(TRIM.alpha) == pytest.approx(drag, rel=1e-3)
    assert aero.thrust(P, 25.0, 1.0) < 0.0  # windmilling above k_motor * throttle


def test_trim_state_is_steady_level_flight():
    x = level_flight_state(12.0, TRIM.alpha, altitude=50.0)
    d = state_derivative(P, x, TRIM.inputs())
    assert d[0] == pytest.approx(12.0, abs=1e-12)  # pn_dot = Va (gamma = 0)
    assert abs(d[1]) < 1e-12 and abs(d[2]) < 1e-12
    assert np.abs(d[3:]).max() < 1e-9


def test_steady_wind_only_moves_the_ground_track():
    """Aerodynamics see the air-relative velocity: the trimmed air state in a headwind."""
    wind = np.array([-5.0, 0.0, 0.0])  # from ahead, NED
    x = level_flight_state(12.0, TRIM.alpha)
    body_wind = np.array([wind[0] * math.cos(TRIM.alpha), 0.0, wind[0] * math.sin(TRIM.alpha)])
    x[3:6] += body_wind  # ground velocity = air velocity + wind (in body axes)
    d = state_derivative(P, x, TRIM.inputs(), wind_ned=wind)
    assert d[0] == pytest.approx(7.0, abs=1e-9)
    assert np.abs(d[3:]).max() < 1e-9


def test_free_fall_from_rest():
    d = state_derivative(P, np.zeros(12), [0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(d, [0, 0, 0, 0, 0, P.g, 0, 0, 0, 0, 0, 0], atol=1e-12)


def _rk4(f, x, dt, steps):
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_torque_free_tumbling_conserves_angular_momentum_and_energy():
    """No air, no gravity: Euler's equations with Jxz (Beard eq. 3.13 Gammas) keep |h|, T."""
    p = dataclasses.replace(P, rho=0.0, g=0.0)
    j = np.array([[p.Jx, 0, -p.Jxz], [0, p.Jy, 0], [-p.Jxz, 0, p.Jz]])
    x = np.zeros(12)
    x[9:12] = [1.0, -0.7, 0.4]
    f = lambda s: state_derivative(p, s, [0.0, 0.0, 0.0, 0.0])  # noqa: E731
    w0 = x[9:12]
    x1 = _rk4(f, x, 1e-3, 1000)
    w1 = x1[9:12]
    assert np.linalg.norm(j @ w1) == pytest.approx(np.linalg.norm(j @ w0), rel=1e-9)
    assert w1 @ j @ w1 == pytest.approx(w0 @ j @ w0, rel=1e-9)
    assert np.abs(w1 - w0).max() > 0.05  # it did tumble


@given(
    st.floats(-2, 2), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.5, 0.5),
    st.floats(-0.2, 0.2), st.floats(-0.1, 0.1),
)  # fmt: skip
def test_mirror_symmetry(v, p, r, phi, da, dr):
    """Mirroring the lateral state and controls mirrors the derivative (C_Y0 = C_l0 = C_n0 = 0)."""
    x = level_flight_state(12.0, TRIM.alpha)
    x[[4, 6, 9, 11]] = v, phi, p, r
    u = [TRIM.elevator, TRIM.throttle, da, dr]
    mirrored = x.copy()
    mirrored[[1, 4, 6, 8, 9, 11]] *= -1
    d = state_derivative(P, x, u)
    dm = state_derivative(P, mirrored, [u[0], u[1], -da, -dr])
    sign = np.array([1, -1, 1, 1, -1, 1, -1, 1, -1, -1, 1, -1])
    np.testing.assert_allclose(dm, sign * d, atol=1e-9)


def test_trim_limits_are_reported():
    with pytest.raises(TrimError, match=r"elevator = -31.80 deg exceeds"):
        solve_trim(P, 10.0, elevator_limit=math.radians(30))
    with pytest.raises(TrimError, match="throttle"):
        solve_trim(P, 20.0)
    with pytest.raises(TrimError, match="finite number > 0"):
        solve_trim(P, float("nan"))


def test_thrust_runs_out_near_18_m_s():
    """ZAGI.md says 'above about 15 m/s'; measured here: full throttle at 17.86 m/s."""
    assert solve_trim(P, 17.5).throttle < 1.0
    with pytest.raises(TrimError, match="throttle"):
        solve_trim(P, 18.5)


def test_the_one_euler_rotation_is_z_y_x():
    from fdi_service.model.frames import body_to_ned

    phi, theta, psi = 0.3, -0.2, 1.1

    def axis(k, a):
        c, s = np.cos(a), np.sin(a)
        m = np.eye(3)
        i, j = [(1, 2), (0, 2), (0, 1)][k]
        m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
        return m if k != 1 else m.T  # about y the sine signs flip

    expected = axis(2, psi) @ axis(1, theta) @ axis(0, phi)
    np.testing.assert_allclose(body_to_ned(phi, theta, psi), expected, atol=1e-15)
