"""Parallel loops of the kernels: Python threads calling one serial ``nogil`` kernel on parts of a range.

Every parallel kernel is written as ``kernel(start, stop, worker, *args)``: the serial loop over its
items (curves, children, tiles, texel rows ...) ``start:stop``, each item writing only its own
outputs, with ``worker`` (0 .. workers - 1) indexing its per-thread scratch. :func:`parallel_range`
splits ``0:n`` into chunks that ``numba.get_num_threads()`` threads take in turn (dynamic
scheduling: dense and empty parts even out); the kernels release the GIL (``nogil=True``).

Why not ``parallel=True`` and ``prange``: numba's parfor passes and the parallel loop's own
compilation (a second function holding the loop's body, optimized again with everything it calls)
made a kernel's compile time about twice its serial compile, and for the tile rasterizer several
times, so the first run of every command paid tens of seconds for them; the threads here cost
tens of microseconds per chunk, far below a chunk's work. The results do not depend on the split.
"""

from __future__ import annotations

import itertools
import threading
from concurrent.futures import ThreadPoolExecutor

from numba import config, get_num_threads

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()

#: Chunks per worker a range is cut into (at least ``grain`` items each): enough for the dynamic
#: scheduling to even out uneven items, few enough that the per-chunk call (~20-50 us) stays noise.
CHUNKS_PER_WORKER = 16


def _executor() -> ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(
                max_workers=max(1, int(config.NUMBA_NUM_THREADS) - 1), thread_name_prefix="hairtool-kernel"
            )
    return _pool


def workers() -> int:
    """Threads a parallel kernel uses now: ``numba.get_num_threads()`` (``NUMBA_NUM_THREADS``, or
    what ``numba.set_num_threads`` set in this thread)."""
    return max(1, get_num_threads())


def parallel_range(kernel, n: int, *args, grain: int = 1) -> None:
    """Run ``kernel(start, stop, worker, *args)`` over ``0:n`` on :func:`workers` threads (the calling
    thread is worker 0), in chunks of at least ``grain`` items; in one call where one worker would
    do or ``n <= grain``. Exceptions of any chunk are raised here."""
    n = int(n)
    if n <= 0:
        return
    count = workers()
    if count <= 1 or n <= grain:
        kernel(0, n, 0, *args)
        return
    size = max(int(grain), -(-n // (count * CHUNKS_PER_WORKER)))
    chunks = itertools.count()  # next() is atomic under the GIL

    def work(worker: int) -> None:
        while True:
            start = next(chunks) * size
            if start >= n:
                return
            kernel(start, min(start + size, n), worker, *args)

    helpers = [_executor().submit(work, w) for w in range(1, min(count, -(-n // size)))]
    try:
        work(0)
    finally:
        for f in helpers:
            f.result()
