"""The fleet's pool workers start single-threaded: the variables are set for what starts inside
the block only, and a value the operator set is kept."""

from __future__ import annotations

import os

from fdi_service.fleet.runner import _environment
from fdi_service.threads import SINGLE_THREADED


def test_the_variables_hold_inside_the_block_and_go_after(monkeypatch):
    for key in SINGLE_THREADED:
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "4")  # the operator's own choice
    with _environment(SINGLE_THREADED):
        assert os.environ["OPENBLAS_NUM_THREADS"] == "1"
        assert os.environ["OMP_NUM_THREADS"] == "4"
    assert "OPENBLAS_NUM_THREADS" not in os.environ
    assert os.environ["OMP_NUM_THREADS"] == "4"


def test_the_command_line_sets_one_blas_thread_before_numpy_loads():
    import subprocess
    import sys

    code = (  # sys.modules keeps the order of import: the defaults came before numpy
        "import sys, os, fdi_service.cli, numpy; names = list(sys.modules); "
        "print(os.environ['OPENBLAS_NUM_THREADS'], "
        "names.index('fdi_service.threads') < names.index('numpy'))"
    )
    env = {k: v for k, v in os.environ.items() if k not in SINGLE_THREADED}
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60
    )
    assert done.stdout.split() == ["1", "True"], done.stderr
