"""``warpknee bench stance``: a stance run measured instant by instant (it asserts nothing). Per
instant its wall time (s) with the shared prestrain apart, the Newton and linear iterations,
the factorisations and their seconds, the FE evaluations' seconds (assembly: the element and
fibril kernels, the contact integration, the sparse assembly) and of them the contact's, the
linear solves' seconds; with ``profile`` (one process, ``jobs`` 1) the profile's top entries.
Written as ``OUT/bench.json`` (stamped, for ``warpknee bench markdown``) beside the run itself
in ``OUT/run``."""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from collections.abc import Callable
from pathlib import Path

from warpknee.bench.timing import machine, print_table, save

PROFILE_ENTRIES = 20


def instant_row(record: dict) -> dict:
    """One instant's figures from its stance record (``instants/stance_PPP.json``): seconds,
    iterations and counts, the stopped attempts before a release included."""
    steps = record.get("steps", [])
    released = record.get("released", [])
    timing = record.get("timing", {})
    prestrain = record.get("prestrain_seconds", 0.0)
    newton = sum(st.get("newton_iterations", 0) + st.get("failed_newton_iterations", 0) for st in steps)
    evaluate = float(timing.get("evaluate_s", 0.0))
    contact = float(timing.get("contact_s", 0.0))
    return {
        "stance_pct": record["stance_pct"],
        "converged": record["converged"],
        "muscle_iterations": record.get("iterations", 0),
        "wall_s": record["wall_time_s"],
        "prestrain_s": prestrain,
        "own_s": record["wall_time_s"] - prestrain,
        "newton_iterations": newton + sum(r.get("newton_iterations", 0) for r in released),
        "linear_iterations": sum(st.get("linear_iterations", 0) for st in steps),
        "attempts": 1 + len(released),
        "factorisations": int(timing.get("factorisations", 0)),
        "factor_s": float(timing.get("factor_s", record.get("factor_seconds", 0.0))),
        "linear_solve_s": float(timing.get("linear_solve_s", 0.0)),
        "evaluations": int(timing.get("evaluations", 0)),
        "assembly_s": evaluate - contact,
        "contact_s": contact,
    }


def profile_entries(profiler: cProfile.Profile, n: int = PROFILE_ENTRIES) -> list[dict]:
    """The ``n`` functions that took the most time of their own, with their calls and their
    cumulative time (s)."""
    stats = pstats.Stats(profiler, stream=io.StringIO())
    rows = []
    for (file, line, name), (_, calls, own, cumulative, _) in stats.stats.items():
        where = f"{Path(file).name}:{line}({name})" if line else name
        rows.append({"function": where, "calls": calls, "own_s": own, "cumulative_s": cumulative})
    return sorted(rows, key=lambda r: -r["own_s"])[:n]


def run_stance_bench(
    knee,
    cohort: str,
    instants: list[float] | None,
    out: str | Path,
    options,
    jobs: int | str = 1,
    profile: bool = False,
    progress: Callable[[str], None] = print,
) -> dict:
    """Solve the stance instants of ``cohort`` on ``knee`` under ``options`` (``DriverOptions``)
    fresh in ``out/run`` and measure them; returns the benchmark's data (also ``out/bench.json``).
    ``profile`` needs ``jobs`` 1: the instants must run in this process to be profiled."""
    from warpknee.studies.stance import run_stance

    out = Path(out)
    if (out / "run").exists():
        raise FileExistsError(f"{out / 'run'}: a benchmark measures a fresh run; give another --out or remove it")
    if profile and jobs != 1:
        raise ValueError(f"--profile needs --jobs 1 (the instants profiled in this process), got --jobs {jobs}")
    profiler = cProfile.Profile() if profile else None
    began = time.perf_counter()
    if profiler is not None:
        profiler.enable()
    try:
        summary = run_stance(knee, cohort, instants, out / "run", options, figures=False, jobs=jobs, progress=progress)
    finally:
        if profiler is not None:
            profiler.disable()
    wall = time.perf_counter() - began
    device = options.run.device
    meta = summary["meta"]
    rows = [instant_row(r) for r in summary["instants"]]
    data: dict = {
        "machine": machine(device),
        "bench": "stance",
        "model": meta["model"],
        "cohort": meta["cohort"],
        "mode": meta["mode"],
        "device": device,
        "jobs": jobs,
        "elements": meta["elements"],
        "wall_s": wall,
        "instants": rows,
    }
    own = [r["own_s"] for r in rows]
    data["mean_own_s"] = sum(own) / len(own) if own else None
    header = [
        "instant",
        "converged",
        "own (s)",
        "prestrain (s)",
        "Newton",
        "linear",
        "factorisations",
        "factorising (s)",
        "solves (s)",
        "assembly (s)",
        "contact (s)",
    ]
    table = [
        [
            f"{r['stance_pct']:g} %",
            "yes" if r["converged"] else "no",
            f"{r['own_s']:.1f}",
            f"{r['prestrain_s']:.1f}",
            str(r["newton_iterations"]),
            str(r["linear_iterations"]),
            str(r["factorisations"]),
            f"{r['factor_s']:.1f}",
            f"{r['linear_solve_s']:.1f}",
            f"{r['assembly_s']:.1f}",
            f"{r['contact_s']:.1f}",
        ]
        for r in rows
    ]
    title = (
        f"Stance, {meta['cohort']} cohort, {meta['mode']} mode, {meta['model']} knee ({meta['elements']:,} elements), "
        f"{device}, jobs {jobs}: {wall:.0f} s on the clock"
    )
    print_table(title, header, table, data)
    if profiler is not None:
        data["profile"] = profile_entries(profiler)
        print_table(
            "Profile: the functions with the most time of their own",
            ["function", "calls", "own (s)", "cumulative (s)"],
            [
                [p["function"], str(p["calls"]), f"{p['own_s']:.1f}", f"{p['cumulative_s']:.1f}"]
                for p in data["profile"]
            ],
            data,
        )
    save(str(out / "bench.json"), data)
    progress(f"wrote {out / 'bench.json'} and the run in {out / 'run'}")
    return data
