"""A ring buffer of the nominal filter's last steps, per run."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class History:
    """The last few steps of the nominal filter of each run, oldest first.

    The RKF and AKF start from the posterior before the detection step and seed their innovation
    windows from it; the hypothesis bank replays it from ``bank_lookback`` steps back.
    """

    x: np.ndarray  # (R, L, n) posterior before the step
    P: np.ndarray  # (R, L, n, n)
    z: np.ndarray  # (R, L, N)
    present: np.ndarray  # (R, L, N)
    u: np.ndarray  # (R, L, p) input applied over the step
    u_var: np.ndarray  # (R, L, p) variance of its error where it was unknown (held), else 0
    innovation: np.ndarray  # (R, L, N) nominal filter innovation at the step
    count: np.ndarray  # (R,) steps written so far; the ring slot is count % L

    @classmethod
    def empty(cls, runs: int, length: int, n: int, N: int, p: int) -> History:
        return cls(
            x=_slot_major(runs, length, (n,)),
            P=_slot_major(runs, length, (n, n)),
            z=_slot_major(runs, length, (N,)),
            present=_slot_major(runs, length, (N,), bool),
            u=_slot_major(runs, length, (p,)),
            u_var=_slot_major(runs, length, (p,)),
            innovation=_slot_major(runs, length, (N,)),
            count=np.zeros(runs, dtype=int),
        )

    def push(self, runs: np.ndarray, **entry: np.ndarray) -> None:
        """Write one step per run into its ring slot (no shifting: this runs every step)."""
        slot = self.count[runs] % self.x.shape[1]
        for name, value in entry.items():
            getattr(self, name)[runs, slot] = value
        self.count[runs] += 1

    def ordered(self, name: str, runs: np.ndarray) -> np.ndarray:
        """Buffer ``name`` of ``runs``, oldest step first."""
        length = self.x.shape[1]
        order = (self.count[runs, None] + np.arange(length)) % length
        return getattr(self, name)[runs[:, None], order]

    def depth(self, runs: np.ndarray) -> np.ndarray:
        """How many valid steps each run has (at most the buffer length)."""
        return np.minimum(self.count[runs], self.x.shape[1])


def _slot_major(runs: int, length: int, tail: tuple[int, ...], dtype: type = float) -> np.ndarray:
    """A (runs, length, *tail) view of zeros stored slot by slot (length, runs, *tail).

    The runs of a batch step together, so they mostly write the same slot at the same step: one
    step's entries of all runs lie side by side instead of one ring length apart. With run-major
    rings each run's write goes to a cache line of its own, a fifth to a quarter of the compiled
    steady step's work on 500 runs of the ZAGI model (``benchmarks/HISTORY.md``).

    A single run's ring is stored as the first of two, so that it is not C-contiguous either:
    numba types an array by its layout, and one layout for every batch size means one compiled
    version of each kernel that takes the history, for the daemon and a Monte Carlo batch alike.
    """
    storage = np.zeros((length, max(runs, 2), *tail), dtype=dtype)
    return storage[:, :runs].swapaxes(0, 1)
