"""One compile at a time per kernel cache: whoever would load the kernels while another process
compiles them waits for it (kernel_cache.await_compile), except the compile's own processes."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from fdi_service.estimation import kernel_cache

HOLDER = """
import sys
from fdi_service.estimation import kernel_cache
with kernel_cache.compiling():
    print("held", flush=True)
    sys.stdin.read()  # until the test closes our stdin
"""


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv(kernel_cache.COMPILING, raising=False)
    monkeypatch.setattr(kernel_cache, "_said", set())
    return tmp_path


@pytest.fixture
def holder(cache):
    """Another process compiling into the cache: it holds the lock until stdin is closed."""
    process = subprocess.Popen(
        [sys.executable, "-c", HOLDER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert process.stdout.readline().strip() == "held"
    yield process
    process.stdin.close()
    process.wait(timeout=30)


def test_nobody_compiling_returns_at_once(cache):
    said: list[str] = []
    kernel_cache.await_compile(said.append)  # no lock file yet
    with kernel_cache.compiling():
        pass
    kernel_cache.await_compile(said.append)  # a lock file, nobody holding it
    assert said == []


def test_a_compile_in_another_process_is_waited_for_and_said_once(cache, holder):
    said: list[str] = []
    waiter = threading.Thread(target=kernel_cache.await_compile, args=(said.append,))
    waiter.start()
    waiter.join(0.5)
    assert waiter.is_alive()  # still waiting: the other process holds the lock
    holder.stdin.close()
    waiter.join(30)
    assert not waiter.is_alive()
    assert said == [f"waiting for the kernels being compiled into {cache}"]


def test_the_compiles_own_processes_do_not_wait_for_it(cache, holder, monkeypatch):
    monkeypatch.setenv(kernel_cache.COMPILING, "1")  # as compiling() sets it for its children
    said: list[str] = []
    kernel_cache.await_compile(said.append)
    assert said == []


def test_compiling_marks_this_process_and_unmarks_it_after(cache):
    with kernel_cache.compiling():
        assert os.environ[kernel_cache.COMPILING] == "1"
        kernel_cache.await_compile()  # the compile itself: no wait on its own lock
    assert kernel_cache.COMPILING not in os.environ


def test_a_lock_file_this_process_cannot_open_is_no_wait(cache, holder, monkeypatch):
    def refused(*args, **kwargs):
        raise PermissionError(13, "Permission denied")  # a cache another user's compile owns

    monkeypatch.setattr(kernel_cache, "open", refused, raising=False)  # before the builtin
    said: list[str] = []
    kernel_cache.await_compile(said.append)  # returns, though the other process holds the lock
    assert said == []


def test_the_compile_refuses_a_cache_it_cannot_write_with_one_line(tmp_path, monkeypatch, capsys):
    from fdi_service.commands import warm

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocker / "numba"))  # under a file: no folder
    assert warm.main([]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"numba cache {blocker / 'numba'} cannot be written (Not a directory): nothing compiled"
    ]
