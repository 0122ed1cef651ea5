"""A numeric Jacobian of the nonlinear 6-DOF model at trim against the paper's template.

The 12-state body-axis model is mapped exactly to the 9-state stability frame
(fdi_service.model.frames); central differences of that map and of the state derivative give
A_num and B_num. Known, deliberate differences of the template (ZAGI.md note 3): the dw/dq slot
holds u0 = 12 where the exact entry is u0 + Zq = 11.397 (Zq dropped), and Xq (zero for the
ZAGI, C_Dq = 0) has no slot. With these put back, the closed-form derivatives must equal the
numeric Jacobian to the finite-difference accuracy: measured 9e-7 (step 1e-4); asserted 1e-5.
"""

import numpy as np
import pytest

from fdi_service.airframes import bundled_airframe_path, load_airframe
from fdi_service.model.dynamics import state_derivative
from fdi_service.model.frames import body_state, stability_state

STEP = 1e-4  # outer central difference on x9 and controls
INNER = 1e-5  # inner central difference turning d(state12)/dt into d(x9)/dt
TOL = 1e-5


def _x9_dot(params, trim, x9, controls):
    x12 = body_state(x9, trim)
    d12 = state_derivative(params, x12, controls)
    ahead = stability_state(x12 + INNER * d12, trim)
    behind = stability_state(x12 - INNER * d12, trim)
    return (ahead - behind) / (2 * INNER)


def numeric_jacobian(airframe):
    params, trim = airframe.parameters, airframe.trim()
    x0, u0 = np.zeros(9), trim.inputs()

    def col(dx, du):
        plus = _x9_dot(params, trim, x0 + dx, u0 + du)
        minus = _x9_dot(params, trim, x0 - dx, u0 - du)
        return (plus - minus) / (2 * STEP)

    a = np.column_stack([col(STEP * e, np.zeros(4)) for e in np.eye(9)])
    b = np.column_stack([col(np.zeros(9), STEP * e) for e in np.eye(4)])
    return a, b, trim


@pytest.fixture(scope="module")
def zagi():
    return load_airframe("zagi")


def test_trim_is_an_equilibrium_of_the_6dof_model(zagi):
    trim = zagi.trim()
    x9_dot = _x9_dot(zagi.parameters, trim, np.zeros(9), trim.inputs())
    assert np.abs(x9_dot).max() < 1e-9


def test_frame_map_round_trips():
    trim = load_airframe("zagi").trim()
    x9 = np.array([0.5, -0.3, 0.05, 0.04, 2.0, 0.03, -0.1, 0.07, 0.2])
    np.testing.assert_allclose(stability_state(body_state(x9, trim), trim), x9, atol=1e-12)


def test_jacobian_matches_template_up_to_documented_terms(zagi):
    a_num, b_num, trim = numeric_jacobian(zagi)
    a_tpl, b_tpl = zagi.continuous_matrices(trim)
    d = zagi.stability_derivatives(trim)
    # the template's u0 in the dw/dq slot differs from the exact entry by Zq (0.603)
    assert a_num[1, 2] - a_tpl[1, 2] == pytest.approx(d.Zq, abs=TOL)
    assert abs(d.Zq) > 0.5
    a_fixed = a_tpl.copy()
    a_fixed[1, 2] += d.Zq
    a_fixed[0, 2] += d.Xq  # zero here; kept so the test states the whole difference
    np.testing.assert_allclose(a_num, a_fixed, rtol=0, atol=TOL)
    np.testing.assert_allclose(b_num, b_tpl, rtol=0, atol=TOL)


def test_exact_option_equals_jacobian_in_the_dw_dq_slot(tmp_path):
    text = bundled_airframe_path("zagi").read_text()
    path = tmp_path / "zagi.toml"
    path.write_text(text.replace('dw_dq = "u0"', 'dw_dq = "u0+Zq"'))
    exact = load_airframe(path)
    a_num, _, trim = numeric_jacobian(exact)
    np.testing.assert_allclose(a_num, exact.continuous_matrices(trim)[0], rtol=0, atol=TOL)


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ('rudder = "none"', 'rudder = "aerosonde_standin"'),
        ('elevator_drag = "zero"', 'elevator_drag = "table"'),
        ('drag_model = "polar"', 'drag_model = "linear"'),
        ("airspeed = 12.0", "airspeed = 14.5"),
    ],
)
def test_jacobian_matches_for_other_options(tmp_path, old, new):
    """The closed-form derivatives are right beyond the reference point too."""
    text = bundled_airframe_path("zagi").read_text()
    assert old in text
    path = tmp_path / "variant.toml"
    path.write_text(text.replace(old, new))
    variant = load_airframe(path)
    a_num, b_num, trim = numeric_jacobian(variant)
    a_tpl, b_tpl = variant.continuous_matrices(trim)
    a_tpl[1, 2] += variant.stability_derivatives(trim).Zq
    np.testing.assert_allclose(a_num, a_tpl, rtol=0, atol=TOL)
    np.testing.assert_allclose(b_num, b_tpl, rtol=0, atol=TOL)
