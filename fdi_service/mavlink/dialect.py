"""The FDI MAVLink dialect: fdi.xml generated with pymavlink's mavgen into a cache we own.

Generation never writes into site-packages (``mavutil.set_dialect`` does, and changes global
state). The generated module lives in ``<cache>/dialect-<hash>/fdi.py``, where the hash covers
fdi.xml, every XML it includes (from pymavlink's own definitions) and the pymavlink version, so
an upgrade or an edited XML regenerates. Two processes generating at once are safe: each builds
in its own temporary folder and renames it into place; the loser discards its copy.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import py_compile
import re
import shutil
import sys
import tempfile
import threading
import types
from collections.abc import Collection
from importlib import resources
from pathlib import Path

DIALECT_NAME = "fdi"
FDI_STATUS_ID = 52100
_INCLUDE = re.compile(rb"<include>\s*([^<\s]+)\s*</include>")
_lock = threading.Lock()
_loaded: dict[Path, types.ModuleType] = {}


class DialectError(RuntimeError):
    """The dialect could not be generated or imported; the message says why and where."""


def xml_path() -> Path:
    """The shipped fdi.xml (inside the installed package)."""
    return Path(str(resources.files("fdi_service.mavlink").joinpath("fdi.xml")))


def pymavlink_definitions() -> Path:
    """pymavlink's folder of MAVLink 2 XML definitions (ardupilotmega.xml, common.xml, ...)."""
    import pymavlink

    return Path(pymavlink.__file__).parent / "dialects" / "v20"


def default_cache_dir() -> Path:
    """Cache root: $FDI_SERVICE_CACHE, systemd's $CACHE_DIRECTORY, $XDG_CACHE_HOME or ~/.cache."""
    if explicit := os.environ.get("FDI_SERVICE_CACHE"):
        return Path(explicit)
    if systemd := os.environ.get("CACHE_DIRECTORY"):
        return Path(systemd.split(":")[0])
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(xdg) / "fdi-service"


def _include_tree(xml: Path, search: Path) -> dict[str, bytes]:
    """fdi.xml and every file it includes, transitively, by file name -> content."""
    files: dict[str, bytes] = {}
    pending = [xml]
    while pending:
        path = pending.pop()
        if path.name in files:
            continue
        try:
            content = path.read_bytes()
        except OSError as exc:
            raise DialectError(f"MAVLink definition {path} cannot be read: {exc}") from exc
        files[path.name] = content
        for name in _INCLUDE.findall(content):
            pending.append(search / name.decode())
    return files


def _digest(files: dict[str, bytes]) -> str:
    import pymavlink

    h = hashlib.sha256(getattr(pymavlink, "__version__", "unknown").encode())
    for name in sorted(files):
        h.update(name.encode() + b"\0" + files[name] + b"\0")
    return h.hexdigest()[:16]


def _generate(files: dict[str, bytes], root_name: str, target: Path) -> None:
    """Run mavgen on a private copy of the XML tree and move the result to ``target``."""
    from pymavlink.generator import mavgen, mavparse

    target.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".build-", dir=target.parent))
    try:
        for name, content in files.items():
            (work / name).write_bytes(content)
        opts = mavgen.Opts(
            output=str(work / DIALECT_NAME),
            wire_protocol=mavparse.PROTOCOL_2_0,
            language="Python3",
            validate=True,
        )
        chatter = io.StringIO()  # mavgen prints progress; keep it for the error message only
        try:
            with contextlib.redirect_stdout(chatter), contextlib.redirect_stderr(chatter):
                ok = mavgen.mavgen(opts, [str(work / root_name)])
        except SystemExit as exc:  # mavgen exits on some validation errors
            raise DialectError(f"mavgen refused {root_name}: {chatter.getvalue()[-800:]}") from exc
        if not ok or not (work / f"{DIALECT_NAME}.py").exists():
            raise DialectError(f"mavgen failed on {root_name}: {chatter.getvalue()[-800:]}")
        try:
            os.rename(work, target)  # atomic; fails if another process got there first
        except OSError:
            if not (target / f"{DIALECT_NAME}.py").exists():
                raise
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _ensure_bytecode(path: Path) -> None:
    """Compile the generated module (about 2 MB of source) once into the cache.

    Python reads cached bytecode even where it may not write it (PYTHONDONTWRITEBYTECODE, a
    read-only tree), and would otherwise compile it again at every start. A cache that cannot
    be written is no error: the module then compiles in memory at each start.
    """
    compiled = Path(importlib.util.cache_from_source(str(path)))
    if compiled.exists():
        return
    with contextlib.suppress(OSError, py_compile.PyCompileError):
        py_compile.compile(str(path), cfile=str(compiled), doraise=True)


def _import(path: Path, digest: str) -> types.ModuleType:
    module_name = f"fdi_service._generated_fdi_{digest}"
    if module_name in sys.modules:
        return sys.modules[module_name]
    _ensure_bytecode(path)
    spec = importlib.util.spec_from_file_location(module_name, path)
    if spec is None or spec.loader is None:
        raise DialectError(f"cannot import generated dialect {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[module_name]
        raise DialectError(f"generated dialect {path} does not import: {exc}") from exc
    return module


def load(cache_dir: str | Path | None = None, xml: str | Path | None = None) -> types.ModuleType:
    """The generated FDI dialect module (has ``MAVLink``, ``MAVLink_fdi_status_message``, ...).

    Generated on first use into ``cache_dir`` (default :func:`default_cache_dir`), then reused.
    ``xml`` selects another dialect XML (tests); its includes resolve against pymavlink's
    definitions.
    """
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    source = Path(xml) if xml is not None else xml_path()
    files = _include_tree(source, pymavlink_definitions())
    files[source.name] = source.read_bytes()
    digest = _digest(files)
    target = cache / f"dialect-{digest}"
    with _lock:
        key = target.resolve() if target.exists() else target
        if key in _loaded:
            return _loaded[key]
        if not (target / f"{DIALECT_NAME}.py").exists():
            try:
                _generate(files, source.name, target)
            except OSError as exc:
                raise DialectError(f"cannot write the dialect cache {cache}: {exc}") from exc
        module = _import(target / f"{DIALECT_NAME}.py", digest)
        _loaded[target.resolve()] = module
        return module


def wanted_ids(module: types.ModuleType, names: Collection[str]) -> frozenset[int]:
    """MAVLink message ids of the message ``names`` in the dialect ``module``."""
    return frozenset(
        msg_id for msg_id, cls in module.mavlink_map.items() if getattr(cls, "msgname", "") in names
    )
