"""A numba cache numba cannot read, from an install's first look at it to a replay of a .tlog:
the unreadable files of the group are dropped (only this install's), a run under ``auto`` goes
on uncompiled and says so once, under ``compiled`` numba compiles those kernels again; a replay
never crashes, also on the fast .tlog path whose kernels load only when a log is read. Real
files throughout; the tests that need compiled kernels copy them from a cache the warm-up
stamped (``python -m fdi_service.commands.warm``) and skip without one."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fdi_service.estimation import kernel_cache

GARBAGE = b"\x80\x04garbage"  # a pickle cut short, as a full disk or a killed write leaves it
KERNELS = kernel_cache.HERE / "kernels.py"
TLOG_FAST = kernel_cache.INGEST / "tlog_fast.py"


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty NUMBA_CACHE_DIR of its own; nothing said or started before."""
    folder = tmp_path / "numba"
    folder.mkdir()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(folder))
    monkeypatch.delenv(kernel_cache.ENVIRONMENT, raising=False)
    monkeypatch.setattr(kernel_cache, "_said", set())
    monkeypatch.setattr(kernel_cache, "_started", {})
    monkeypatch.setattr(kernel_cache, "_background", {})
    monkeypatch.setattr(kernel_cache, "_checked", set())
    return folder


def _config(mode: str) -> dict:
    from fdi_service.config import default_config

    config = default_config()
    config["kernels"] = {"live": mode, "logs": mode, "background": False}
    return config


def _garbage_index(source: Path, name: str = "f-10.py311.nbi", folder: Path | None = None):
    where = kernel_cache.numba_folder(source, folder)
    where.mkdir(parents=True, exist_ok=True)
    index = where / f"{source.stem}.{name}"
    index.write_bytes(GARBAGE)
    return index


def test_numba_folder_is_where_numba_caches_the_source(cache):
    """Numba's own cache locator, asked for a kernel of the source, names the same folder."""
    code = (
        "from fdi_service.estimation import kernels\nprint(kernels.glr_step._cache._cache_path)\n"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()) == kernel_cache.numba_folder(KERNELS)


def test_a_compiled_run_drops_only_this_installs_unreadable_files(cache):
    broken = _garbage_index(KERNELS)
    elsewhere = cache / "estimation_0123456789abcdef" / "kernels.f-10.py311.nbi"
    elsewhere.parent.mkdir()
    elsewhere.write_bytes(GARBAGE)  # another checkout's: not ours to judge
    said: list[str] = []
    assert kernel_cache.use_compiled(_config("compiled"), "live", said.append)
    assert not broken.exists() and elsewhere.exists()
    assert len(said) == 1 and "dropped 1 unreadable" in said[0]


@pytest.mark.parametrize("other", ["numba", "source"])
def test_an_index_numba_ignores_is_left_for_numba_to_replace(cache, other):
    """Another numba's index, or one of another version of the source, whose data file is
    garbage: numba reads neither (it overwrites them), so neither is judged."""
    import numba

    index = kernel_cache.numba_folder(KERNELS) / "kernels.f-10.py311.nbi"
    index.parent.mkdir(parents=True)
    version = "0.1.0" if other == "numba" else numba.__version__
    (index.parent / "kernels.f-10.py311.1.nbc").write_bytes(GARBAGE)
    overloads = {"a key": "kernels.f-10.py311.1.nbc"}
    index.write_bytes(pickle.dumps(version) + pickle.dumps((b"an older source", overloads)))
    said: list[str] = []
    assert kernel_cache.use_compiled(_config("compiled"), "logs", said.append)
    assert index.exists() and said == []


@pytest.mark.parametrize("source", [KERNELS, TLOG_FAST])
def test_a_stamped_cache_with_unreadable_files_runs_uncompiled_once(cache, source):
    kernel_cache.mark_ready()
    _garbage_index(source)
    said: list[str] = []
    assert not kernel_cache.use_compiled(_config("auto"), "logs", said.append)
    assert not kernel_cache.use_compiled(_config("auto"), "logs", said.append)
    assert len(said) == 1 and "failed to load" in said[0] and "running uncompiled" in said[0]
    assert not kernel_cache.ready("logs") and not kernel_cache.ready("supervisor")
    assert kernel_cache._started == {}  # [kernels] background = false


