"""`fdi-service identify` on the shared real PX4 ULog: PX4 1.11 names its outputs in a mixer
file (no PWM_MAIN_FUNCn) and this log has no tecs_status, so identify refuses with one line
naming what is missing (exit 2, no file) at each of the two steps. The command is run in this
process (tests/_cli.py): the test is about its answer; test_identify_alfa runs it as a process."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import pytest

from fdi_service import cli
from tests._cli import in_process
from tests.integration._replay_support import real_data_dir

ULOG = real_data_dir() / "px4_vtol_cubeorange.ulg"  # FDI_REAL_DATA, else ../shared/data/real
pytestmark = pytest.mark.skipif(not ULOG.is_file(), reason=f"{ULOG} not present")


def _identify(capfd: Any, out: Path, *args: str) -> subprocess.CompletedProcess:
    return in_process(cli.main, ["identify", str(ULOG), "--out", str(out), *args], capfd)


def test_without_output_functions_the_servo_map_is_asked_for(tmp_path: Path, capfd) -> None:
    done = _identify(capfd, tmp_path / "px4.toml")
    assert done.returncode == 2 and not (tmp_path / "px4.toml").exists()
    assert len(done.stderr.splitlines()) == 1
    assert "PWM_MAIN_FUNCn (PX4)" in done.stderr and "SYS_AUTOSTART=13014" in done.stderr


def test_with_a_servo_map_the_missing_tecs_demand_is_named(tmp_path: Path, capfd) -> None:
    servos = "1:elevon_left,2:elevon_right,3:throttle"
    done = _identify(capfd, tmp_path / "px4.toml", "--servos", servos)
    assert done.returncode == 2 and not (tmp_path / "px4.toml").exists()
    assert done.stderr.strip() == (
        "fdi-service identify: px4_vtol_cubeorange.ulg: no aspd_error "
        "(NAV_CONTROLLER_OUTPUT.aspd_error or NTUN.AspdErr or tecs_status.aspd_error)"
    )  # the attitude setpoint (nav_roll, nav_pitch) is there: the check got past it
