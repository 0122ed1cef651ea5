"""The fleet's pool workers start single-threaded: the variables are set for what starts inside
the block only, and a value the operator set is kept."""

from __future__ import annotations

import os

from fdi_service.fleet.runner import SINGLE_THREADED, _environment


def test_the_variables_hold_inside_the_block_and_go_after(monkeypatch):
    for key in SINGLE_THREADED:
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "4")  # the operator's own choice
    with _environment(SINGLE_THREADED):
        assert os.environ["OPENBLAS_NUM_THREADS"] == "1"
        assert os.environ["OMP_NUM_THREADS"] == "4"
    assert "OPENBLAS_NUM_THREADS" not in os.environ
    assert os.environ["OMP_NUM_THREADS"] == "4"
