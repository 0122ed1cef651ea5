"""`fdi-service identify` on the shared real PX4 ULog: PX4 1.11 names its outputs in a mixer
file (no PWM_MAIN_FUNCn) and this log has no tecs_status, so identify refuses with one line
naming what is missing (exit 2, no file) at each of the two steps."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration._replay_support import real_data_dir

ULOG = real_data_dir() / "px4_vtol_cubeorange.ulg"  # FDI_REAL_DATA, else ../shared/data/real
pytestmark = pytest.mark.skipif(not ULOG.is_file(), reason=f"{ULOG} not present")


def _identify(out: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "fdi_service.cli", "identify", str(ULOG), "--out", str(out)]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120)


def test_without_output_functions_the_servo_map_is_asked_for(tmp_path: Path) -> None:
    done = _identify(tmp_path / "px4.toml")
    assert done.returncode == 2 and not (tmp_path / "px4.toml").exists()
    assert len(done.stderr.splitlines()) == 1
    assert "PWM_MAIN_FUNCn (PX4)" in done.stderr and "SYS_AUTOSTART=13014" in done.stderr


def test_with_a_servo_map_the_missing_tecs_demand_is_named(tmp_path: Path) -> None:
    done = _identify(tmp_path / "px4.toml", "--servos", "1:elevon_left,2:elevon_right,3:throttle")
    assert done.returncode == 2 and not (tmp_path / "px4.toml").exists()
    assert done.stderr.strip() == (
        "fdi-service identify: px4_vtol_cubeorange.ulg: no aspd_error "
        "(NAV_CONTROLLER_OUTPUT.aspd_error or NTUN.AspdErr or tecs_status.aspd_error)"
    )  # the attitude setpoint (nav_roll, nav_pitch) is there: the check got past it
