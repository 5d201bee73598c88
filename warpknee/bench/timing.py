"""Timing helpers for benchmarks (they measure; they never assert)."""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

import warp as wp


def best_of(fn: Callable[[], None], repeat: int, device: str) -> float:
    """Smallest wall time (s) of ``repeat`` calls, synchronising the device around each."""
    best = float("inf")
    for _ in range(repeat):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        best = min(best, time.perf_counter() - t0)
    return best


def machine(device: str) -> str:
    import os

    name = str(wp.get_device(device).name) if device != "cpu" else platform.processor() or platform.machine()
    return f"{name} ({device}), {os.cpu_count()} cores, Python {platform.python_version()}, Warp {wp.__version__}"


def print_table(title: str, header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")
    print("| " + " | ".join(h.ljust(w) for h, w in zip(header, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in rows:
        print("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |")


def save(out: str | None, data: dict) -> None:
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(data, indent=2))
