"""Paths a configuration file names are taken from the file's folder, as a daemon's
/etc/fdi-service/fdi-service.toml names the airframe beside it while the service runs in
/var/lib/fdi-service (deploy/fdi-service.service); names, absolute paths and empty values stay."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from fdi_service.airframes import load_airframe
from fdi_service.config import load_config

ZAGI = Path(__file__).parents[2] / "fdi_service" / "airframes" / "zagi.toml"


def _config(folder: Path, airframe: str, key: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "fdi-service.toml"
    path.write_text(f'[airframe]\nname = "{airframe}"\n\n[link]\nsigning_key = "{key}"\n')
    return path


def test_a_config_files_relative_paths_are_read_from_its_folder(tmp_path, monkeypatch):
    etc, elsewhere = tmp_path / "etc" / "fdi-service", tmp_path / "var"
    config_path = _config(etc, "planes/mine.toml", "keys/fdi.key")
    (etc / "planes").mkdir()
    shutil.copy(ZAGI, etc / "planes" / "mine.toml")
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # where the service runs
    config = load_config(config_path)
    assert config["airframe"]["name"] == str(etc / "planes" / "mine.toml")
    assert config["link"]["signing_key"] == str(etc / "keys" / "fdi.key")
    assert load_airframe(config["airframe"]["name"]).name == load_airframe("zagi").name


@pytest.mark.parametrize(
    ("airframe", "key"), [("carbonz", ""), ("/opt/planes/mine.toml", "/etc/keys/fdi.key")]
)
def test_names_absolute_paths_and_empty_values_are_left_as_written(tmp_path, airframe, key):
    config = load_config(_config(tmp_path, airframe, key))
    assert (config["airframe"]["name"], config["link"]["signing_key"]) == (airframe, key)