def _replay(tlog: Path, cache: Path, tmp_path: Path, name: str) -> tuple[dict, str]:
    """`fdi-service replay` of ``tlog`` under ``[kernels] auto`` (no background compile)."""
    config = tmp_path / "auto.toml"
    config.write_text('[kernels]\nlive = "auto"\nlogs = "auto"\nbackground = false\n')
    report = tmp_path / f"{name}.json"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    env.pop(kernel_cache.ENVIRONMENT, None)
    command = [sys.executable, "-m", "fdi_service.cli", "replay", str(tlog), "--no-progress"]
    out = subprocess.run(
        [*command, "--config", str(config), "--report", str(report)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(report.read_text()), out.stderr


@pytest.fixture(scope="module")
def tlog(tmp_path_factory) -> Path:
    """15 s of the simulator with a pitch-attitude bias from 6 s: three events."""
    path = tmp_path_factory.mktemp("sim") / "flight.tlog"
    command = [sys.executable, "-m", "sim_bridge.cli", "run", "--fast", "--udp", "off"]
    subprocess.run(
        [*command, "--quiet", "--duration", "15", "--fault", "bias:theta:2@6-12", "--tlog",
         str(path)],
        check=True, timeout=120, stdout=subprocess.DEVNULL,
    )  # fmt: skip
    return path


def _decisions(report: dict) -> tuple:
    """What a replay decided: its step count and its events (kind, class, channel, step)."""
    events = [(e["type"], e["fault_class"], e["channel"], e["step"]) for e in report["events"]]
    return report["stats"]["steps"], events


@pytest.fixture(scope="module")
def numpy_decisions(tlog, tmp_path_factory) -> tuple:
    folder = tmp_path_factory.mktemp("numpy")
    report, err = _replay(tlog, folder / "empty", folder, "numpy")
    assert err.count("not compiled yet") == 1
    return _decisions(report)


@pytest.mark.parametrize("source", [KERNELS, TLOG_FAST])
def test_a_replay_on_a_stamped_cache_numba_cannot_read_decides_as_the_numpy_one(
    tlog, tmp_path, numpy_decisions, source
):
    cache = tmp_path / "numba"
    cache.mkdir()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    stamp = "from fdi_service.estimation import kernel_cache; kernel_cache.mark_ready()"
    subprocess.run([sys.executable, "-c", stamp], env=env, check=True, timeout=60)
    broken = _garbage_index(source, folder=cache)
    report, err = _replay(tlog, cache, tmp_path, "broken")
    assert err.count("failed to load") == 1 and "running uncompiled" in err, err
    assert not broken.exists()  # dropped: the next compile makes it again
    assert not list(cache.glob("fdi-service-*.json"))  # no stamp trusts the cache now
    assert _decisions(report) == numpy_decisions


def test_a_replay_on_a_cache_that_cannot_be_written_says_so_once(tlog, tmp_path, numpy_decisions):
    blocker = tmp_path / "a-file"
    blocker.write_text("a file, so nothing can be made under it")
    report, err = _replay(tlog, blocker / "numba", tmp_path, "unwritable")
    assert err.count("cannot be written") == 1 and "uncompiled" in err, err
    assert _decisions(report) == numpy_decisions


# ------------------------------------------------------------- with compiled kernels
def _stamped_cache() -> Path:
    """The cache the warm-up stamped for this checkout's kernels, else skip."""
    folder = kernel_cache.cache_dir()
    if not kernel_cache.ready("logs"):
        pytest.skip(
            f"no compiled kernels stamped in {folder} (python -m fdi_service.commands.warm)"
        )
    return folder


def _copy_group(group: str, into: Path) -> None:
    """This checkout's compiled kernels of ``group`` (only), stamped, into the cache ``into``."""
    source_cache = _stamped_cache()
    for folder in {kernel_cache.numba_folder(s, source_cache) for s in kernel_cache.GROUPS[group]}:
        shutil.copytree(folder, into / folder.name)
    for name in ("supervisor", "logs"):
        path = kernel_cache.stamp_path(name, source_cache)
        shutil.copy2(path, into / path.name)


def test_a_data_file_numba_cannot_rebuild_on_the_fast_tlog_path(tlog, tmp_path, numpy_decisions):
    """The fast path's data files hold a well-formed pickle of the wrong thing: readable, so
    left in place, numba raises on them only when the log is read; the replay reads it message
    by message instead, with the compiled supervisor, and decides the same."""
    cache = tmp_path / "numba"
    _copy_group("logs", cache)
    fast = kernel_cache.numba_folder(TLOG_FAST, cache)
    for data in fast.glob("tlog_fast.*.nbc"):
        data.write_bytes(pickle.dumps(("not", "compiled code")))
    report, err = _replay(tlog, cache, tmp_path, "rebuild")
    assert err.count("failed to load") == 1 and "message by message" in err, err
    assert not kernel_cache.stamp_path("logs", cache).exists()
    assert _decisions(report) == numpy_decisions


def test_the_background_compile_on_a_compiled_cache_stamps_it(tmp_path, monkeypatch):
    """`python -m fdi_service.commands.warm supervisor`, as a run under ``auto`` starts it, on
    a cache that holds the kernels but no stamp, one unreadable index, and one kernel whose
    data file is well-formed but not numba's: it drops the index, loads the kernels, makes
    that one anew (a small kernel: seconds), says where, and stamps the group; its lines
    reach the caller through the relay."""
    cache = tmp_path / "numba"
    _copy_group("supervisor", cache)
    for path in cache.glob("fdi-service-*.json"):
        path.unlink()
    broken = _garbage_index(KERNELS, "gone-10.py311.nbi", cache)  # what it repairs first
    folder = kernel_cache.numba_folder(KERNELS, cache)
    for data in folder.glob("kernels.glr_step-*.nbc"):  # what it repairs on loading it
        data.write_bytes(pickle.dumps(("not", "compiled code")))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    monkeypatch.setattr(kernel_cache, "_started", {})
    said: list[str] = []
    kernel_cache.compile_in_background("supervisor", said.append)
    process = kernel_cache._started["supervisor"]
    try:
        assert process.wait(timeout=240) == 0
    finally:
        if process.poll() is None:
            os.killpg(process.pid, 15)
    deadline = time.monotonic() + 5.0  # the relay thread hands on the last lines
    while not any("kernels compiled into" in line for line in said) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert any(line.startswith("dropped 1 unreadable") for line in said), said
    assert not broken.exists()
    assert any(line.startswith("dropped kernels.glr_step-") for line in said), said
    assert any(line.startswith("compiling kernels in the background") for line in said), said
    assert any(f"kernels compiled into {cache}" in line for line in said), said
    assert kernel_cache.ready("supervisor") and not kernel_cache.ready("logs")


def test_raised_by_numba_cache_knows_numbas_loader_from_a_kernels_own_error(tmp_path):
    """A tiny cached kernel, compiled once, its data file replaced by a wrong pickle: numba's
    loader raises, which is told apart from an error of the kernel's own, and the index file
    it was loading is named."""
    module = tmp_path / "tiny_kernel.py"
    module.write_text(
        "from numba import njit\n\n\n@njit(cache=True)\ndef twice(x):\n    return 2 * x\n"
    )
    code = (
        "import sys\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "from tiny_kernel import twice\n"
        "from fdi_service.estimation.kernel_cache import failing_index, raised_by_numba_cache\n"
        "try:\n"
        "    print('result', twice(21))\n"
        "except Exception as exc:\n"
        "    print('cache', raised_by_numba_cache(exc), failing_index(exc).name)\n"
        "try:\n"
        "    1 / 0\n"
        "except ZeroDivisionError as exc:\n"
        "    print('own', raised_by_numba_cache(exc))\n"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))

    def run() -> list[str]:
        out = subprocess.run(
            [sys.executable, "-c", code, str(tmp_path)],
            env=env, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        return out.stdout.split("\n")

    assert run()[:2] == ["result 42", "own False"]  # compiled and cached
    (data,) = kernel_cache.numba_folder(module, tmp_path / "numba").glob("*.nbc")
    data.write_bytes(pickle.dumps(("not", "compiled code")))
    (index,) = data.parent.glob("*.nbi")
    assert run()[:2] == [f"cache True {index.name}", "own False"]


def _index_with_data(source: Path, data: bytes) -> tuple[Path, Path]:
    """An index of this numba and of ``source`` as it is now, naming one data file."""
    import numba

    where = kernel_cache.numba_folder(source)
    where.mkdir(parents=True, exist_ok=True)
    index, datafile = where / f"{source.stem}.f-10.py311.nbi", where / f"{source.stem}.f-10.1.nbc"
    datafile.write_bytes(data)
    stamp = kernel_cache._source_stamps(source)[0]
    overloads = {"a key": datafile.name}
    index.write_bytes(pickle.dumps(numba.__version__) + pickle.dumps((stamp, overloads)))
    return index, datafile


def test_a_data_file_broken_after_the_stamp_is_dropped_and_one_as_stamped_not_read(cache):
    """The stamp records each data file's size and mtime_ns as compiled: one changed since is
    read (and, unreadable, dropped with its index); one as recorded is trusted unread, which is
    what spares each process unpickling the whole cache."""
    index, datafile = _index_with_data(KERNELS, pickle.dumps("compiled code"))
    kernel_cache.mark_ready()
    record = json.loads(kernel_cache.stamp_path("supervisor").read_text())["files"]
    assert record[str(datafile)][0] == datafile.stat().st_size
    assert kernel_cache.ready("supervisor")  # the record is no part of what must match
    stat = datafile.stat()
    datafile.write_bytes(GARBAGE + b"." * (stat.st_size - len(GARBAGE)))  # same size
    os.utime(datafile, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # and time: as stamped
    assert kernel_cache.drop_unreadable("supervisor") == 0 and index.exists()
    kernel_cache._checked.clear()
    datafile.write_bytes(GARBAGE)  # a write after the stamp: size and time changed
    assert kernel_cache.drop_unreadable("supervisor") == 1 and not index.exists()


def test_a_stale_stamps_record_is_not_trusted(cache):
    """A stamp of another Python (or numba, CPU, source): its record is of other kernels, so
    every data file is read again."""
    index, datafile = _index_with_data(KERNELS, pickle.dumps("compiled code"))
    kernel_cache.mark_ready()
    stat = datafile.stat()
    datafile.write_bytes(GARBAGE + b"." * (stat.st_size - len(GARBAGE)))
    os.utime(datafile, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # as the record says
    path = kernel_cache.stamp_path("supervisor")
    path.write_text(json.dumps({**json.loads(path.read_text()), "python": "2.7.18"}))
    assert not kernel_cache.ready("supervisor")
    assert kernel_cache.drop_unreadable("supervisor") == 1 and not index.exists()


def test_a_bad_supervisor_value_is_the_configs_error_not_the_caches(cache):
    """The compiled monitor refusing a [supervisor] value is said as the config's error, once:
    the cache is not called unreadable, its stamp stays, and nothing is compiled again."""
    from fdi_service.config import ConfigError
    from fdi_service.monitor import make_monitor

    kernel_cache.mark_ready()
    config = _config("auto")
    config["supervisor"]["adaptation_window"] = -3
    said: list[str] = []
    with pytest.raises(ConfigError, match="adaptation_window = -3: must be a whole number"):
        make_monitor(config, use="live", say=said.append)
    assert said == [] and kernel_cache.ready("supervisor") and kernel_cache._started == {}
