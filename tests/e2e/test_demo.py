"""The README's main command: the end-to-end loopback demo (fdi-service demo)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.network, pytest.mark.slow]
BIN = Path(sys.executable).parent


def test_demo_alerts_and_leaves_a_recording_and_a_report(tmp_path):
    done = subprocess.run(
        [str(BIN / "fdi-service"), "demo", "--speed", "20", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "[CRITICAL] FDI: sensor fault theta (pitch attitude) - using RKF" in done.stdout
    assert "expected alert 'sensor fault theta' arrived" in done.stdout
    events = json.loads((tmp_path / "demo-report.json").read_text())["events"]
    kinds = [(e["type"], e["fault_class"], e["channel"]) for e in events]
    assert ("isolated", "sensor", "theta") in kinds
    assert kinds[-1][0] == "cleared"
    detected = next(e for e in events if e["type"] == "detected")
    assert 300 <= detected["step"] <= 305  # the bias starts at 30 s = step 300
    assert (tmp_path / "demo.rrd").stat().st_size > 10_000
