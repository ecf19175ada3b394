"""How many rows a kernel's per-thread scratch needs."""

from __future__ import annotations

from numba import config, get_num_threads


def thread_rows() -> int:
    """Rows of per-thread scratch indexed by a kernel's ``worker`` (:mod:`hairtool.kernels.threads`):
    enough for every thread there may be (ids below ``NUMBA_NUM_THREADS``), not only for the
    ``set_num_threads`` count in force (the kernels index without bounds checks)."""
    return max(int(config.NUMBA_NUM_THREADS), get_num_threads())
