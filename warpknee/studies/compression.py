"""``warpknee study compression``: the knee alone at full extension under axial compression
(METHOD section 7): the femur fixed, the tibia's flexion held, its other rotations and all
translations free, the patella free, ligaments prestrained first."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpknee.deck.options_table import options_as_toml_values
from warpknee.knee.model import Knee
from warpknee.knee.options import KneeRunOptions
from warpknee.knee.run import KneeRun
from warpknee.report.figures import curves, plateau_pressure_map
from warpknee.report.progress import live_progress, verbose_progress
from warpknee.report.tables import write_levels_csv
from warpknee.store.atomic import write_record_atomic
from warpknee.store.provenance import run_stamp
from warpknee.studies.levels import Level, elapsed_s, knee_changes, knee_run_record, progress_line, sweep


@dataclass
class CompressionPlan:
    """The load levels of ``warpknee study compression`` (``[compression]`` of a configuration)."""

    max_force_N: float = 2000.0  # the largest axial load
    levels: int = 8  # load levels, evenly spaced up to max_force_N
    increment_N: float = 100.0  # largest load increment within a level: a joint closing under a large jump overshoots
    maps_at: tuple[float, ...] = (1000.0,)  # loads (N) whose plateau pressure maps are drawn
    # the load levels (N) themselves, rising, where the loads of measurements are wanted (METHOD
    # section 8: 445, 1,000 and 1,335 N); empty: ``levels`` evenly spaced up to max_force_N
    loads_N: tuple[float, ...] = ()


# beyond about 15 body weights no cadaver knee was loaded, and the knee's meshes invert first
MAX_FORCE_N = 10_000.0
MAX_LEVELS = 100


def run_compression(
    knee: Knee,
    out: str | Path,
    max_force_N: float = 2000.0,
    levels: int = 8,
    options: KneeRunOptions | None = None,
    progress=print,
    maps_at=(1000.0,),
    increment_N: float = 100.0,
    resume: bool = False,
    verbose: bool = False,
    start_from: str | Path | None = None,
    start_from_levels: str = "all",
    other_dimensions: bool = False,
    config_source: str | None = None,
    loads_N: tuple[float, ...] = (),
) -> dict:
    """Solve the prestrain step, then each load level (``loads_N``, or ``levels`` evenly spaced up
    to ``max_force_N``); write summary.json after every level
    (nothing computed is lost if a later one fails), then the CSV table and the figures. A level
    that does not converge ends the study with ``meta.message`` set (with the trend of the
    tibia's rotational stiffness) and ``meta.completed`` false. ``resume``: go on from the
    checkpoint an interrupted run of the same study left in ``out`` (``levels.sweep``). ``verbose``: a
    progress line for every FE solve too. ``start_from``: the output folder of this study on another
    mesh of the knee (the simplified one for the refined), whose state at each level that level
    starts from (``levels.sweep``); ``start_from_levels``: "all" its levels, or only the "first" (the prestrain;
    the others along this knee's own path); ``other_dimensions``: let those states be of a knee of
    other dimensions, as starts (``levels.sweep``). ``config_source``: the configuration file the
    options came from, recorded with them in ``meta.configuration``."""
    out = Path(out)
    options = options or KneeRunOptions()
    loads_N = tuple(float(f) for f in loads_N)
    if loads_N:
        rising = all(b > a for a, b in zip(loads_N, loads_N[1:]))
        if not all(math.isfinite(f) and 0.0 < f <= MAX_FORCE_N for f in loads_N) or not rising:
            raise ValueError(f"compression study: loads_N must rise within (0, {MAX_FORCE_N:g}] N, got {list(loads_N)}")
        max_force_N, levels = loads_N[-1], len(loads_N)
    if not (math.isfinite(max_force_N) and 0.0 < max_force_N <= MAX_FORCE_N):
        raise ValueError(f"compression study: max_force_N must lie in (0, {MAX_FORCE_N:g}] N, got {max_force_N!r}")
    if isinstance(levels, bool) or not isinstance(levels, int) or not 1 <= levels <= MAX_LEVELS:
        raise ValueError(f"compression study: levels must be a whole number in 1..{MAX_LEVELS}, got {levels!r}")
    t0 = time.perf_counter()
    run = KneeRun.start(knee, options)
    live_progress(run, progress)
    if verbose:
        verbose_progress(run, progress)
    summary = {
        "meta": {
            "study": "compression",
            "run": run_stamp(),
            "model": knee.name,
            "device": options.device,
            "elements": knee.mesh.n_elements,
            "nodes": knee.mesh.n_nodes,
            "max_force_N": max_force_N,
            "quadriceps_tone_N": options.quadriceps_tone_N,
            "preload_N": options.preload_N,
            "stabilization": list(options.stabilization),
            "completed": False,
            "message": "",
        },
        "levels": [],
    }
    summary["meta"]["knee_fingerprint"] = knee.fingerprint()
    summary["meta"]["configuration"] = {
        "source": config_source,
        "compression": options_as_toml_values(
            CompressionPlan(max_force_N, levels, increment_N, tuple(maps_at), loads_N)
        ),
        **knee_run_record(options, knee),
    }
    summary["meta"].update(knee_changes(knee))
    progress(f"compression: {knee.name} knee, {knee.mesh.n_elements:,} elements; prestraining the ligaments")
    loads = [options.preload_N] + (list(loads_N) or list(np.linspace(0.0, max_force_N, levels + 1)[1:]))
    # increments of at most increment_N: a joint closing under a large jump overshoots
    plan = [
        Level(
            force,
            "prestrain" if k == 0 else f"{force:.0f} N",
            run.loads(axial_N=force),
            4 if k == 0 else max(1, int(np.ceil((force - loads[k - 1]) / increment_N))),
            f"{force:.0f}N",
            f"Tibial plateau pressure, {force:.0f} N axial ({knee.name})",
            force,
        )
        for k, force in enumerate(loads)
    ]

    def describe(level: dict) -> str:
        menisci = f"menisci {100 * level['contact']['menisci_share']:4.1f} %"
        return progress_line(f"{level['axial_force_N']:7.0f} N", level, menisci)

    figures = sweep(
        run,
        plan,
        summary,
        "axial_force_N",
        "N",
        out,
        progress,
        t0,
        describe,
        maps_at,
        resume=resume,
        start_from=None if start_from is None else Path(start_from),
        start_from_levels=start_from_levels,
        other_dimensions=other_dimensions,
    )
    if not summary["levels"]:
        write_record_atomic(out / "summary.json", summary)
        return summary
    fig = out / "figures"
    title = f"Tibial plateau pressure, {summary['levels'][-1]['axial_force_N']:.0f} N axial"
    figures["pressure_map_final"] = str(plateau_pressure_map(run, fig / "plateau_pressure_final.png", title))
    title = f"Compression at full extension ({knee.name})"
    figures["curves"] = str(
        curves(summary["levels"], "axial_force_N", "axial force (N)", fig / "compression.png", title)
    )
    summary["figures"] = figures
    summary["meta"]["wall_time_s"] = elapsed_s(summary, t0)
    write_record_atomic(out / "summary.json", summary)
    write_levels_csv(out / "levels.csv", summary["levels"], "axial_force_N")
    return summary
