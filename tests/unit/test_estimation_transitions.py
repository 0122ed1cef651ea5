"""The Fig. B-1 table: every transition fires as drawn, and one encoding serves everyone."""

from __future__ import annotations

import numpy as np
import pytest

from fdi_service.estimation import Supervisor, SupervisorConfig
from fdi_service.estimation.transitions import (
    CLASSES,
    FILTERS,
    MODES,
    TABLE,
    EventType,
    Mode,
    TransitionError,
    class_code,
    fire,
)
from fdi_service.evaluation.flights import fly
from fdi_service.evaluation.reproduction import STEPS, scenario_plan
from fdi_service.model import load_model
from fdi_service.outputs.alerts import AlertPolicy, AlertsConfig
from tests._shared import shared_dialect


@pytest.fixture(scope="module")
def fdi(tmp_path_factory):
    return shared_dialect(tmp_path_factory)  # generated once a run (tests/_shared.py)


@pytest.fixture(scope="module")
def zagi():
    return load_model("zagi")


def _fly(model, scenario: str, seed: int = 0):
    flights = fly(model, scenario_plan(scenario, model), STEPS, np.random.default_rng(seed))
    return flights.measurement[:, 0].copy(), flights.command[:, 0]


def _monitor(model, zs, us, fdi):
    """Supervisor and alert policy as the monitor chains them; results and alert texts."""
    supervisor = Supervisor(model)
    policy = AlertPolicy(AlertsConfig(print_alerts=False), fdi)
    results = []
    for j, z in enumerate(zs):
        result = supervisor.step(z, us[j - 1] if j else np.zeros(model.n_inputs))
        results.append(result)
        policy.on_step(result, j * model.dt)
    return results, [alert.text for alert in policy.sent_alerts]


def test_codes_are_the_fdi_status_enums(fdi):
    for mode in MODES:
        assert mode.code == getattr(fdi, f"FDI_STATE_{mode.name}")
    for flt in FILTERS:
        assert flt.code == getattr(fdi, f"FDI_FILTER_{flt.name}")
    for code, fault_class in CLASSES.items():
        name = fault_class.name if fault_class else "NONE"
        assert code == class_code(fault_class) == getattr(fdi, f"FDI_FAULT_CLASS_{name}")


def test_fire_moves_only_from_the_source_modes():
    mode = np.array([Mode.NOMINAL.code, Mode.ISOLATING.code, Mode.NOMINAL.code], dtype=np.int8)
    assert fire(mode, np.array([0, 2]), "detected").event is EventType.DETECTED
    assert list(mode) == [Mode.ISOLATING.code] * 3
    with pytest.raises(TransitionError, match="'cleared' fired from mode isolating"):
        fire(mode, np.array([1]), "cleared")
    assert fire(mode, np.array([1]), "dropout").target is None  # a screen keeps the mode
    assert list(mode) == [Mode.ISOLATING.code] * 3
    fire(mode, slice(None), "restart")
    assert list(mode) == [Mode.NOMINAL.code] * 3


def test_every_table_row_is_reached_by_a_flight(zagi, fdi):
    fired = []
    for scenario in ("bias", "actuator"):
        zs, us = _fly(zagi, scenario)
        if scenario == "bias":  # and a channel that drops out, then one that sticks
            zs[100:130, 4] = np.nan
            zs[150:180, 6] = zs[150, 6]
        results, _ = _monitor(zagi, zs, us, fdi)
        previous = Mode.NOMINAL
        for result in results:
            for event in result.events:
                matches = [
                    name
                    for name, t in TABLE.items()
                    if t.event is event.type
                    and previous in t.sources
                    and (t.target or previous) is event.mode
                ]
                assert matches, f"{event.type} from {previous} to {event.mode} not in the table"
                fired += matches
                previous = event.mode
            assert result.mode is previous
    # the restart is the monitor's reset, below; a withdrawn alarm is an identified airframe's
    # (tests/unit/test_command_monitor_latch.py)
    expected = set(TABLE) - {"restart", "withdrawn"}
    assert expected <= set(fired)


def test_reset_is_the_restart_transition(zagi):
    zs, us = _fly(zagi, "bias")
    supervisor = Supervisor(zagi)
    modes = [supervisor.step(z, us[j - 1] if j else us[0]).mode for j, z in enumerate(zs[:320])]
    assert modes[-1] is not Mode.NOMINAL
    supervisor.reset()
    assert supervisor.step(zs[320], us[319]).mode is Mode.NOMINAL


def test_a_dropout_is_reported_as_one_and_the_mode_stays_nominal(zagi, fdi):
    # h (altitude) missing from step 40 on: before the table, the monitor sent "fault
    # detected (dropout...) - isolating" and "sensor fault h - using RKF" while it stayed on
    # the OKF in the nominal mode
    zs, us = _fly(zagi, "bias")
    zs[40:, 4] = np.nan
    results, texts = _monitor(zagi, zs[:250], us, fdi)
    limit = SupervisorConfig.from_config().dropout_steps
    assert texts == ["FDI: no data on h (altitude) - left out of the filters"]
    assert [(e.type, e.step) for r in results for e in r.events] == [
        (EventType.DROPOUT, 40 + limit - 1)
    ]
    assert all(r.mode is Mode.NOMINAL and r.active_filter == "okf" for r in results)


def test_isolation_texts_name_the_filter_in_use(zagi, fdi):
    for scenario, filter_name in (("bias", "RKF"), ("actuator", "AKF")):
        zs, us = _fly(zagi, scenario)
        results, texts = _monitor(zagi, zs, us, fdi)
        isolated = [t for t in texts if " fault " in t and "using" in t]
        assert isolated and all(t.split("using ")[1].startswith(filter_name) for t in isolated)
        active = {r.active_filter for r in results if r.mode.startswith(("sensor", "actuator"))}
        assert active == {filter_name.lower()}
