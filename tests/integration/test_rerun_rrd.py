"""A replay's .rrd, read back with the bundled `rerun rrd print`, holds the series."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from _replay_support import shared_sim_log

from fdi_service.commands import replay as replay_cmd
from fdi_service.model.linear_model import STATE_NAMES

RERUN = Path(sys.executable).parent / "rerun"
CHUNK = re.compile(r"with (\d+) rows .*? - (/\S+) - data columns: \[(.*)\]")


def rrd_print(path: Path, verbosity: str) -> str:
    result = subprocess.run(
        [str(RERUN), "rrd", "print", verbosity, str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return result.stdout


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    if not RERUN.exists():
        pytest.skip("the rerun CLI of rerun-sdk is not installed in this environment")
    folder = tmp_path_factory.mktemp("rrd")
    # the flight test_monitor_contract_paths replays too
    fault = ("--fault", "bias:theta:0.3@10-20")
    tlog, _ = shared_sim_log(tmp_path_factory, "fault", *fault, duration=30.0)
    rrd, report = folder / "out.rrd", folder / "out.json"
    parser = argparse.ArgumentParser()
    replay_cmd.add_parser(parser.add_subparsers())
    args = parser.parse_args(["replay", str(tlog), "--report", str(report), "--rrd", str(rrd)])
    assert args.func(args) == 0
    return rrd, report


def test_rrd_holds_every_series_for_every_step(replayed):
    rrd, _ = replayed
    rows: Counter[str] = Counter()
    columns: dict[str, str] = {}
    for count, entity, cols in CHUNK.findall(rrd_print(rrd, "-v")):
        if "Scalars:scalars" in cols:
            rows[entity] += int(count)
        columns.setdefault(entity, "")
        columns[entity] += cols
    expected = [f"/channels/{c}" for c in STATE_NAMES] + [
        "/detector/nqi",
        "/detector/test",
        "/adaptation/scale_factors",
        "/adaptation/fading_factors",
        "/isolation/eps",
        "/inputs",
    ]
    for entity in expected:
        assert rows[entity] == 301, entity  # 30 s at dt = 0.1 s, step 0 included
    assert "TextLog:text" in columns["/events"]
    assert "StateChange:state" in columns["/supervisor/mode"]
    assert "SeriesLines:names" in columns["/channels/theta"]


def test_rrd_values_read_back(replayed):
    rrd, _ = replayed
    text = rrd_print(rrd, "-vvv")
    assert "isolated: sensor fault theta (pitch attitude)" in text
    assert '"nominal"' in text or "nominal" in text
    assert re.search(r"\[\s*[-0-9.e]+,\s*16\.918", text)  # NQI beside chi2(0.95, 9) = 16.919


def test_the_blueprint_is_stored_with_the_recording(replayed):
    rrd, _ = replayed
    out = rrd_print(rrd, "-v")
    views = re.findall(
        r" - /view/[0-9a-f-]+ - data columns: \[[^\]]*ViewBlueprint:class_identifier", out
    )
    # NQI, supervisor state, events, eps, S*, Psi*, inputs and one per channel
    assert len(views) == 7 + len(STATE_NAMES)
    assert "/viewport@ViewportBlueprint:root_container" in out


def _threads() -> int:
    status = Path("/proc/self/status").read_text()
    return int(re.search(r"^Threads:\s+(\d+)", status, re.M).group(1))


def test_segments_do_not_pile_up_in_the_process(tmp_path, tmp_path_factory):
    """Before: every segment sent the layout again, and rerun-sdk 0.41 kept each blueprint
    stream alive with two threads (about 1 MB each): +13 MB in 3 hours of flight."""
    from _replay_support import replay, zagi_layout

    from fdi_service.outputs.rerun_log import RerunConfig, RerunLogger, blueprint_path

    tlog, _ = shared_sim_log(tmp_path_factory, "ok", duration=20.0)  # test_service_trust's too
    _, steps = replay(tlog)
    save = tmp_path / "seg.rrd"
    config = RerunConfig(segment_minutes=0.01)  # a segment every 0.6 s
    logger = RerunLogger(config, layout=zagi_layout(), save=save)
    for step in steps[:20]:  # the first segments, and rerun's own threads, started
        logger.log_step(step)
    before = _threads()
    for step in steps[20:]:
        logger.log_step(step)
    logger.close()
    assert len(logger.segments) >= 30
    assert _threads() <= before + 2
    assert blueprint_path(save).stat().st_size > 0  # the layout, for any segment
    out = rrd_print(logger.segments[-2], "-v")
    assert "SeriesLines:names" in out  # styles in every segment
