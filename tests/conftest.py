"""Test-suite settings shared by every folder."""

from __future__ import annotations

import os

from fdi_service.threads import single_threaded_defaults

# One BLAS thread per process, as the commands run (fdi_service.threads): set before numpy is
# first imported, here and in the xdist workers and subprocesses that inherit it. With
# OpenBLAS's default of a thread per core, the suite's in-process fits (a least-squares solve
# 68 ms against 4 ms with one thread) spin on the cores the other worker needs.
single_threaded_defaults()

from hypothesis import settings  # noqa: E402

# CI runs the property tests with a fixed example sequence, so a submission's result does not
# depend on the draw; a developer's run keeps exploring new examples (and its local database).
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

# Runs take the compiled kernels in the suite, as they did before there was a choice ([kernels]
# in the configuration); the tests of the numpy daemon and of the choice set their own.
os.environ.setdefault("FDI_SERVICE_KERNELS", "compiled")


def pytest_collection_modifyitems(config, items) -> None:
    """The longest work first, each module kept whole (its fixtures are set up once): first the
    modules with a test marked ``slow`` by itself (one long test, which no worker can share),
    then the modules marked ``slow`` as a whole, then the rest, each in collection order; and
    before all of them the modules marked ``no_kernels``, which run while deploy/test.sh
    compiles the kernels (the others wait for it, see below). Spread over workers in this order
    (deploy/test.sh: ``--dist loadscope``), no worker is left on a long test after the others
    have run out of work."""
    tier: dict[str, tuple[int, int]] = {}
    for item in items:
        own = any(mark.name == "slow" for mark in item.own_markers)
        rank = 0 if own else 1 if item.get_closest_marker("slow") else 2
        early = 0 if item.get_closest_marker("no_kernels") else 1
        tier[item.module.__name__] = min((early, rank), tier.get(item.module.__name__, (1, 2)))
    items.sort(key=lambda item: tier[item.module.__name__])  # stable: order kept within


_compile_awaited = False  # this process has waited out a compile in progress, if there was one


def pytest_runtest_setup(item) -> None:
    """Before its first test a process waits for a compile into the kernel cache in progress
    (deploy/test.sh starts the tests beside it), unless the test's module is marked
    ``no_kernels``: it loads no compiled kernel, so it runs beside the compile. A kernel
    loaded during the compile would be compiled a second time, by this process."""
    global _compile_awaited
    if _compile_awaited or item.get_closest_marker("no_kernels"):
        return
    from fdi_service.estimation.kernel_cache import await_compile

    await_compile()
    _compile_awaited = True
