"""`fdi-service fleet` on a small synthetic fleet: local processes and a Dask LocalCluster on
loopback give the same tables; --resume; a failing log is a row with its error. The simulator's
fleet is flown in this process; `fdi-service fleet` runs as a process once, and its refusal is
read from the command run in this process (tests/_cli.py)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from fdi_service import cli
from fdi_service.config import load_config
from fdi_service.fleet.runner import run_fleet
from fdi_service.fleet.tables import EVENTS_FILE, FLIGHTS_FILE
from sim_bridge import cli as sim_cli
from tests._cli import in_process

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fleet")
    argv = ["fleet", "--flights", "4", "--out", str(folder), "--duration", "40", "--seed", "5"]
    assert sim_cli.main([*argv, "--healthy", "0.25", "--workers", "1"]) == 0
    (folder / "garbage.tlog").write_bytes(b"not a telemetry log at all\n" * 10)
    (folder / "nested").mkdir()
    (folder / "nested" / "empty.bin").write_bytes(b"")
    return folder


@pytest.fixture(scope="module")
def local_run(fleet_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """The fleet replayed by two local processes, once for the tests that read it: (out, run)."""
    out = tmp_path_factory.mktemp("local")
    return out, run_fleet([fleet_dir], out, load_config(), workers=2)


def _tables(out: Path) -> tuple:
    return pq.read_table(out / FLIGHTS_FILE), pq.read_table(out / EVENTS_FILE)


def test_sim_fleet_writes_logs_and_alfa_truth(fleet_dir: Path) -> None:
    logs = sorted(fleet_dir.glob("flight-*.tlog"))
    truths = sorted(fleet_dir.glob("flight-*.truth.json"))
    assert [p.stem for p in logs] == [p.name.removesuffix(".truth.json") for p in truths]
    assert len(logs) == 4


def test_failing_logs_are_rows_with_their_error(local_run: tuple) -> None:
    out, run = local_run
    flights, events = _tables(out)
    rows = {r["name"]: r for r in flights.to_pylist()}
    assert set(rows) == {f"flight-000{i}.tlog" for i in range(4)} | {"garbage.tlog", "empty.bin"}
    assert "0 monitor steps" in rows["garbage.tlog"]["error"]
    assert rows["empty.bin"]["error"]  # DataFlash reader refuses an empty file
    good = [r for name, r in rows.items() if name.startswith("flight-")]
    assert all(r["error"] is None and r["steps"] == 401 for r in good)
    assert all(r["truth_type"] is not None for r in good)
    faulty = [r for r in good if r["truth_onset_s"] is not None]
    assert faulty and all(r["detected"] is not None for r in faulty)
    assert events.num_rows == sum(r["events"] for r in good)
    assert len(run.results) == 6


def test_dask_local_cluster_gives_the_same_tables(
    fleet_dir: Path, local_run: tuple, tmp_path: Path
) -> None:
    pytest.importorskip("distributed")
    from fdi_service.fleet.cluster import local_cluster

    local, remote = local_run[0], tmp_path / "dask"
    with local_cluster(2) as cluster:  # with the fleet's quiet settings
        run = run_fleet([fleet_dir], remote, load_config(), dask_address=cluster.scheduler_address)
    assert run.executor.startswith("dask tcp://127.0.0.1:")
    for a, b in zip(_tables(local), _tables(remote), strict=True):
        assert a.equals(b)


def test_resume_skips_what_is_done_and_keeps_it(fleet_dir: Path, tmp_path: Path) -> None:
    partial = tmp_path / "partial"
    partial.mkdir()
    for log in sorted(fleet_dir.glob("flight-000[01].*")):
        shutil.copy(log, partial / log.name)
    out = tmp_path / "out"
    run_fleet([partial], out, load_config(), workers=1)
    for log in sorted(fleet_dir.glob("flight-000[23].*")):
        shutil.copy(log, partial / log.name)
    run = run_fleet([partial], out, load_config(), workers=1, resume=True)
    assert run.skipped == 2 and len(run.results) == 2
    fresh = tmp_path / "fresh"
    run_fleet([partial], fresh, load_config(), workers=1)
    for a, b in zip(_tables(out), _tables(fresh), strict=True):
        assert a.equals(b)


def test_cli_prints_summary_and_refuses_a_missing_path(
    fleet_dir: Path, tmp_path: Path, capfd
) -> None:
    command = [sys.executable, "-m", "fdi_service.cli", "fleet"]
    ok = subprocess.run(
        [*command, str(fleet_dir / "flight-0000.tlog"), "--out", str(tmp_path), "--workers", "1"],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    assert "fleet: 1 logs, 1 replayed" in ok.stdout
    bad = in_process(cli.main, ["fleet", str(tmp_path / "nope"), "--out", str(tmp_path)], capfd)
    assert bad.returncode == 2
    assert "nope: no such file or directory" in bad.stderr
    # an --out that cannot take the tables is refused before any log is replayed
    not_a_folder = tmp_path / "flights.parquet"  # written by the run above
    log = str(fleet_dir / "flight-0000.tlog")
    refused = in_process(cli.main, ["fleet", log, "--out", str(not_a_folder)], capfd)
    assert refused.returncode == 2
    assert f"--out {not_a_folder}: is a file, not a folder" in refused.stderr
    assert "replayed" not in refused.stdout
