"""Timing helpers for benchmarks (they measure; they never assert)."""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import warp as wp

import warpknee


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
    name = str(wp.get_device(device).name) if device != "cpu" else platform.processor() or platform.machine()
    return f"{name} ({device}), {os.cpu_count()} cores, Python {platform.python_version()}, Warp {wp.__version__}"


def print_table(title: str, header: list[str], rows: list[list[str]], data: dict | None = None) -> None:
    """Print a Markdown table; with ``data``, keep it there too (``data["tables"]``) for the JSON."""
    if data is not None:
        data.setdefault("tables", []).append({"title": title, "header": header, "rows": rows})
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")
    print("| " + " | ".join(h.ljust(w) for h, w in zip(header, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in rows:
        print("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |")


def stamp() -> dict:
    """When and from what a benchmark was measured: the date, the commit of the checkout the
    package runs from (or its version where it is not one), and the Warp version."""
    try:
        here = Path(warpknee.__file__).resolve().parent
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {
        "date": datetime.date.today().isoformat(),
        "commit": commit or f"warpknee {warpknee.__version__}",
        "warp": wp.__version__,
        "python": platform.python_version(),
        "cores": os.cpu_count(),
    }


def save(out: str | None, data: dict) -> None:
    """Write ``data`` as JSON to ``out`` (if given), stamped (``stamp``)."""
    if out:
        data.setdefault("stamp", stamp())
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(data, indent=2))


def markdown(data: dict) -> str:
    """The tables of a benchmark's JSON as Markdown for docs/benchmarks.md, each stamped with the
    date, commit, machine and Warp version it was measured with."""
    s = data.get("stamp", {})
    line = (
        f"Measured {s.get('date', '(no date)')}, commit `{s.get('commit', '?')}`, {data.get('machine', '?')}, "
        f"Warp {s.get('warp', '?')}."
    )
    out = []
    for table in data.get("tables", []):
        out += [
            f"### {table['title']}",
            "",
            line,
            "",
            "| " + " | ".join(table["header"]) + " |",
            "|" + "|".join("---" for _ in table["header"]) + "|",
        ]
        out += ["| " + " | ".join(str(c) for c in row) + " |" for row in table["rows"]]
        out.append("")
    return "\n".join(out)
