"""The step kernels' 70-odd arguments kept in one numba struct, handed over as one.

numba unboxes every argument of every call, and after the 0.1 s a live service sleeps between
the simulator's bursts each of them is a cache miss, so one struct to unbox makes the call
cheaper than 70 arrays do, warm and cold (``benchmarks/live_loop.py`` measures the live path
fed burst by burst after real sleeps). The isolating kernel takes 74 and runs some 20 steps a
fault, the same way. A struct holds the tuple
``compiled_step.steady_arguments`` (or ``isolating_arguments``) built, the same arrays, not
copies, so it goes stale when that tuple does: ``compiled_step.Kept`` holds both.
``step_kernels.steady_step`` and ``bank_kernels.isolating_step`` take the struct themselves
and unpack it: a wrapper kernel that unpacked it for them would link the whole step into a
second compiled function and optimise it again.
"""

from __future__ import annotations

from typing import Any

from fdi_service.estimation.kernels import kernel  # sets NUMBA_CACHE_DIR before numba loads

# isort: off
from numba.core import types
from numba.experimental import structref

# isort: on


@structref.register
class HeldType(types.StructRef):
    """numba's type of :class:`Held`: one field, the tuple of the kernel's arguments."""

    def preprocess_fields(self, fields: Any) -> tuple:
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class Held(structref.StructRefProxy):
    """``Held(arguments)``: the tuple, boxed once for every later call (made by :func:`held`)."""

    @property
    def arguments(self) -> tuple:
        """The tuple back in Python (for the tests: its arrays are the supervisor's)."""
        return _arguments(self)


structref.define_proxy(Held, HeldType, ["arguments"])


@kernel()
def held(arguments):
    """``Held(arguments)``, compiled and cached: the constructor numba makes for the proxy is
    compiled anew in every process (a second at each start for a tuple of 70). One compiled
    version for each kernel's tuple."""
    return Held(arguments)


@kernel()
def _arguments(held):
    return held.arguments
