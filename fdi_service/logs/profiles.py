"""Autopilot profiles (fdi_service/config/profiles.toml): the message sources per autopilot
family, chosen from a HEARTBEAT's autopilot field, from a log's format, or named in the config.

Pure: :func:`with_profile` returns a new configuration; nothing here reads a link.
"""

from __future__ import annotations

import copy
import tomllib
from functools import cache
from importlib import resources
from typing import Any

from fdi_service.config import ConfigError, default_config

AUTO = "auto"
_META = ("autopilots", "log_kinds")


@cache
def profiles() -> dict[str, dict[str, Any]]:
    text = resources.files("fdi_service.config").joinpath("profiles.toml").read_text()
    return tomllib.loads(text)


def names() -> tuple[str, ...]:
    return (AUTO, *profiles())


def for_autopilot(autopilot: int) -> str | None:
    """The profile of a HEARTBEAT's ``autopilot`` (MAV_AUTOPILOT), None if no profile has it."""
    return next((n for n, p in profiles().items() if autopilot in p["autopilots"]), None)


def for_log_kind(kind: str) -> str | None:
    """The profile of a log format ('tlog', 'dataflash', 'ulog'); a .tlog may be either."""
    return next((n for n, p in profiles().items() if kind in p["log_kinds"]), None)


def sources(name: str) -> dict[str, list[str]]:
    """The [ingest.sources] table of profile ``name``."""
    if name not in profiles():
        raise ConfigError("ingest.profile", name, f"must be one of {', '.join(names())}")
    return {k: list(v) for k, v in profiles()[name].items() if k not in _META}


def follows_heartbeat(config: dict[str, Any]) -> bool:
    """Whether a live link takes its profile from the autopilot's HEARTBEAT: the configuration
    names none ("auto") and keeps the default [ingest.sources] (edited sources are a choice)."""
    ingest = config.get("ingest", {})
    default = default_config()["ingest"]["sources"]
    return ingest.get("profile", AUTO) == AUTO and ingest.get("sources", default) == default


def with_profile(config: dict[str, Any], name: str) -> dict[str, Any]:
    """A copy of ``config`` whose [ingest.sources] are profile ``name``'s ('auto': unchanged)."""
    out = copy.deepcopy(config)
    if name == AUTO:
        return out
    out.setdefault("ingest", {})["sources"] = sources(name)
    return out


class HeartbeatProfile:
    """Watches a stream for the autopilot's HEARTBEAT and names its profile (sans-I/O).

    Only the configured autopilot ids count (0 = any), so a ground station's or our own
    HEARTBEAT (MAV_AUTOPILOT_INVALID) never chooses.
    """

    def __init__(self, system_id: int = 1, component_id: int = 1) -> None:
        self.system_id, self.component_id = system_id, component_id
        self.profile: str | None = None
        self.autopilot: int | None = None

    def feed(self, msg: Any) -> str | None:
        if self.profile is None and msg.get_type() == "HEARTBEAT" and self._ours(msg):
            self.autopilot = int(msg.autopilot)
            self.profile = for_autopilot(self.autopilot)
        return self.profile

    def _ours(self, msg: Any) -> bool:
        return self.system_id in (0, msg.get_srcSystem()) and self.component_id in (
            0,
            msg.get_srcComponent(),
        )
