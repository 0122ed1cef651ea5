"""A log replayed on the numpy path (an empty cache under [kernels] logs = "auto") makes the
same decisions as on the compiled one: the same steps, events, their steps and channels."""

from __future__ import annotations

import pytest

from fdi_service.config import default_config
from tests.integration._replay_support import replay, shared_sim_log


def _with_kernels(mode: str) -> dict:
    config = default_config()
    config["kernels"] = {**config["kernels"], "logs": mode, "background": False}
    return config


@pytest.mark.parametrize("scenario", ["paper_bias", "paper_actuator"])
def test_numpy_and_compiled_replays_decide_alike(tmp_path_factory, monkeypatch, scenario):
    monkeypatch.delenv("FDI_SERVICE_KERNELS", raising=False)
    # the flight test_replay_scenarios flies too
    tlog, _ = shared_sim_log(tmp_path_factory, scenario, "--scenario", scenario, duration=80.0)
    numpy_report, numpy_steps = replay(tlog, _with_kernels("numpy"))
    compiled_report, compiled_steps = replay(tlog, _with_kernels("compiled"))
    assert not any(s.step is None for s in numpy_steps)
    assert numpy_report["stats"]["steps"] == compiled_report["stats"]["steps"] > 700

    def decisions(report: dict) -> list[tuple]:
        return [(e["type"], e["step"], e.get("channel")) for e in report["events"]]

    assert decisions(numpy_report) == decisions(compiled_report)
    assert any(kind == "isolated" for kind, _, _ in decisions(numpy_report))
    modes = [str(s.step.mode) for s in numpy_steps]
    assert modes == [str(s.step.mode) for s in compiled_steps]
