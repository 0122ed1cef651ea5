"""Provenance: the version of both commands, the airframe file's hash, and where it is written
(the report block, the journal's header record, the fleet table's columns)."""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import fdi_service
from fdi_service import provenance
from fdi_service.fleet.tables import FLIGHTS_FILE, FLIGHTS_SCHEMA, read_previous
from fdi_service.model.airframe import bundled_airframe_path
from fdi_service.outputs.report import EventJournal, ReportBuilder, read_journal

try:  # the loader of every airframe format, above the model and the identification
    from fdi_service.airframes import load_airframe
except ImportError:  # a checkout where the model's module holds it
    from fdi_service.model.airframe import load_airframe

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
BUNDLED = ("zagi", "carbonz", "example_direct")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("program", ["fdi-service", "sim-bridge"])
def test_version_flag_of_both_commands(program: str) -> None:
    entry = BIN / program
    if not entry.exists():
        pytest.skip(f"{program} is not installed in this environment")
    done = subprocess.run(
        [str(entry), "--version"], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"{program} {importlib.metadata.version('zagi-fdi')}"


def test_the_version_flag_among_other_words_is_argparse_s(capsys) -> None:
    from fdi_service.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["--version", "run"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"fdi-service {provenance.package_version()}"


def test_the_package_and_the_distribution_agree_on_the_version() -> None:
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert fdi_service.__version__ == declared  # the fallback without an install says the same
    assert provenance.package_version() == importlib.metadata.version("zagi-fdi")


def test_without_an_install_the_version_is_the_package_s(monkeypatch) -> None:
    def not_installed(name: str) -> str:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    provenance.package_version.cache_clear()
    try:
        assert provenance.package_version() == fdi_service.__version__
    finally:
        provenance.package_version.cache_clear()


@pytest.mark.parametrize("name", BUNDLED)
def test_a_bundled_name_is_the_file_the_loader_reads(name: str) -> None:
    path = provenance.airframe_file(name)
    assert path == bundled_airframe_path(name).resolve() and path.is_file()
    assert load_airframe(name).source == f"bundled:{path.name}"
    assert provenance.for_airframe(name).airframe_sha256 == _sha256(path)


def test_a_user_file_is_hashed_as_given_and_again_once_edited(tmp_path: Path) -> None:
    mine = tmp_path / "mine.toml"
    mine.write_bytes(bundled_airframe_path("zagi").read_bytes() + b"# my copy\n")
    assert load_airframe(str(mine)).source == str(mine)  # the loader reads the same path
    first = provenance.for_airframe(str(mine))
    assert first.airframe == str(mine)
    assert first.airframe_sha256 == _sha256(mine) != _sha256(bundled_airframe_path("zagi"))
    mine.write_bytes(mine.read_bytes() + b"# and an edit of another length\n")
    assert provenance.for_airframe(str(mine)).airframe_sha256 == _sha256(mine)
    assert provenance.for_airframe(str(tmp_path / "gone.toml")).airframe_sha256 is None


def test_the_configured_airframe_and_the_default() -> None:
    assert provenance.for_config({}).airframe == "zagi"
    assert provenance.for_config({"airframe": {"name": "carbonz"}}).airframe == "carbonz"
    memory = provenance.in_memory("identified in memory")
    assert memory.airframe_sha256 is None and memory.line().endswith("sha256 none")


def test_the_start_line() -> None:
    made_by = provenance.for_airframe("zagi")
    digest = _sha256(bundled_airframe_path("zagi"))
    assert made_by.line() == f"fdi-service {made_by.version}, airframe zagi sha256 {digest[:12]}"
    assert made_by.as_dict() == {
        "version": made_by.version,
        "airframe": "zagi",
        "airframe_sha256": digest,
    }


def test_report_block_and_journal_header(tmp_path: Path) -> None:
    made_by = provenance.for_airframe("zagi")
    report = ReportBuilder(provenance=made_by).build({"steps": 0})
    assert report["provenance"] == made_by.as_dict()
    assert ReportBuilder().build({})["provenance"] is None
    path = tmp_path / "r.json.events.jsonl"
    journal = EventJournal(path, made_by)
    journal.write([{"type": "detected", "step": 3}])
    journal.close()
    first = json.loads(path.read_text().splitlines()[0])
    assert first == {"type": "provenance", **made_by.as_dict()}  # on disk before any event
    assert journal.written == 1
    with path.open("a") as fh:
        fh.write('{"type": "isol')  # a line cut by a crash
    header, events = read_journal(path)
    assert header == made_by.as_dict() and events == [{"type": "detected", "step": 3}]
    bare = tmp_path / "bare.jsonl"
    EventJournal(bare).close()
    assert read_journal(bare) == (None, [])


def test_a_fleet_table_from_before_the_columns_reads_with_them_empty(tmp_path: Path) -> None:
    added = ("version", "airframe", "airframe_sha256")
    assert all(name in FLIGHTS_SCHEMA.names for name in added)
    old_schema = pa.schema([f for f in FLIGHTS_SCHEMA if f.name not in added])
    row = {name: None for name in old_schema.names} | {"path": "/a.tlog", "sha256": "ab"}
    pq.write_table(pa.Table.from_pylist([row], schema=old_schema), tmp_path / FLIGHTS_FILE)
    flights, events = read_previous(tmp_path)
    assert events == [] and len(flights) == 1
    assert flights[0]["path"] == "/a.tlog" and all(flights[0][k] is None for k in added)
