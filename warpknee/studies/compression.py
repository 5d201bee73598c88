"""``warpknee study compression``: the knee alone at full extension under axial compression
(METHOD section 7): the femur fixed, the tibia's flexion held, its other rotations and all
translations free, the patella free, ligaments prestrained first."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from warpknee.fe.newton import ConvergenceError
from warpknee.knee import Knee
from warpknee.report.atomic import write_json_atomic

from .figures import curves, plateau_pressure_map, pressure_maps
from .knee_state import KneeRun, KneeRunOptions, level_record, live_progress, stability_note
from .tables import write_levels_csv


def run_compression(knee: Knee, out: str | Path, max_force_N: float = 2000.0, levels: int = 8,
                    options: KneeRunOptions | None = None, progress=print, maps_at=(1000.0,),
                    increment_N: float = 100.0) -> dict:  # fmt: skip
    """Solve the prestrain step, then each load level; write summary.json after every level
    (nothing computed is lost if a later one fails), then the CSV table and the figures. A level
    that does not converge ends the study with ``meta.message`` set (with the trend of the
    tibia's rotational stiffness) and ``meta.completed`` false."""
    out = Path(out)
    options = options or KneeRunOptions()
    t0 = time.perf_counter()
    run = KneeRun.start(knee, options)
    live_progress(run, progress)
    summary = {"meta": {"study": "compression", "model": knee.name, "device": options.device,
                        "elements": knee.mesh.n_elements, "nodes": knee.mesh.n_nodes,
                        "max_force_N": max_force_N, "quadriceps_tone_N": options.quadriceps_tone_N,
                        "preload_N": options.preload_N, "stabilization": list(options.stabilization),
                        "completed": False, "message": ""},
               "levels": []}  # fmt: skip
    progress(f"compression: {knee.name} knee, {knee.mesh.n_elements:,} elements; prestraining the ligaments")
    loads = [options.preload_N] + list(np.linspace(0.0, max_force_N, levels + 1)[1:])
    figures = {}
    try:
        for k, force in enumerate(loads):
            target = run.loads(axial_N=force)
            name = "prestrain" if k == 0 else f"{force:.0f} N"
            # increments of at most increment_N: a joint closing under a large jump overshoots
            steps = 4 if k == 0 else max(1, int(np.ceil((force - loads[k - 1]) / increment_N)))
            run.solve(name, target, increments=steps)
            passes = run.settle(name, target)
            level = {"axial_force_N": float(force), **level_record(run, force, 1 + passes)}
            summary["levels"].append(level)
            c = level["contact"]
            med, lat = c["tf_medial"]["force_N"], c["tf_lateral"]["force_N"]
            share = 100 * c["menisci_share"]
            if run.solver.on_iteration is not None:
                print("\r" + " " * 72 + "\r", end="")
            progress(f"  {force:7.0f} N: medial {med:7.1f} N, lateral {lat:7.1f} N, menisci {share:4.1f} %, "
                     f"Newton {level['newton_iterations']}, {level['seconds']:.1f} s")  # fmt: skip
            if any(abs(force - m) < 1e-6 for m in maps_at):
                title = f"Tibial plateau pressure, {force:.0f} N axial ({knee.name})"
                figures.update(pressure_maps(run, out / "figures", f"{force:.0f}N", title))
            summary["meta"]["wall_time_s"] = time.perf_counter() - t0
            write_json_atomic(out / "summary.json", summary)
        summary["meta"]["completed"] = True
    except ConvergenceError as exc:
        note = stability_note(summary["levels"], "axial_force_N", "N")
        summary["meta"]["message"] = f"ConvergenceError: {exc}" + (f"; {note}" if note else "")
        progress(f"  stopped: {summary['meta']['message']}")
    if not summary["levels"]:
        write_json_atomic(out / "summary.json", summary)
        return summary
    fig = out / "figures"
    title = f"Tibial plateau pressure, {summary['levels'][-1]['axial_force_N']:.0f} N axial"
    figures["pressure_map_final"] = str(plateau_pressure_map(run, fig / "plateau_pressure_final.png", title))
    title = f"Compression at full extension ({knee.name})"
    figures["curves"] = str(curves(summary["levels"], "axial_force_N", "axial force (N)", fig / "compression.png",
                                   title))  # fmt: skip
    summary["figures"] = figures
    summary["meta"]["wall_time_s"] = time.perf_counter() - t0
    write_json_atomic(out / "summary.json", summary)
    write_levels_csv(out / "levels.csv", summary["levels"], "axial_force_N")
    return summary
