"""Test-suite settings shared by every folder."""

from __future__ import annotations

import os

from hypothesis import settings

# CI runs the property tests with a fixed example sequence, so a submission's result does not
# depend on the draw; a developer's run keeps exploring new examples (and its local database).
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

# Runs take the compiled kernels in the suite, as they did before there was a choice ([kernels]
# in the configuration); the tests of the numpy daemon and of the choice set their own.
os.environ.setdefault("FDI_SERVICE_KERNELS", "compiled")


def pytest_collection_modifyitems(config, items) -> None:
    """Modules holding a ``slow`` test first, each module kept whole (its fixtures are set up
    once): spread over workers (``-n``, ``--dist loadscope`` in deploy/test.sh), the longest
    modules start at once instead of leaving one worker on them after the rest are done."""
    slow = {item.module.__name__ for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.module.__name__ not in slow)  # stable: order kept within
