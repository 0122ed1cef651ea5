"""With an identified airframe the recording shows the command path: each servo output against
the loop's prediction, every test over its threshold, the demands, the paper's filters on the
response model, the events (real ALFA flight, skipped when absent; read back with the bundled
`rerun rrd print`)."""

from __future__ import annotations

import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from _replay_support import real_data_dir, shared_recorded_replay

RERUN = Path(sys.executable).parent / "rerun"
FLIGHT = real_data_dir() / "alfa" / "carbonZ_2018-09-11-17-55-30_1_right_aileron_failure.tlog"
PARTS = ("elevator", "throttle", "rudder", "aileron_left", "aileron_right")
CHUNK = re.compile(r"with (\d+) rows .*? - (/\S+) - data columns: \[(.*)\]")


def rrd(*args: str) -> str:
    done = subprocess.run(
        [str(RERUN), "rrd", *args], capture_output=True, text=True, timeout=60, check=True
    )
    return done.stdout + done.stderr


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    if not FLIGHT.is_file():
        pytest.skip(f"ALFA flight not in {FLIGHT.parent}")
    if not RERUN.exists():
        pytest.skip("the rerun CLI of rerun-sdk is not installed in this environment")
    # the recording and report test_monitor_contract_paths reads too
    return shared_recorded_replay(tmp_path_factory, FLIGHT, "carbonz")


def test_every_command_path_series_has_a_row_per_step(recording):
    path, report = recording
    rows: Counter[str] = Counter()
    for count, entity, columns in CHUNK.findall(rrd("print", "-v", str(path))):
        if "Scalars:scalars" in columns:
            rows[entity] += int(count)
    expected = [f"/servos/{p}" for p in PARTS] + [f"/tests/{p}" for p in PARTS]
    expected += ["/tests/pairs", "/tests/response", "/loop/roll", "/loop/pitch"]
    expected += ["/filters/eq22", "/filters/scale", "/filters/fading", "/filters/state/q"]
    for entity in expected:
        assert rows[entity] == report["stats"]["steps"], entity
    assert "verified" in rrd("verify", str(path))


def test_the_failure_and_its_test_are_in_the_recording(recording):
    path, report = recording
    text = rrd("print", "-vvv", str(path))
    assert "isolated: actuator fault right aileron - right aileron: pair test" in text
    assert "held / threshold" in text  # a surface's held test beside its residual and frozen
    assert [e["channel"] for e in report["events"]] == ["aileron_right", "aileron_right"]
