"""The paper's three section-4 scenarios end to end on the ZAGI model (fdi-service reproduce)."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from fdi_service.cli import main
from fdi_service.evaluation.reproduction import ONSET, reproduce
from fdi_service.model import load_model


@pytest.fixture(scope="module")
def model():
    return load_model("zagi")


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    """`fdi-service reproduce --json --plots DIR` (the default mode, seed 0), run once for the
    tests of its rows, its JSON and its figures: (document, folder of the figures)."""
    folder = tmp_path_factory.mktemp("figures")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["reproduce", "--json", "--plots", str(folder)]) == 0
    return json.loads(out.getvalue()), folder


@pytest.fixture(scope="module")
def default_rows(reproduced):
    return {row["name"]: row for row in reproduced[0]["scenarios"]}


@pytest.fixture(scope="module")
def paper_rows(model):
    rows, _ = reproduce(model, "paper", seed=0, armed_at_onset=True)
    return {row["name"]: row for row in rows}


@pytest.mark.parametrize(
    ("name", "decision", "channel"),
    [
        ("bias", "sensor", "theta"),
        ("noise", "sensor", "theta"),
        ("actuator", "actuator", "elevator"),
    ],
)
def test_default_mode_names_each_paper_fault(default_rows, name, decision, channel):
    row = default_rows[name]
    assert row["detections_before_onset"] == 0
    assert ONSET <= row["tau"] <= 600
    assert (row["decision"], row["channel"]) == (decision, channel)
    assert row["confidence"] > 0.99


@pytest.mark.parametrize("name", ["bias", "noise"])
def test_sensor_faults_detected_at_once_and_rkf_beats_akf(default_rows, name):
    # The paper's finding for sensor faults holds: eps*_RKF << eps*_AKF (eq. 22).
    row = default_rows[name]
    assert row["tau"] <= ONSET + 2
    assert row["eps_rkf"] < 0.1 * row["eps_akf"]


def test_literal_eq22_calls_the_actuator_fault_a_sensor_fault(paper_rows):
    # Measured, and reported in docs/how-it-works.md: with literal eqs. 8-11 and 14-17 the
    # R-adaptive filter always has the smaller eps*, so eq. 22 cannot recognise the elevator fault.
    row = paper_rows["actuator"]
    assert row["eps_rkf"] < row["eps_akf"]
    assert row["decision"] == "sensor"
    assert paper_rows["bias"]["decision"] == "sensor"


def test_reproduce_json_schema(reproduced):
    document = reproduced[0]
    assert (document["mode"], document["seed"]) == ("default", 0)
    names = [scenario["name"] for scenario in document["scenarios"]]
    assert names == ["bias", "noise", "actuator"]
    for scenario in document["scenarios"]:
        assert set(scenario) >= {"name", "tau", "eps_rkf", "eps_akf", "decision", "channel"}
        assert set(scenario["paper"]) == {"eps_rkf", "eps_akf"}
    assert document["scenarios"][0]["paper"] == {"eps_rkf": 0.0503, "eps_akf": 7.7804}


def test_reproduce_plots_write_eighteen_pngs(reproduced):
    pngs = sorted(reproduced[1].glob("fig*.png"))
    assert len(pngs) == 18
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
