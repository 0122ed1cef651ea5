"""deploy/install-onboard.sh refuses bad arguments before it touches anything; the unit and the
deploy README use it. (The install itself is measured, not tested: it downloads from PyPI.)"""

from __future__ import annotations

import subprocess
from pathlib import Path

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
SCRIPT = DEPLOY / "install-onboard.sh"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, timeout=30)


def test_usage_errors_exit_2_and_create_nothing(tmp_path: Path) -> None:
    none = _run()
    assert none.returncode == 2 and "usage: bash deploy/install-onboard.sh VENV_DIR" in none.stderr
    venv = tmp_path / "venv"
    bad = _run(str(venv), "--viewer")
    assert bad.returncode == 2 and "unknown option --viewer" in bad.stderr
    assert not venv.exists()


def test_the_unit_and_the_deploy_readme_use_the_onboard_install() -> None:
    assert "install-onboard.sh /opt/fdi-service/.venv" in (DEPLOY / "README.md").read_text()
    assert "install-onboard.sh" in (DEPLOY / "fdi-service.service").read_text()
    assert "setup-venv.sh" not in (DEPLOY / "fdi-service.service").read_text()


def test_the_install_scripts_and_the_unit_warm_the_numba_cache_the_service_reads() -> None:
    unit = (DEPLOY / "fdi-service.service").read_text()
    assert "Environment=NUMBA_CACHE_DIR=/var/cache/fdi-service/numba" in unit
    assert "CacheDirectory=fdi-service" in unit
    readme = (DEPLOY / "README.md").read_text()
    assert "--numba-cache /var/cache/fdi-service/numba" in readme
    # the onboard install and the test command compile; the development set-up (and so the
    # demo, whose daemon runs the numpy supervisor) does not
    for script in ("install-onboard.sh", "test.sh"):
        assert "-m fdi_service.commands.warm" in (DEPLOY / script).read_text(), script
    assert "fdi_service.commands.warm" not in (DEPLOY / "setup-venv.sh").read_text()
