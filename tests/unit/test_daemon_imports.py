"""What the daemon loads: `fdi-service run`'s parser, service and monitor built for the ZAGI
and for an identified airframe (carbonz), rehearsed as at start, in a fresh interpreter. None
of the batch work (numba, dask, pyarrow, the evaluation, the fleet, the fast log path), no Rerun
unless asked, and neither scipy.stats nor, for an airframe given by its matrices, scipy.optimize
(together about 40 MB of the daemon's memory)."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from collections.abc import Callable

import pytest

from fdi_service.estimation import kernel_cache

BUILD = """
import json, sys
from fdi_service.cli import build_parser
from fdi_service.config import load_config, with_airframe
from fdi_service.service import Service

build_parser(('run',))
config = with_airframe(load_config(None), sys.argv[1])
config['link'] = dict(config.get('link', {}), connect='udpin:127.0.0.1:0', out=[])
service = Service(config)
service.rehearse_fault()
print(json.dumps(sorted(sys.modules)))
"""
HEAVY = ("numba", "llvmlite", "dask", "distributed", "pyarrow", "rerun", "pandas", "scipy.stats")
BATCH = (
    "fdi_service.evaluation",
    "fdi_service.fleet",
    "fdi_service.replay_batch",
    "fdi_service.ingest.batch",
    "fdi_service.ingest.tlog_fast",
    "fdi_service.identification.identify",
    "fdi_service.commands.warm",
    "fdi_service.outputs.rerun_log",
)


def _modules(airframe: str, tmp_path) -> set[str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    env.pop(kernel_cache.ENVIRONMENT, None)
    out = subprocess.run(
        [sys.executable, "-c", BUILD, airframe],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def _loaded(modules: set[str], prefixes: tuple[str, ...]) -> list[str]:
    return sorted(m for m in modules if any(m == p or m.startswith(p + ".") for p in prefixes))


@pytest.fixture(scope="module")
def daemon_modules(tmp_path_factory) -> Callable[[str], set[str]]:
    """:func:`_modules` by airframe, each built once (a process on an empty numba cache of its
    own) for the tests here that read what the daemon loaded."""
    return functools.cache(lambda airframe: _modules(airframe, tmp_path_factory.mktemp(airframe)))


@pytest.mark.parametrize("airframe", ["zagi", "carbonz"])
def test_the_daemon_loads_none_of_the_batch_work(airframe, daemon_modules):
    modules = daemon_modules(airframe)
    assert "fdi_service.service" in modules and "scipy.special" in modules  # it did build
    assert _loaded(modules, HEAVY) == []
    assert _loaded(modules, BATCH) == []


def test_an_airframe_given_by_its_matrices_needs_no_solver(daemon_modules):
    """The ZAGI is trimmed at start (scipy.optimize); the identified airframe is not."""
    assert "scipy.optimize" in daemon_modules("zagi")
    assert _loaded(daemon_modules("carbonz"), ("scipy.optimize",)) == []


def test_the_normal_tails_are_scipy_stats_norms():
    """What the redundancy tests take instead of scipy.stats.norm gives its numbers."""
    import numpy as np
    import scipy.stats

    from fdi_service.estimation.chisquare import norm

    q = np.array([0.0, 1e-300, 1e-12, 1e-6, 0.05, 0.5, 0.95, 1.0])
    np.testing.assert_allclose(norm.isf(q), scipy.stats.norm.isf(q), rtol=1e-14)
    x = np.array([-np.inf, -3.0, 0.0, 1.5, 7.0, 37.0, np.inf])
    np.testing.assert_allclose(norm.sf(x), scipy.stats.norm.sf(x), rtol=1e-14, atol=0)
    assert np.isnan(norm.isf(1.5)) and np.isnan(scipy.stats.norm.isf(1.5))


VERSION = """
import json, sys
from {module} import main
assert main(["--version"]) == 0
print(json.dumps(sorted(sys.modules)))
"""


@pytest.mark.parametrize(
    ("module", "program"), [("fdi_service.cli", "fdi-service"), ("sim_bridge.cli", "sim-bridge")]
)
def test_the_version_is_printed_without_the_simulator_or_the_estimator(module, program):
    out = subprocess.run(
        [sys.executable, "-c", VERSION.format(module=module)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    first, *_, last = out.stdout.strip().splitlines()
    assert first.startswith(f"{program} ")
    heavy = ("numpy", "scipy", "sim_bridge.simulator", "fdi_service.estimation")
    assert _loaded(set(json.loads(last)), heavy) == []
