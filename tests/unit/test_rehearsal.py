"""The start-up rehearsal: a synthetic fault through objects of its own, nothing sent."""

from __future__ import annotations

import asyncio

import pytest

from fdi_service.airframes import load_airframe
from fdi_service.config import load_config, section_to_dataclass
from fdi_service.estimation import SupervisorConfig
from fdi_service.mavlink import dialect
from fdi_service.outputs.alerts import AlertsConfig
from fdi_service.rehearsal import rehearse
from fdi_service.service import Service


@pytest.mark.parametrize(
    "supervisor",
    [{}, {"clear_window": 120, "isolation_steps": 40, "dropout_steps": 25}],
    ids=["default", "longer windows"],
)
def test_the_rehearsal_goes_through_every_alert_path_of_a_sensor_fault(tmp_path, supervisor):
    """Detection, isolation, clearing, dropout and restoration, whatever windows are set."""
    config = load_config()
    config["supervisor"].update(supervisor)
    model = load_airframe("zagi").linear_model()
    events = rehearse(
        model,
        SupervisorConfig.from_config(config["supervisor"]),
        section_to_dataclass(AlertsConfig, config["outputs"], "outputs"),
        dialect.load(tmp_path),
    )
    assert [str(e.type) for e in events] == [
        "detected",
        "isolated",
        "cleared",
        "dropout",
        "restored",
    ]
    isolated = events[1]
    assert str(isolated.fault_class) == "sensor"
    assert isolated.channel == model.measurement_names[model.n_measurements // 2]


def test_the_service_rehearses_before_its_links_open_and_sends_nothing_of_it():
    config = load_config()
    config["link"].update(connect="udpin:127.0.0.1:0", out=[], send_on_connect=True)
    config["outputs"]["print_alerts"] = False
    service = Service(config)

    async def start_and_stop() -> dict:
        stop = asyncio.Event()
        task = asyncio.create_task(service.run(stop))
        await asyncio.wait_for(service.started.wait(), 30)
        stop.set()
        return await task

    summary = asyncio.run(start_and_stop())
    assert [str(e.type) for e in service.rehearsed][:3] == ["detected", "isolated", "cleared"]
    assert service.alerts.sent_alerts == []  # the rehearsal's alerts are its own policy's
    assert service.monitor.stats()["steps"] == 0  # and its steps its own supervisor's
    # every frame the service's codec made is one its own policy sent (its start's HEARTBEAT)
    assert service.sender.stats.frames_out == sum(summary["sent"]["sent"].values()) >= 1


def test_a_rehearsal_that_fails_stops_the_daemon_with_a_message_not_a_traceback(
    monkeypatch, capsys
):
    """A supervisor that raises on the rehearsed fault would raise on a real one: the daemon
    does not start, and says where the rehearsal failed."""
    from fdi_service import cli
    from fdi_service.estimation import Supervisor
    from fdi_service.rehearsal import _phases

    step = Supervisor.step
    phases = dict(_phases(SupervisorConfig.from_config(load_config()["supervisor"])))
    bias_starts = phases["nominal"]  # the step the nominal start ends before
    calls = []

    def step_that_fails_on_a_bias(self, measurement, control):
        calls.append(1)
        if len(calls) > bias_starts + 3:  # the rehearsal's supervisor, 3 steps into the bias
            raise FloatingPointError("overflow in the adaptive filter")
        return step(self, measurement, control)

    monkeypatch.setattr(Supervisor, "step", step_that_fails_on_a_bias)
    code = cli.main(["run", "--connect", "udpin:127.0.0.1:0", "--quiet", "--duration", "5"])
    err = capsys.readouterr().err
    assert code == 1
    assert "start-up rehearsal of a fault failed" in err and "(bias phase" in err
    assert "FloatingPointError: overflow in the adaptive filter; not started" in err
    assert "Traceback" not in err
