"""Kernel launches split over CPU threads.

Warp runs a CPU kernel on one thread. The element, fibril, contact-segment and assembly kernels
write only item ``tid`` of their per-item arrays (assembly is a gather, not a scatter), so a
launch over contiguous ranges of items gives bit for bit the result of one launch over all of
them. Launched from several Python threads, those ranges run at once: Warp calls a CPU kernel
through ctypes, which releases the GIL for the call. On a GPU a launch is one launch.

The number of threads is ``$WARPKNEE_THREADS``, else ``$OMP_NUM_THREADS`` (a study's worker
processes set it to their share of the cores), else the cores this process may use.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass

import warp as wp

# below this many items per thread a split saves less than its launches cost
MIN_ITEMS_PER_THREAD = 2048


@dataclass(frozen=True)
class PerItem:
    """A kernel argument with one row per launched item (``extra`` more rows: an offsets array,
    row ``tid + 1`` being read too)."""

    array: wp.array
    extra: int = 0


def per_item(array: wp.array) -> PerItem:
    """Mark ``array`` as holding row ``tid`` for item ``tid``: each range gets its own rows."""
    return PerItem(array)


def per_item_offsets(array: wp.array) -> PerItem:
    """Mark ``array`` as offsets (item ``tid`` reads rows ``tid`` and ``tid + 1``)."""
    return PerItem(array, 1)


_override: int | None = None  # using_threads()


@contextmanager
def using_threads(n: int) -> Iterator[None]:
    """CPU launches inside the block use ``n`` threads, whatever the environment says (benchmarks)."""
    global _override
    saved, _override = _override, max(1, int(n))
    try:
        yield
    finally:
        _override = saved


def cpu_threads() -> int:
    """Threads a CPU launch may use (module docstring); at least 1."""
    if _override is not None:
        return _override
    for var in ("WARPKNEE_THREADS", "OMP_NUM_THREADS"):
        value = os.environ.get(var, "").strip()
        if value:
            try:
                return max(1, int(value))
            except ValueError as exc:
                raise ValueError(f"${var} must be a whole number of threads, got {value!r}") from exc
    return available_cores()


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the system has one); at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_loaded: set[tuple[int, str]] = set()  # (kernel, device) launched once whole: compiled and loaded


def _workers(n: int) -> ThreadPoolExecutor:
    global _pool, _pool_size
    if _pool is None or _pool_size < n:
        if _pool is not None:
            _pool.shutdown(wait=True)
        _pool, _pool_size = ThreadPoolExecutor(n, thread_name_prefix="warpknee-launch"), n
    return _pool


def _ranges(dim: int, threads: int, min_items: int) -> list[tuple[int, int]]:
    parts = max(1, min(threads, dim // min_items))
    bounds = [dim * k // parts for k in range(parts + 1)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def launch_items(kernel, dim: int, inputs: Sequence, device: str) -> None:
    """``wp.launch(kernel, dim, inputs)``, split over ``cpu_threads()`` contiguous item ranges
    of at least ``MIN_ITEMS_PER_THREAD`` items on a CPU. Arguments wrapped in
    ``per_item``/``per_item_offsets`` are sliced to each range; every other argument is shared:
    the kernel must never index it by its own ``tid`` (a range's items count from 0), only
    through values it reads, and must only read it, or write rows no other item writes (never
    by atomics). A kernel that reads an array both at ``tid`` and elsewhere takes it twice."""
    plain = [x.array if isinstance(x, PerItem) else x for x in inputs]
    key = (id(kernel), str(device))
    is_cpu = wp.get_device(device).is_cpu
    ranges = _ranges(dim, cpu_threads(), MIN_ITEMS_PER_THREAD) if is_cpu else [(0, dim)]
    if len(ranges) == 1 or key not in _loaded:
        # the first launch is whole: it compiles and loads the module in this thread alone
        wp.launch(kernel, dim=dim, inputs=plain, device=device)
        _loaded.add(key)
        return

    def run(lo: int, hi: int) -> None:
        args = [x.array[lo : hi + x.extra] if isinstance(x, PerItem) else x for x in inputs]
        wp.launch(kernel, dim=hi - lo, inputs=args, device=device)

    pool = _workers(len(ranges) - 1)
    futures = [pool.submit(run, lo, hi) for lo, hi in ranges[1:]]
    run(*ranges[0])  # this thread takes the first range
    for future in futures:
        future.result()
