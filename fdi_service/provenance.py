"""What made an output: the package version and the airframe file, with the file's SHA-256.

Every report, event journal, fleet table, Rerun recording and the daemon's start line carry
this record, so a file brought back from the field says which release and which exact airframe
file (a bundled one or a user's, identified from their own logs) produced its decisions. Two
airframe files with the same name but different coefficients give different hashes.

Nothing here runs git or any other process: the version comes from the installed
distribution's metadata (``zagi-fdi``), or from ``fdi_service.__version__`` when the package is
used from a checkout without being installed. The hash is computed once per file and kept
(keyed by path, size and modification time, so an edited file is hashed again).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DISTRIBUTION = "zagi-fdi"
DEFAULT_AIRFRAME = "zagi"  # what the monitor flies when [airframe] name is not given
SHORT_HASH = 12  # hex digits of the hash on the start line (the reports hold all 64)
# The bundled airframe files, package data beside the modules (as fdi_service.model.airframe
# finds them); this module imports no other module of the package, so any layer may use it.
BUNDLED_AIRFRAMES = Path(__file__).resolve().parent / "airframes"


@functools.cache
def package_version() -> str:
    """The installed distribution's version, else the package's own ``__version__``."""
    try:
        return importlib.metadata.version(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        from fdi_service import __version__

        return __version__


@dataclass(frozen=True)
class Provenance:
    """The version and the airframe (as configured: a bundled name or a path) with the SHA-256
    of its file; ``airframe_sha256`` is None when no file stands behind the airframe (one
    identified in memory) or the file cannot be read."""

    version: str
    airframe: str
    airframe_sha256: str | None

    def as_dict(self) -> dict[str, str | None]:
        """The JSON block of reports and the fields of tables and recordings."""
        return {
            "version": self.version,
            "airframe": self.airframe,
            "airframe_sha256": self.airframe_sha256,
        }

    def line(self, program: str = "fdi-service") -> str:
        """One line for a terminal or a log: the program, its version and the airframe."""
        digest = self.airframe_sha256[:SHORT_HASH] if self.airframe_sha256 else "none"
        return f"{program} {self.version}, airframe {self.airframe} sha256 {digest}"


def airframe_file(name_or_path: str | Path) -> Path:
    """The file ``load_airframe(name_or_path)`` reads: a Path, a name ending in ".toml" or one
    containing "/" is a path; any other name is a bundled airframe (fdi_service/airframes/)."""
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text:
        return Path(name_or_path)
    return BUNDLED_AIRFRAMES / f"{text}.toml"


def file_sha256(path: str | Path) -> str | None:
    """The SHA-256 (hex) of the file's bytes, or None if it cannot be read."""
    path = Path(path)
    try:
        stat = path.resolve().stat()
    except OSError:
        return None
    return _hash(str(path.resolve()), stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _hash(path: str, size: int, mtime_ns: int) -> str | None:
    """Hashed once per (path, size, modification time): size and time only key the cache."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def for_airframe(name_or_path: str | Path) -> Provenance:
    """The provenance of a run monitoring the airframe ``name_or_path``."""
    return Provenance(
        package_version(), str(name_or_path), file_sha256(airframe_file(name_or_path))
    )


def for_config(config: Mapping[str, Any] | None) -> Provenance:
    """The provenance of a run with this configuration ([airframe] name, ZAGI by default)."""
    section = (config or {}).get("airframe") or {}
    return for_airframe(section.get("name", DEFAULT_AIRFRAME))


def in_memory(description: str) -> Provenance:
    """The provenance of a run whose airframe exists only in memory (no file to hash)."""
    return Provenance(package_version(), description, None)
