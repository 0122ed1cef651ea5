"""Compiled kernels against their numpy references (random models, 1e-9), and the cache."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _random_models import random_model

from fdi_service.estimation.glr import BiasGLR
from fdi_service.estimation.kalman import steady_state_covariance
from fdi_service.model.linear_model import LinearModel

ROOT = Path(__file__).resolve().parents[2]


def glr_pair(model: LinearModel, runs: int, length: int) -> tuple[BiasGLR, BiasGLR]:
    P = steady_state_covariance(model)
    prior = model.A @ P @ model.A.T + model.process_noise
    S_inv = np.linalg.inv(model.H @ prior @ model.H.T + model.R)
    gain = prior @ model.H.T @ S_inv
    make = lambda: BiasGLR.create(model, gain, S_inv, runs, length, 1e-7)  # noqa: E731
    return make(), make()


@pytest.mark.parametrize("seed", range(6))
def test_glr_kernel_equals_the_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    model = random_model(rng)
    runs, length = 4, int(rng.integers(2, 25))
    compiled, reference = glr_pair(model, runs, length)
    for step in range(3 * length):
        whitened = rng.normal(size=(runs, model.n_measurements))
        if step % 7 == 3:  # some runs only (an index array), and a reset (young onsets)
            who = np.array([0, 2])
            compiled.reset(np.array([1]))
            reference.reset(np.array([1]))
        else:
            who = slice(None)
        got = compiled.push(who, whitened[who])
        want = reference.push_reference(who, whitened[who])
        np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(got[1], want[1])
        np.testing.assert_array_equal(got[2], want[2])
        np.testing.assert_allclose(compiled.correlation, reference.correlation, rtol=1e-9)
        np.testing.assert_array_equal(compiled.age, reference.age)


def test_glr_kernel_ties_go_to_the_first_hypothesis_and_onset():
    """Every statistic 0 (run 0: no innovation at all): the first hypothesis and onset, as
    numpy's argmax; run 1 beside it gets innovations from its fifth step on."""
    rng = np.random.default_rng(9)
    model = random_model(rng)
    compiled, reference = glr_pair(model, 2, 6)
    for step in range(8):
        whitened = np.zeros((2, model.n_measurements))
        whitened[1] = 0.0 if step < 4 else 1.0
        got, want = (
            compiled.push(slice(None), whitened),
            reference.push_reference(slice(None), whitened),
        )
        for value, reference_value in zip(got[1:], want[1:], strict=True):
            np.testing.assert_array_equal(value, reference_value)
        assert got[1][0] == 0 and got[2][0] == 1  # run 0: every statistic 0


def test_compiled_kernels_are_cached_outside_a_read_only_install(tmp_path):
    # the package copied to a folder nothing may write into; the cache goes to the user's
    install, cache = tmp_path / "install", tmp_path / "cache"
    shutil.copytree(ROOT / "fdi_service", install / "fdi_service", ignore=_no_pycache)
    for path in sorted(install.rglob("*"), reverse=True):
        path.chmod(0o555 if path.is_dir() else 0o444)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env |= {"PYTHONPATH": str(install), "XDG_CACHE_HOME": str(cache)}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    code = (
        "from fdi_service.estimation import kernel_cache, kernels\n"
        "kernels.warm()\n"
        "print(kernel_cache.cache_dir())\n"
    )
    try:
        for _ in range(2):  # compile, then load
            done = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
            )
            assert done.returncode == 0, done.stderr
        assert Path(done.stdout.strip()) == cache / "fdi-service" / "numba"
        assert list((cache / "fdi-service" / "numba").rglob("*.nbi"))
        assert not list(install.rglob("*.nbi"))  # nothing written beside the source
    finally:
        for path in install.rglob("*"):
            path.chmod(0o755 if path.is_dir() else 0o644)


def _no_pycache(_folder, names):
    return [n for n in names if n == "__pycache__"]
