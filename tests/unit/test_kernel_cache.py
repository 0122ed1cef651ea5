"""Which kernels a run takes ([kernels], ``estimation.kernel_cache``): numpy unless the cache
holds the compiled ones for this machine, an unwritable or foreign cache never a crash, and
the numpy path without numba. No compile runs here: a stamp is what says "compiled"."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fdi_service.config import ConfigError, default_config
from fdi_service.estimation import kernel_cache


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty NUMBA_CACHE_DIR of its own; nothing said or started before."""
    folder = tmp_path / "numba"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(folder))
    monkeypatch.delenv(kernel_cache.ENVIRONMENT, raising=False)
    monkeypatch.setattr(kernel_cache, "_said", set())
    monkeypatch.setattr(kernel_cache, "_started", {})
    return folder


def config_with(**kernels) -> dict:
    config = default_config()
    config["kernels"] = {**config["kernels"], **kernels}
    return config


def test_bad_values_are_refused_with_the_key(cache, monkeypatch):
    with pytest.raises(ConfigError, match=r"kernels\.live"):
        kernel_cache.KernelsConfig.from_config(config_with(live="fast"))
    with pytest.raises(ConfigError, match=r"kernels\.background"):
        kernel_cache.KernelsConfig.from_config(config_with(background="yes"))
    monkeypatch.setenv(kernel_cache.ENVIRONMENT, "jit")
    with pytest.raises(ConfigError, match=kernel_cache.ENVIRONMENT):
        kernel_cache.KernelsConfig.from_config(default_config())


def test_the_environment_overrides_both_kinds_of_run(cache, monkeypatch):
    monkeypatch.setenv(kernel_cache.ENVIRONMENT, "compiled")
    settings = kernel_cache.KernelsConfig.from_config(default_config())
    assert (settings.live, settings.logs) == ("compiled", "compiled")


def test_the_daemon_defaults_to_numpy_and_says_nothing(cache):
    said: list[str] = []
    assert not kernel_cache.use_compiled(default_config(), "live", said.append)
    assert said == [] and not cache.exists()


def test_an_empty_cache_runs_numpy_and_says_so_once(cache):
    said: list[str] = []
    config = config_with(live="auto", background=False)
    assert not kernel_cache.use_compiled(config, "live", said.append)
    assert not kernel_cache.use_compiled(config, "live", said.append)  # a monitor rebuilt
    assert len(said) == 1 and "running uncompiled" in said[0] and str(cache) in said[0]
    assert kernel_cache._started == {}


@pytest.mark.parametrize("mode", ["auto", "compiled"])
def test_a_cache_that_cannot_be_written_runs_numpy_and_says_so_once(
    tmp_path, cache, monkeypatch, mode
):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocker / "numba"))  # under a file: never writable
    said: list[str] = []
    config = config_with(live=mode, logs=mode)
    assert not kernel_cache.use_compiled(config, "live", said.append)
    assert not kernel_cache.use_compiled(config, "logs", said.append)
    assert len(said) == 1 and "cannot be written" in said[0] and "uncompiled" in said[0]
    assert kernel_cache._started == {}  # nothing to compile into


def test_a_stamp_for_this_machine_says_compiled(cache):
    cache.mkdir()
    kernel_cache.mark_ready(("supervisor",))
    config = config_with(live="auto", background=False)
    assert kernel_cache.use_compiled(config, "live", print)
    assert not kernel_cache.ready("logs")  # the log path's kernels are not stamped


@pytest.mark.parametrize(
    "change",
    [
        {"numba": "0.1.0"},  # another numba
        {"cpu": "0123456789abcdef"},  # another CPU
        {"python": "3.0.0"},
    ],
)
def test_a_cache_from_another_version_or_cpu_is_not_trusted(cache, change):
    cache.mkdir()
    kernel_cache.mark_ready(("supervisor",))
    path = kernel_cache.stamp_path("supervisor")
    path.write_text(json.dumps(json.loads(path.read_text()) | change))
    said: list[str] = []
    config = config_with(live="auto", background=False)
    assert not kernel_cache.use_compiled(config, "live", said.append)
    assert len(said) == 1 and "not compiled yet" in said[0]


def test_an_edited_kernel_source_makes_the_stamp_stale(cache, monkeypatch, tmp_path):
    source = tmp_path / "kernels.py"
    source.write_text("x = 1\n")
    monkeypatch.setitem(kernel_cache.GROUPS, "supervisor", (source,))
    cache.mkdir()
    kernel_cache.mark_ready(("supervisor",))
    assert kernel_cache.ready("supervisor")
    source.write_text("x = 22\n")
    assert not kernel_cache.ready("supervisor")


def test_a_garbled_stamp_is_not_ready(cache):
    cache.mkdir()
    kernel_cache.stamp_path("supervisor").write_text("{not json")
    assert not kernel_cache.ready("supervisor")


