"""The README's commands on the real ALFA flights (skipped when absent): the bundled carbonz
airframe rebuilt by deploy/identify-carbonz.sh, and each flight scored against an airframe
identified without it (`fdi-service score --leave-one-out`). A module of its own: the longest
test of the suite, so a worker starts it at once while the others run the rest."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from tests.integration.test_identify_alfa import ALFA, ROOT, SERVOS, fdi

pytestmark = [
    pytest.mark.skipif(not ALFA.is_dir(), reason=f"ALFA flights not in {ALFA}"),
    pytest.mark.no_kernels,  # the identified airframe's monitor is numpy
]


@pytest.mark.slow
def test_readme_commands_rebuild_carbonz_and_score_leave_one_out(tmp_path):
    out = tmp_path / "carbonz.toml"
    done = subprocess.run(
        ["bash", str(ROOT / "deploy" / "identify-carbonz.sh"), str(ALFA), str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHON": sys.executable},
    )
    assert done.returncode == 0, done.stderr
    rebuilt_doc = tomllib.loads(out.read_text())
    rebuilt = rebuilt_doc["command_path"]
    bundled = tomllib.loads((ROOT / "fdi_service/airframes/carbonz.toml").read_text())
    bundled = bundled["command_path"]
    assert rebuilt["regressors"] == bundled["regressors"]
    # the servo outputs' rate, which the tests' sample counts hold at: ALFA's 2.93-3.08 Hz
    assert 2.9 < rebuilt["servo_rate_hz"] < 3.1
    assert "  servo outputs at 2.99 Hz: the tests count samples" in done.stdout  # the fit report
    assert rebuilt["servo_rate_hz"] == pytest.approx(bundled["servo_rate_hz"], rel=1e-9)
    for mine, theirs in zip(rebuilt["channel"], bundled["channel"], strict=True):
        assert mine["name"] == theirs["name"]
        np.testing.assert_allclose(mine["theta"], theirs["theta"], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(mine["threshold"], theirs["threshold"], rtol=1e-6)
        assert mine.get("held_samples") == theirs.get("held_samples")
        assert mine.get("frozen_allowance_sigma2") == theirs.get("frozen_allowance_sigma2")
        assert mine.get("ceiling_us") == theirs.get("ceiling_us")
    # the throttle's frozen test counts each squared gap over (3 sigma)^2, and the report says
    # so; full throttle (1700 us, the highest nominal value) is the top of its range
    (throttle,) = [c for c in rebuilt["channel"] if c["name"] == "throttle"]
    assert throttle["frozen_allowance_sigma2"] == 9.0
    assert (throttle["floor_us"], throttle["ceiling_us"]) == (1100.0, 1700.0)
    assert "  throttle: the frozen test adds what each sample's squared gap has over 9 " in (
        done.stdout
    )
    for surface in ("elevator", "rudder", "aileron_left", "aileron_right"):
        fit = rebuilt_doc["fit"][surface]  # the runs at trim go on more often: a law of their own
        assert fit["held_rest_us"] == 1500.0
        assert fit["held_rest_continuation"] > 2 * fit["held_continuation"]
    assert [(p["first"], p["second"]) for p in rebuilt["pair"]] == [
        ("aileron_left", "aileron_right")
    ]
    # 17 identifications (about 6 CPU minutes): bounded, with room for a machine whose other
    # core runs the rest of the suite
    scored = fdi("score", str(ALFA), "--leave-one-out", "--servos", SERVOS, "--json", timeout=1800)
    assert scored.returncode == 0, scored.stderr
    assert json.loads(scored.stdout)["provenance"]["airframe_sha256"] is None  # in memory
    summary = json.loads(scored.stdout)["summary"]
    # The figures of docs/identification.md (thresholds for 0.1 false alarms per flight hour):
    # 13 of 13 within 5 s (the stuck elevator at 3.8 s by the held test, whose runs at trim
    # have a law of their own; 9.8 s without the test), mean 0.96 s, max 3.82 s, engine
    # 0.76 s (1.15 s before the frozen throttle's allowance), part 1.0, no part named that
    # did not fail; the closest nominal approach of the command path and response tests 0.42
    # of a threshold (the held test: a run of 5 rudder samples against 12). No false alarm:
    # the gyro pairs carry the two IMUs' cross-axis coupling
    # (docs/sensor-faults-on-real-flights.md), whose absence raised one in a fast roll of
    # 10-05-15-52.
    assert summary["recall"] >= 0.95
    assert summary["mean_delay_s"] <= 1.1
    assert summary["max_delay_s"] <= 4.5
    assert summary["by_class"]["engine"]["mean_delay_s"] <= 1.0  # RLS baseline 2.28 s
    assert summary["by_class"]["elevator"]["mean_delay_s"] <= 5.0  # the held test
    assert summary["wrong_parts"] == 0
    assert 0.0 < summary["closest_approach"]["ratio"] < 1.0
    # over every test, the redundant pairs' too (which come closest: 0.65, a drift pair)
    approaches = [f["closest_approach"] for f in json.loads(scored.stdout)["flights"]]
    assert {a["test"] for a in approaches} <= {"residual", "frozen", "held", "pair",
                                                "response", "redundancy"}  # fmt: skip
    assert any(a["test"] == "redundancy" for a in approaches)
    assert summary["false_alarms"] == 0
    # after each failure, the tests that may still name a part (the monitor's rule): 0.37 of a
    # threshold at most (the gyro p pair, 5.5 s into 10-05-14-37's left aileron failure)
    after = summary["closest_after_failure"]
    assert 0.0 < after["ratio"] < 1.0
    assert after["test"] in {"frozen", "held", "pair", "redundancy"}
    flights = json.loads(scored.stdout)["flights"]
    assert all("after_failure_approach" in f for f in flights if f["failure_type"])
    assert summary["channel_accuracy"] >= 0.9
    assert summary["side_accuracy"] == 1.0
