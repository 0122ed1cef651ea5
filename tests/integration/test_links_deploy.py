"""The shipped deployment files: the example config is valid, the systemd unit verifies."""

from __future__ import annotations

import configparser
import shutil
import subprocess
from pathlib import Path

import pytest

from fdi_service.config import ConfigError, load_config, section_to_dataclass
from fdi_service.outputs.alerts import AlertsConfig
from fdi_service.service import LinkConfig

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def test_example_config_loads_and_validates():
    config = load_config(DEPLOY / "fdi-service.example.toml")
    link = section_to_dataclass(LinkConfig, config["link"], "link")
    assert link.connect == "udpin:127.0.0.1:14560" and link.component_id == 191
    section_to_dataclass(AlertsConfig, config["outputs"], "outputs")


def test_bad_link_values_are_refused_with_key_and_value():
    with pytest.raises(ConfigError, match=r"link.out = 'tcp:nowhere'.*missing :PORT"):
        section_to_dataclass(LinkConfig, {"out": ["tcp:nowhere"]}, "link")
    with pytest.raises(ConfigError, match=r"link.component_id = 0"):
        section_to_dataclass(LinkConfig, {"component_id": 0}, "link")


def test_unit_runs_unprivileged_restarts_on_failure_and_is_sandboxed():
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str
    unit.read_string((DEPLOY / "fdi-service.service").read_text())
    service = unit["Service"]
    assert service["User"] not in ("", "root")
    assert service["Restart"] == "on-failure"
    assert "run --config" in service["ExecStart"]
    for key in ("NoNewPrivileges", "ProtectSystem", "ProtectHome", "PrivateTmp"):
        assert service[key] in ("yes", "strict"), key
    assert service["CapabilityBoundingSet"] == ""


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_unit_verifies_with_systemd(tmp_path):
    text = (DEPLOY / "fdi-service.service").read_text()
    # the install path does not exist here; everything else is checked as shipped
    unit = tmp_path / "fdi-service.service"
    unit.write_text(text.replace("/opt/fdi-service/.venv/bin/fdi-service", "/bin/true"))
    proc = subprocess.run(
        ["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert "Unknown" not in proc.stderr and "Invalid" not in proc.stderr, proc.stderr
