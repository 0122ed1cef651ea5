"""Fault specs: parsing, validation messages, scenarios, and the pure application rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge import faults as F


def test_paper_specs_parse_to_si_values():
    bias = F.parse_fault("bias:theta:2@30-60")
    assert (bias.kind, bias.target, bias.magnitude, bias.start, bias.end) == (
        "bias",
        "theta",
        2.0,
        30.0,
        60.0,
    )
    assert bias.domain == "sensor" and bias.channel == 3
    loe = F.parse_fault("loe:elevator:0.001@30-60")
    assert loe.domain == "actuator" and loe.channel == 0 and loe.magnitude == 0.001
    assert F.parse_fault(bias.spec) == bias


def test_degree_suffix_open_end_and_no_magnitude():
    f = F.parse_fault("bias:theta:2deg@5-")
    assert f.magnitude == pytest.approx(math.radians(2)) and math.isinf(f.end)
    assert F.parse_fault(f.spec) == f  # the canonical text round-trips exactly
    assert F.parse_fault("dropout:h@1-2").magnitude is None
    assert F.parse_fault("float:aileron@1-2").magnitude is None


def test_window_is_inclusive_like_the_paper():
    f = F.parse_fault("bias:theta:2@30-60")
    steps = [j for j in range(1000) if f.active(j * 0.1)]
    assert steps[0] == 300 and steps[-1] == 600 and len(steps) == 301


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("bais:theta:2@30-60", "kind 'bais' is not known; allowed: bias"),
        ("bias:thta:2@30-60", "target 'thta' is not known"),
        ("loe:theta:0.5@30-60", "does not apply to sensor target 'theta'"),
        ("bias:elevator:1@30-60", "does not apply to actuator target 'elevator'"),
        ("bias:theta@30-60", "needs a magnitude"),
        ("stuck:theta:3@30-60", "takes no magnitude"),
        ("bias:theta:x@30-60", "magnitude 'x' is not a number"),
        ("loe:elevator:1.5@30-60", "must be in [0, 1]"),
        ("bias:theta:2@60-30", "end 30 s is before start 60 s"),
        ("bias:theta:2@-1-3", "start"),
        ("bias:theta:2", "expected KIND:TARGET:MAGNITUDE@START-END"),
        ("bias:h:2deg@1-2", "'deg' is allowed only for angular targets"),
        ("hardover:throttle:2@1-2", "throttle hard-over position must be in [0, 1]"),
    ],
)
def test_bad_specs_are_refused_naming_the_field(spec, needle):
    with pytest.raises(F.FaultSpecError) as err:
        F.parse_fault(spec)
    assert needle in str(err.value)
    assert spec in str(err.value)


def test_scenario_validation_names_the_field():
    good = F.parse_scenario(
        {
            "name": "x",
            "duration": 10,
            "fault": [
                {
                    "kind": "spike",
                    "target": "q",
                    "magnitude": 0.5,
                    "start": 1,
                    "end": 2,
                    "probability": 0.2,
                }
            ],
        }
    )
    assert good.faults[0].probability == 0.2 and good.duration == 10.0
    cases = [
        (
            {"fault": [{"kind": "bias", "target": "theta", "magnitude": 1, "start": 1, "edn": 2}]},
            "fault[0]: unknown key(s) edn",
        ),
        (
            {"fault": [{"kind": "bias", "target": "theta", "magnitude": 1}]},
            "fault[0]: start is missing",
        ),
        (
            {
                "fault": [
                    {"kind": "bias", "target": "theta", "magnitude": 1, "start": 1},
                    {"kind": "nope", "target": "theta", "start": 1},
                ]
            },
            "fault[1]: kind 'nope'",
        ),
        ({"durration": 3}, "unknown key(s) durration"),
        ({"fidelity": "cfd"}, "fidelity 'cfd' is not known; allowed: linear, nonlinear"),
        ({"seed": -1}, "seed must be an integer >= 0"),
        (
            {
                "fault": [
                    {"kind": "noise", "target": "q", "magnitude": 2, "start": 1, "probability": 0.1}
                ]
            },
            "probability applies only to spike",
        ),
    ]
    for data, needle in cases:
        with pytest.raises(F.FaultSpecError) as err:
            F.parse_scenario(data, source="s.toml")
        assert needle in str(err.value) and "s.toml" in str(err.value)


def test_bundled_paper_scenarios():
    assert {"paper_bias", "paper_noise", "paper_actuator"} <= set(F.bundled_scenarios())
    specs = {
        name: [f.spec for f in F.load_scenario(name).faults]
        for name in ("paper_bias", "paper_noise", "paper_actuator")
    }
    assert specs == {
        "paper_bias": ["bias:theta:2@30-60"],
        "paper_noise": ["noise:theta:10@30-60"],
        "paper_actuator": ["loe:elevator:0.001@30-60"],
    }


def test_load_scenario_errors(tmp_path):
    with pytest.raises(F.FaultSpecError, match="no such file or bundled scenario; bundled: "):
        F.load_scenario("nonexistent")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(F.FaultSpecError, match="not valid TOML"):
        F.load_scenario(bad)


def _sensor_run(specs, steps=100, dt=0.1, seed=3):
    rng = np.random.default_rng(0)
    sf = F.SensorFaults([F.parse_fault(s) for s in specs], seed=seed)
    z_true = rng.normal(size=(steps, 9))
    noise = rng.normal(size=(steps, 9)) * 0.01
    out = np.array([sf.apply(j * dt, z_true[j], noise[j]) for j in range(steps)])
    return z_true, noise, out


def test_sensor_kinds_act_only_in_their_window_and_channel():
    z_true, noise, clean = _sensor_run([])
    np.testing.assert_array_equal(clean, z_true + noise)
    window = np.array([2.0 - 1e-9 <= j * 0.1 <= 5.0 + 1e-9 for j in range(100)])
    cases = {
        "bias:theta:2@2-5": lambda d, z, v: np.allclose(d[window, 3], 2.0),
        "noise:q:10@2-5": lambda d, z, v: np.allclose(d[window, 2], 9 * v[window, 2]),
        "drift:h:0.5@2-5": lambda d, z, v: np.allclose(
            d[window, 4], 0.5 * (np.arange(100)[window] * 0.1 - 2)
        ),
        "spike:p:3@2-5": lambda d, z, v: (
            set(np.round(np.abs(d[window, 6]), 9)) <= {0.0, 3.0}
            and np.count_nonzero(d[window, 6]) > 0
        ),
    }
    for spec, check in cases.items():
        _, _, out = _sensor_run([spec])
        diff = out - clean
        ch = F.parse_fault(spec).channel
        assert check(diff, z_true, noise), spec
        others = np.ones(9, bool)
        others[ch] = False
        assert np.all(diff[:, others] == 0), spec
        assert np.all(diff[~window, ch] == 0), spec
    _, _, out = _sensor_run(["stuck:r@2-5"])
    assert np.all(out[window, 7] == out[20, 7]) and out[20, 7] == clean[20, 7]
    assert np.array_equal(out[~window], clean[~window])
    _, _, out = _sensor_run(["dropout:beta@2-5"])
    assert np.all(np.isnan(out[window, 5])) and not np.any(np.isnan(out[~window]))


def test_actuator_kinds():
    trim = np.array([-0.4, 0.7, 0.0, 0.0])
    cmd = trim + np.array([0.05, 0.1, -0.02, 0.0])
    for spec, expect in [
        ("loe:elevator:0.001@1-2", trim[0] + 0.001 * 0.05),
        ("hardover:aileron:0.3@1-2", 0.3),
        ("stuck:throttle@1-2", cmd[1]),
    ]:
        af = F.ActuatorFaults([F.parse_fault(spec)], trim, dt=0.1)
        applied = [af.apply(j * 0.1, cmd) for j in range(30)]
        k = F.parse_fault(spec).channel
        assert np.array_equal(applied[5], cmd) and np.array_equal(applied[25], cmd)
        assert applied[15][k] == pytest.approx(expect)
        assert np.delete(applied[15], k).tolist() == np.delete(cmd, k).tolist()
    af = F.ActuatorFaults([F.parse_fault("float:elevator@1-9")], trim, dt=0.1)
    applied = [af.apply(j * 0.1, cmd)[0] for j in range(90)]
    assert abs(applied[85]) < 1e-3 and applied[9] == cmd[0]
    assert np.all(np.diff(applied[10:]) > 0)  # relaxes monotonically from -0.35 toward 0
