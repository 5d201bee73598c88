"""The load-level loop the passive studies share: solve each level from the last (through a
limit point with stiffened springs if load control fails there), settle the stabilising
springs, tighten the level to the final tolerance (releasing the springs again if that loads
them), record it, report it, draw its pressure maps and write summary.json, stopping at the
first level that does not converge."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from warpknee.fe.newton import STEP_FAILURES
from warpknee.report.atomic import write_json_atomic

from .figures import pressure_maps
from .knee_state import KneeRun, level_record, stability_note


@dataclass
class Level:
    """One level of a passive study: its value on the study's axis, the load state to reach,
    how many increments to reach it in, the tag and title of its pressure maps, and the axial
    load (N) the tibia's balance is measured against."""

    value: float
    name: str
    target: object
    increments: int
    map_tag: str
    map_title: str
    axial_N: float


def sweep(run: KneeRun, levels: list[Level], summary: dict, x_key: str, unit: str, out: Path,
          progress, t0: float, describe: Callable[[dict], str], maps_at: tuple[float, ...] = (),
          extra: Callable[[dict], None] | None = None) -> dict[str, str]:  # fmt: skip
    """Solve the levels in order into ``summary["levels"]`` (``x_key``: the value's key, in
    ``unit``). ``describe`` gives the progress line of a level's record, ``extra`` adds
    study-specific fields to it. Sets ``meta.completed``, or ``meta.message`` with the trend of
    the tibia's rotational stiffness when a level fails. Returns the pressure maps drawn."""
    figures: dict[str, str] = {}
    try:
        for lv in levels:
            solves, passes, tight = run.reach_tightened(lv.name, lv.target, increments=lv.increments)
            level = {x_key: float(lv.value), **level_record(run, lv.axial_N, solves + passes, passes),
                     "tightened": tight}  # fmt: skip
            if extra is not None:
                extra(level)
            summary["levels"].append(level)
            if run.solver.on_iteration is not None:
                print("\r" + " " * 72 + "\r", end="")
            progress(describe(level))
            if any(abs(lv.value - m) < 1e-6 for m in maps_at):
                figures.update(pressure_maps(run, out / "figures", lv.map_tag, lv.map_title))
            summary["meta"]["wall_time_s"] = time.perf_counter() - t0
            write_json_atomic(out / "summary.json", summary)
        summary["meta"]["completed"] = True
    except STEP_FAILURES as exc:
        note = stability_note(summary["levels"], x_key, unit)
        summary["meta"]["message"] = f"{type(exc).__name__}: {exc}" + (f"; {note}" if note else "")
        progress(f"  stopped: {summary['meta']['message']}")
    return figures


def progress_line(head: str, level: dict, detail: str) -> str:
    """A level's progress line: ``head`` (its value), the tibiofemoral forces, the study's
    ``detail``, the tibia's internal rotation, the Newton iterations (and a traverse through a
    limit point, if there was one) and the time."""
    c = level["contact"]
    n = level.get("stabilised_solves", 0)
    traverse = f" (through a limit point: {n} stabilised solves)" if n else ""
    return (f"  {head}: medial {c['tf_medial']['force_N']:7.1f} N, lateral {c['tf_lateral']['force_N']:7.1f} N, "
            f"{detail}, tibia internal {level['tibia']['rotation_deg']['internal']:5.1f} deg, "
            f"Newton {level['newton_iterations']}{traverse}, {level['seconds']:.1f} s")  # fmt: skip
