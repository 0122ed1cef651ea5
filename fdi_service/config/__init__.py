"""Configuration as data: TOML files merged over the bundled defaults, validated per section.

Every section is a plain dict after loading; each package turns its section into a typed,
validated dataclass with :func:`section_to_dataclass`, so a bad key or value is refused at start
with the key, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message names key, value, what is allowed."""

    def __init__(self, key: str, value: object, allowed: str) -> None:
        super().__init__(f"config {key} = {value!r}: {allowed}")
        self.key = key
        self.value = value
        self.allowed = allowed


def default_config() -> dict[str, Any]:
    text = resources.files("fdi_service.config").joinpath("default.toml").read_text()
    return tomllib.loads(text)


def merge(base: Mapping[str, Any], override: Mapping[str, Any], prefix: str = "") -> dict:
    """Deep-merge ``override`` into ``base``; unknown keys are refused (typos must not pass)."""
    merged = dict(base)
    for key, value in override.items():
        path = f"{prefix}{key}"
        if key not in base:
            raise ConfigError(path, value, f"unknown key; known: {', '.join(sorted(base))}")
        if isinstance(base[key], Mapping) and base[key]:
            if not isinstance(value, Mapping):
                raise ConfigError(path, value, "must be a table")
            merged[key] = merge(base[key], value, prefix=f"{path}.")
        else:
            merged[key] = value
    return merged


def load_config(path: str | Path | None = None) -> dict[str, Any]:
    """The bundled defaults, overridden by the TOML file at ``path`` if given."""
    config = default_config()
    if path is None:
        return config
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError("--config", str(path), f"cannot be read ({exc.strerror})") from exc
    try:
        override = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("--config", str(path), f"is not valid TOML ({exc})") from exc
    return merge(config, _files_beside(override, path.parent))


def names_a_file(name: str) -> bool:
    """Whether an [airframe] name is a file's path (a ``.toml`` name or one with a folder), not
    a bundled airframe's name."""
    return name.endswith(".toml") or "/" in name


# the keys whose value is a file: (section, key, whether the value names a file at all)
_FILE_KEYS = (("airframe", "name", names_a_file), ("link", "signing_key", bool))


def _files_beside(override: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The file's own relative paths taken from its folder, not from wherever the command runs
    (a daemon's config in /etc names its airframe beside it, and runs in /var/lib)."""
    for section, key, is_file in _FILE_KEYS:
        table = override.get(section)
        value = table.get(key) if isinstance(table, dict) else None  # a bad one: merge says so
        if isinstance(value, str) and is_file(value) and not Path(value).is_absolute():
            override = {**override, section: {**override[section], key: str(folder / value)}}
    return override


def with_airframe(config: dict[str, Any], airframe: str | None) -> dict[str, Any]:
    """The configuration with ``--airframe`` in [airframe] name (the flag wins)."""
    if airframe is None:
        return config
    return {**config, "airframe": {**config.get("airframe", {}), "name": airframe}}


def _check_type(key: str, value: object, expected: object) -> object:
    origin = typing.get_origin(expected)
    if origin in (typing.Union, types.UnionType):
        for option in typing.get_args(expected):
            try:
                return _check_type(key, value, option)
            except ConfigError:
                continue
        raise ConfigError(key, value, f"must be {expected}")
    if origin is typing.Literal:
        allowed = typing.get_args(expected)
        if value not in allowed:
            raise ConfigError(key, value, f"must be one of {', '.join(map(repr, allowed))}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise ConfigError(key, value, "must be a list")
        (item_type, *_) = typing.get_args(expected) or (object,)
        return tuple(_check_type(f"{key}[]", item, item_type) for item in value)
    if expected is type(None):
        if value is not None:
            raise ConfigError(key, value, "must be empty")
        return None
    if expected is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if expected in (object, typing.Any):
        return value
    wrong_bool = isinstance(value, bool) and expected is not bool
    if wrong_bool or (isinstance(expected, type) and not isinstance(value, expected)):
        raise ConfigError(key, value, f"must be of type {getattr(expected, '__name__', expected)}")
    return value


def section_to_dataclass(cls: type[T], section: Mapping[str, Any], name: str) -> T:
    """Build dataclass ``cls`` from a config section, checking keys and types.

    The dataclass may define ``validate(self) -> None`` raising :class:`ConfigError` for ranges.
    """
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    for key in section:
        if key not in known:
            raise ConfigError(
                f"{name}.{key}", section[key], f"unknown key; known: {', '.join(sorted(known))}"
            )
    values = {
        key: _check_type(f"{name}.{key}", value, hints[key]) for key, value in section.items()
    }
    instance = cls(**values)
    validate = getattr(instance, "validate", None)
    if callable(validate):
        validate()
    return instance
