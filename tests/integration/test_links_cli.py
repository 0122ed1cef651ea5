"""`fdi-service run` configuration: defaults < --config file < flags; bad values refused."""

from __future__ import annotations

import argparse

import pytest

from fdi_service.commands import run
from fdi_service.config import ConfigError


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    run.add_parser(parser.add_subparsers())
    return parser.parse_args(["run", *argv])


def test_defaults_then_file_then_flags(tmp_path):
    path = tmp_path / "fdi.toml"
    path.write_text(
        '[link]\nconnect = "tcp:10.0.0.1:5760"\nout = ["udp:10.0.0.2:14550"]\n'
        "[outputs]\nstatus_rate_hz = 4.0\n"
    )
    config = run.build_config(_args("--config", str(path)))
    assert config["link"]["connect"] == "tcp:10.0.0.1:5760"
    assert config["link"]["out"] == ["udp:10.0.0.2:14550"]
    assert config["outputs"]["status_rate_hz"] == 4.0
    assert config["link"]["component_id"] == 191  # untouched default
    config = run.build_config(
        _args(
            "--config", str(path), "--connect", "udpin:0.0.0.0:14560",
            "--out", "udp:127.0.0.1:1", "--out", "tcpin:0.0.0.0:5761",
            "--status-rate", "1", "--system-id", "7", "--quiet", "--no-send-on-connect",
        )
    )  # fmt: skip
    assert config["link"]["connect"] == "udpin:0.0.0.0:14560"
    assert config["link"]["out"] == ["udp:127.0.0.1:1", "tcpin:0.0.0.0:5761"]
    assert config["link"]["system_id"] == 7 and config["link"]["send_on_connect"] is False
    assert config["outputs"]["status_rate_hz"] == 1.0
    assert config["outputs"]["print_alerts"] is False


def test_unknown_key_in_the_file_is_refused(tmp_path):
    path = tmp_path / "fdi.toml"
    path.write_text('[link]\nconnnect = "udpin:0.0.0.0:1"\n')
    with pytest.raises(ConfigError, match=r"link.connnect.*unknown key"):
        run.build_config(_args("--config", str(path)))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--rerun", "show"], r"--rerun = 'show': must be spawn, serve, save:PATH"),
        (["--rerun", "save:"], r"--rerun = 'save:'"),
        (["--duration", "-1"], r"--duration = -1.0: must be a positive"),
    ],
)
def test_bad_flags_are_refused_before_start(argv, message):
    with pytest.raises(ConfigError, match=message):
        run.build_config(_args(*argv))


@pytest.mark.parametrize(
    ("option", "kwargs"),
    [
        ("spawn", {"spawn": True}),
        ("serve", {"serve": True}),
        ("save:out/live.rrd", {"save": "out/live.rrd"}),
        ("connect", {"connect": ""}),
        (
            "connect:rerun+http://10.0.0.5:9876/proxy",
            {"connect": "rerun+http://10.0.0.5:9876/proxy"},
        ),
    ],
)
def test_rerun_options(option, kwargs):
    assert run.rerun_options(option) == kwargs