def test_the_numpy_monitor_and_its_rehearsal_never_load_numba(tmp_path):
    """The daemon's monitor under the defaults, stepped through a synthetic fault and its
    rehearsal, in a fresh interpreter: numba is not imported."""
    code = (
        "import sys\n"
        "from fdi_service.monitor import make_monitor\n"
        "from fdi_service.rehearsal import rehearse\n"
        "from fdi_service.outputs.alerts import AlertsConfig\n"
        "from fdi_service.mavlink import dialect\n"
        "from fdi_service.config import default_config\n"
        "config = default_config()\n"
        "monitor = make_monitor(config, use='live')\n"
        "events = rehearse(monitor.model, monitor.supervisor_config, AlertsConfig(),\n"
        "                  dialect.load(), compiled=monitor.compiled)\n"
        "assert not monitor.compiled and events\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'llvmlite')))\n"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    env.pop(kernel_cache.ENVIRONMENT, None)
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_run_command_imports_none_of_the_batch_work():
    code = (
        "import sys\n"
        "from fdi_service.cli import build_parser\n"
        "build_parser(('run',))\n"
        "from fdi_service import service, monitor\n"
        "heavy = ('numba', 'llvmlite', 'dask', 'pyarrow', 'rerun')\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & set(heavy)))\n"
        "print(sorted(m for m in sys.modules if m.startswith(('fdi_service.evaluation',\n"
        "      'fdi_service.fleet', 'fdi_service.ingest.batch', 'fdi_service.commands.warm'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["[]", "[]"]


def test_unreadable_index_files_are_dropped(tmp_path):
    """What the background compile does first: numba fails on an index it cannot unpickle;
    dropped, it compiles that kernel again."""
    folder = tmp_path / "numba" / "estimation_0"
    folder.mkdir(parents=True)
    (folder / "kernels.glr_step-45.py311.nbi").write_bytes(b"\x80\x04truncated")
    kept = folder / "notes.txt"
    kept.write_text("not numba's")
    assert kernel_cache.drop_unreadable_indexes(tmp_path / "numba") == 1
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]


def test_the_background_compile_refuses_an_unknown_group(capsys):
    from fdi_service.commands import warm

    assert warm.main(["everything"]) == 2
    assert "usage" in capsys.readouterr().err


def test_a_warm_part_must_be_one_of_the_parts(capsys):
    from fdi_service.commands import warm

    assert warm.main(["--part", "everything", "zagi"]) == 2
    assert "usage" in capsys.readouterr().err


def test_the_warm_parts_compile_every_kernel_module_of_the_groups():
    from fdi_service.commands import warm

    parted = {module for _, modules in warm.PARTS.values() for module in modules}
    for sources in kernel_cache.GROUPS.values():
        for path in sources:
            package = "estimation" if path.parent == kernel_cache.HERE else "ingest"
            assert f"fdi_service.{package}.{path.stem}" in parted, path


def test_groups_name_real_sources():
    for sources in kernel_cache.GROUPS.values():
        assert all(Path(path).is_file() for path in sources)


def test_a_stamped_cache_numba_cannot_read_falls_back_to_numpy(cache, tmp_path):
    """A stamp says compiled, but an index file is garbage (numba raises on it): the monitor
    runs numpy, says so, and drops the stamp so that the next compile repairs the cache."""
    where = (  # where numba looks for the first kernel loaded (in a process of its own: numba
        # takes its cache folder once, at import)
        "from pathlib import Path\n"
        "from fdi_service.estimation import kernels\n"
        "cache = kernels.glr_step._cache\n"
        "print(Path(cache._cache_path).name, cache._cache_file._index_name)\n"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "elsewhere"))
    names = subprocess.run(
        [sys.executable, "-c", where], env=env, capture_output=True, text=True, timeout=120
    )
    assert names.returncode == 0, names.stderr
    subfolder, index = names.stdout.split()
    (cache / subfolder).mkdir(parents=True)
    (cache / subfolder / index).write_bytes(b"\x80\x04garbage")
    kernel_cache.mark_ready(("supervisor",))
    code = (
        "from fdi_service.config import default_config\n"
        "from fdi_service.monitor import make_monitor\n"
        "config = default_config()\n"
        "config['kernels'] = {'live': 'auto', 'logs': 'auto', 'background': False}\n"
        "monitor = make_monitor(config, use='live', say=print)\n"
        "print('compiled', monitor.compiled)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=dict(os.environ), capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "compiled kernels failed to load" in out.stdout and "running uncompiled" in out.stdout
    assert out.stdout.strip().endswith("compiled False")
    assert not kernel_cache.stamp_path("supervisor").exists()


def test_numba_loaded_first_by_the_cache_check_still_caches_in_the_users_cache(tmp_path):
    """A script that replays a log through the API reaches the cache check (which imports
    numba) before any kernel module: numba must still take the user's cache directory and
    level 1, or every kernel would compile again into a cache beside its source."""
    code = (
        "from fdi_service.estimation import kernel_cache\n"
        "source = kernel_cache.GROUPS['logs'][0]\n"
        "folder = kernel_cache.numba_folder(source)\n"
        "folder.mkdir(parents=True)\n"
        "(folder / f'{source.stem}.f-1.py311.nbi').write_bytes(b'not an index')\n"
        "assert kernel_cache.drop_unreadable('logs') == 1\n"
        "import numba\n"
        "print(numba.config.CACHE_DIR, int(numba.config.OPT), sep='\\n')\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "NUMBA_OPT")}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    folder, level = out.stdout.splitlines()
    assert Path(folder) == tmp_path / "fdi-service" / "numba"
    assert level == "1"
