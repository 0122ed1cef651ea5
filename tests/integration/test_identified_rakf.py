"""The paper's filters on a real aircraft: an ALFA engine failure replayed with the bundled
Carbon Z airframe runs the OKF until the failure is detected, then the RKF and AKF side by side
on the identified response model, and goes on with the AKF once an actuator is named (Fig. B-1;
the RKF after a sensor fault). Skipped without the shared ALFA logs."""

from __future__ import annotations

import math

import pytest

from fdi_service.config import default_config, with_airframe
from fdi_service.estimation.transitions import Filter
from fdi_service.estimation.types import Mode
from fdi_service.replay import replay_log
from tests.integration._replay_support import real_data_dir

FLIGHT = "carbonZ_2018-07-18-15-53-31_1_engine_failure.tlog"


def test_an_engine_failure_moves_the_monitor_from_the_okf_to_the_akf():
    path = real_data_dir() / "alfa" / FLIGHT
    if not path.exists():
        pytest.skip(f"{path} not present")
    steps = []
    result = replay_log(path, with_airframe(default_config(), "carbonz"), on_step=steps.append)
    (isolated,) = [e for e in result.report["events"] if e["type"] == "isolated"]
    assert (isolated["fault_class"], isolated["channel"]) == ("actuator", "throttle")
    assert math.isfinite(isolated["eps_rkf"]) and math.isfinite(isolated["eps_akf"])
    at = next(i for i, s in enumerate(steps) if s.step.mode is Mode.ACTUATOR_FAULT)
    before, after = steps[:at], steps[at:]
    assert all(s.step.active_filter is Filter.OKF for s in before)
    assert all(s.step.eps_rkf is None for s in before)  # no pair before the detection
    assert all(s.step.active_filter is Filter.AKF for s in after)
    pair = [s.step for s in after]
    assert all(math.isfinite(r.eps_rkf) and math.isfinite(r.eps_akf) for r in pair)
    assert all(min(r.fading_factors) >= 1.0 and min(r.scale_factors) >= 1.0 for r in pair)
    assert all(r.estimate is not None and len(r.estimate) == len(r.estimate_std) for r in pair)
