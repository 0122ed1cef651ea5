"""tests/_shared.py: an entry asked for by two processes at once (as two xdist workers ask) is
built once and read by both; another key is another entry; a build that fails leaves none."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests._shared import entry_key, shared_folder

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.no_kernels  # loads no compiled kernel

# One worker of a run: its own temporary folder under the run's (as pytest-xdist makes them),
# asking for an entry whose build takes 0.3 s and says who built it.
ASKER = """
import sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from tests._shared import shared, shared_folder

run, worker, key, kind = Path(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]


class Worker:
    def getbasetemp(self):
        return run / worker


def build(folder=None):
    with (run / "builds.txt").open("a") as fh:
        fh.write(f"{worker} {key}\\n")
    time.sleep(0.3)  # long enough for the other worker to ask meanwhile
    if kind == "fail":
        raise RuntimeError("no entry")
    if folder is None:
        return {"built by": worker, "key": key}
    (folder / "out.txt").write_text(f"built by {worker} for {key}")


if kind == "value":
    print(shared(Worker(), "probe", build, key=(key,)))
else:
    folder = shared_folder(Worker(), "probe", (key,), build)
    print(folder, (folder / "out.txt").read_text())
"""


def ask(run: Path, workers: list[str], key: str, kind: str = "folder") -> list[str]:
    """Each of ``workers`` asks for ``key`` at once, each in a process of its own; their
    answers (one line each), in ``workers``' order."""
    # as under xdist: shared_root is then the run's folder, the workers' parent
    env = {**os.environ, "PYTEST_XDIST_WORKER": "gw"}
    for worker in workers:
        (run / worker).mkdir(exist_ok=True)
    argv = [sys.executable, "-c", ASKER, str(ROOT), str(run)]
    procs = [
        subprocess.Popen(
            [*argv, worker, key, kind],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for worker in workers
    ]
    answers = []
    for proc in procs:
        out, err = proc.communicate(timeout=60)
        answers.append(out.strip() if proc.returncode == 0 else f"exit {proc.returncode}: {err}")
    return answers


def builds(run: Path) -> list[str]:
    path = run / "builds.txt"
    return path.read_text().splitlines() if path.is_file() else []


def test_two_processes_asking_for_one_entry_build_it_once_and_read_the_same(tmp_path):
    first, second = ask(tmp_path, ["gw0", "gw1"], "a")
    assert first == second  # the same folder and the same bytes
    (built,) = builds(tmp_path)
    assert first.endswith(f"built by {built.split()[0]} for a")
    assert first.startswith(str(tmp_path / "shared-probe-"))  # in the run's folder, not a worker's


def test_another_key_is_another_entry_and_an_entry_is_built_once_a_run(tmp_path):
    (a,) = ask(tmp_path, ["gw0"], "a")
    (b,) = ask(tmp_path, ["gw1"], "b")
    (again,) = ask(tmp_path, ["gw1"], "a")
    assert again == a and b.split()[0] != a.split()[0]
    assert builds(tmp_path) == ["gw0 a", "gw1 b"]


def test_a_pickled_value_is_built_once_for_both(tmp_path):
    first, second = ask(tmp_path, ["gw0", "gw1"], "v", kind="value")
    assert first == second and "'key': 'v'" in first
    assert len(builds(tmp_path)) == 1


def test_a_build_that_fails_leaves_no_entry_and_the_next_asker_builds_it(tmp_path):
    (failed,) = ask(tmp_path, ["gw0"], "a", kind="fail")
    assert failed.startswith("exit 1") and "no entry" in failed
    (built,) = ask(tmp_path, ["gw1"], "a")
    assert built.endswith("built by gw1 for a")
    assert builds(tmp_path) == ["gw0 a", "gw1 a"]


def test_a_key_names_a_files_content_and_refuses_what_it_cannot_name(tmp_path):
    log = tmp_path / "flight.tlog"
    log.write_bytes(b"one")
    before = entry_key("replay", log, {"dt": 0.1})
    assert entry_key("replay", log, {"dt": 0.1}) == before
    log.write_bytes(b"two")  # the same path holding other bytes: another entry
    assert entry_key("replay", log, {"dt": 0.1}) != before
    assert entry_key("replay", log, {"dt": 0.2}) != entry_key("replay", log, {"dt": 0.1})
    with pytest.raises(TypeError, match="object is not a key part"):
        entry_key(object())


def test_the_entry_is_the_runs_own_without_xdist(tmp_path, monkeypatch):
    monkeypatch.delenv("PYTEST_XDIST_WORKER", raising=False)

    class Run:
        def getbasetemp(self) -> Path:
            return tmp_path

    folder = shared_folder(Run(), "probe", ("x",), lambda f: (f / "out.txt").write_text("x"))
    assert folder.parent == tmp_path and (folder / "out.txt").read_text() == "x"
