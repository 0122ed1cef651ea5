"""The fleet's Dask settings: the environment an operator exports means the same to Dask."""

from __future__ import annotations

import pytest

from fdi_service.fleet.cluster import QUIET, environment


def test_the_exported_environment_reads_back_as_the_settings() -> None:
    config = pytest.importorskip("dask.config")
    read = config.collect_env(environment())
    for key, value in QUIET.items():
        assert config.get(key, config=read) == value
