"""The load-level loop the passive studies share: solve each level from the last (through a
limit point with stiffened springs if load control fails there), settle the stabilising
springs, tighten the level to the final tolerance (releasing the springs again if that loads
them), record it, report it, draw its pressure maps and write summary.json, stopping at the
first level that does not converge. After every level the solver's state goes to a checkpoint,
``levels.partial.npz`` in the output folder, from which ``resume`` goes on (a refined-knee
study can take hours); it is removed when the sweep completes, and kept when
it stops at a level that does not converge, so that ``resume`` tries that level again.

Every converged level also keeps its state (``levels/<study>_<value>.state.npz``,
``knee.transfer``). A sweep given ``start_from``, the folder of the same study on another
mesh of the knee, starts each level from that study's state at the level instead of from its
own last level: the refined knee's prestrain along its own path took 60 to 75 Newton
iterations and 3,259 to 4,949 s, and its levels up to 1,393 s each (docs/knee.md), where a
state carried over from the simplified knee needs only the nearby equilibrium of the finer mesh.
The levels are then independent solves, each an equilibrium of the knee alone under its load;
in a knee with several equilibria under one load (past a snap through internal rotation) a
carried-over level could settle on another one than its own path reaches, which its record
(``start_from``) lets one check. With ``carry`` "first" only the first level (the
prestrain, or 0 degrees of flexion) starts from there and the others go along this mesh's own
path: on the refined compression the own path's levels cost no more than the carried-over
starts, which failed at 5 of its 8 loaded levels (docs/knee.md)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from warpknee.deck.options_table import options_as_toml_values
from warpknee.fe.newton import STEP_FAILURES
from warpknee.knee.model import Knee
from warpknee.knee.options import KneeRunOptions
from warpknee.knee.run import KneeRun
from warpknee.knee.transfer import LEVEL_MATCHING, StartState, level_state_file, write_level_state
from warpknee.report.figures import pressure_maps
from warpknee.store.atomic import sweep_temporaries, write_record_atomic
from warpknee.store.checkpoint import (
    UnreadableFileError,
    identity_differences,
    read_checkpoint,
    set_aside,
    write_checkpoint,
)
from warpknee.studies.records import level_record, stability_note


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


CHECKPOINT = "levels.partial.npz"

# which levels of a sweep given ``start_from`` start from its states: every one, or the first only
START_FROM_LEVELS: tuple[str, ...] = ("all", "first")


def knee_run_record(options: KneeRunOptions, knee: Knee) -> dict:
    """The ``knee_run``, ``dimensions`` and ``tissues`` sections of a study's configuration record."""
    record = {"knee_run": options_as_toml_values(options)}
    if knee.spec is not None:
        record["dimensions"] = options_as_toml_values(knee.spec.dimensions)
    record["tissues"] = options_as_toml_values(knee.tissues)
    return record


def knee_changes(knee: Knee) -> dict:
    """What a study's ``meta`` records of how ``knee`` differs from the built-in one: the
    dimensions (``dimensions``) and tissue properties (``tissues``) that differ, each only if any."""
    out = {}
    if knee.changed_dimensions():
        out["dimensions"] = knee.changed_dimensions()
    if knee.tissues.changed():
        out["tissues"] = knee.tissues.changed()
    return out


def elapsed_s(summary: dict, t0: float) -> float:
    """Wall time of a study (s): this run's since ``t0`` plus the earlier runs' of a
    resumed one."""
    return time.perf_counter() - t0 + summary["meta"].get("earlier_runs_s", 0.0)


def sweep(
    run: KneeRun,
    levels: list[Level],
    summary: dict,
    x_key: str,
    unit: str,
    out: Path,
    progress,
    t0: float,
    describe: Callable[[dict], str],
    maps_at: tuple[float, ...] = (),
    extra: Callable[[dict], None] | None = None,
    resume: bool = False,
    start_from: Path | None = None,
    start_from_levels: str = "all",
    other_dimensions: bool = False,
) -> dict[str, str]:
    """Solve the levels in order into ``summary["levels"]`` (``x_key``: the value's key, in
    ``unit``). ``describe`` gives the progress line of a level's record, ``extra`` adds
    study-specific fields to it. Sets ``meta.completed``, or ``meta.message`` with the trend of
    the tibia's rotational stiffness when a level fails. With ``resume``, a checkpoint of the
    same study in ``out`` is continued after its last level. ``start_from``: the folder of the
    same study on another mesh, whose level states each level starts from (all checked before
    anything is solved: a missing one or one of another study is a clear error); ``carry``:
    which levels start from there, "all" or "first" (``CARRY``); ``other_dimensions``: those
    states may be of a knee of other dimensions (kept as ``meta.start_from_other_dimensions``:
    they are starts only, each level is solved to this knee's equilibrium). Returns the pressure
    maps drawn."""
    if start_from_levels not in START_FROM_LEVELS:
        raise ValueError(f"start_from_levels {start_from_levels!r}: expected one of {', '.join(START_FROM_LEVELS)}")
    if start_from_levels != "all" and start_from is None:
        raise ValueError(
            f"start_from_levels {start_from_levels!r} says which levels start from start_from's states, "
            "and none is given"
        )
    figures: dict[str, str] = {}
    checkpoint = out / CHECKPOINT
    study = summary["meta"]["study"]
    starts: dict[float, StartState] = {}
    if start_from is not None:
        summary["meta"]["start_from"] = str(start_from)
        if start_from_levels != "all":
            summary["meta"]["start_from_levels"] = start_from_levels
        for lv in levels if start_from_levels == "all" else levels[:1]:
            path = level_state_file(start_from, study, lv.value)
            starts[lv.value] = StartState.read(
                path, summary["meta"], lv.value, "level", LEVEL_MATCHING, run.knee, other_dimensions
            )
        differ = starts[levels[0].value].dimension_differences(run.knee) if other_dimensions else ""
        if differ:
            summary["meta"]["start_from_other_dimensions"] = differ
    identity = _identity(run, levels, summary)
    # what a write killed midway left (hidden siblings of the files this study writes)
    for folder, name in ((out, "summary.json"), (out, "levels.partial.npz"), (out / "levels", "*")):
        if folder.is_dir():
            sweep_temporaries(folder, name)
    start = 0
    saved = None
    if checkpoint.exists() and resume:
        try:
            saved = read_checkpoint(checkpoint)
        except UnreadableFileError as exc:  # cut short (a full disk, a killed copy): start afresh
            progress(f"  {exc}; set aside as {set_aside(checkpoint).name}, starting afresh")
    if checkpoint.exists():
        if saved is not None:
            arrays, info = saved
            if info["identity"] != identity:
                differ = "; ".join(identity_differences(info["identity"], identity))
                raise ValueError(f"{checkpoint}: a checkpoint of another study ({differ}); remove it to start afresh")
            if info.get("options") != repr(run.options):
                summary["meta"]["resumed_with_other_options"] = True
                progress(f"  note: {checkpoint} was written with other solver options; going on with these")
            run.restore(arrays)
            run.log[:] = info["log"]
            summary["levels"][:] = info["levels"]
            figures.update(info["figures"])
            summary["meta"]["earlier_runs_s"] = info["elapsed_s"] - (time.perf_counter() - t0)
            start = len(summary["levels"])
            progress(f"  going on from {checkpoint} after {start} of {len(levels)} levels")
        else:
            checkpoint.unlink()
    try:
        for i, lv in enumerate(levels[start:], start):
            carried = None
            if lv.value in starts:
                since = starts.get(levels[i - 1].value) if i > 0 else None
                # once the meshes have parted (the level before's carried-over state failed), the
                # change from this mesh's own level before is the nearer start
                last = summary["levels"][-1] if summary["levels"] else {}
                change_first = "start_failed" in last or "start_from_change_since" in last
                solves, passes, tight, carried = _reach_from(run, starts[lv.value], lv, since, change_first)
            else:
                solves, passes, tight = run.reach_tightened(lv.name, lv.target, increments=lv.increments)
            level = {
                x_key: float(lv.value),
                **level_record(run, lv.axial_N, solves + passes, passes),
                "tightened": tight,
            }
            if carried is not None:
                level["start_from"] = str(starts[lv.value].path)
                if carried == "change":  # this mesh's level before plus the start's change since its own
                    level["start_from_change_since"] = str(since.path)
            elif lv.value in starts:  # its starts found no equilibrium nearby: solved from the level before
                level["start_failed"] = str(starts[lv.value].path)
            if extra is not None:
                extra(level)
            write_level_state(level_state_file(out, study, lv.value), run, summary["meta"], lv.value)
            summary["levels"].append(level)
            if any(abs(lv.value - m) < 1e-6 for m in maps_at):
                figures.update(pressure_maps(run, out / "figures", lv.map_tag, lv.map_title))
            summary["meta"]["wall_time_s"] = elapsed_s(summary, t0)
            write_record_atomic(out / "summary.json", summary)
            info = {
                "identity": identity,
                "options": repr(run.options),
                "levels": summary["levels"],
                "log": run.log,
                "figures": figures,
                "elapsed_s": summary["meta"]["wall_time_s"],
            }
            write_checkpoint(checkpoint, run.snapshot(), info)
            # reported once it is saved
            if run.solver.on_iteration is not None:
                print("\r" + " " * 72 + "\r", end="")
            progress(describe(level))
        summary["meta"]["completed"] = True
    except STEP_FAILURES as exc:
        note = stability_note(summary["levels"], x_key, unit)
        summary["meta"]["message"] = f"{type(exc).__name__}: {exc}" + (f"; {note}" if note else "")
        progress(f"  stopped: {summary['meta']['message']}")
        # kept, so that ``resume`` (under other solver options, say) tries the level again from
        # the last one that converged: a refined level can cost hours to reach
        if checkpoint.exists():
            progress(f"  {checkpoint} kept: --resume tries the level again from there")
        return figures
    checkpoint.unlink(missing_ok=True)
    return figures


# the ways a level of a sweep given ``start_from`` is started, tried in turn: "carried", the
# start's state carried over (``StartState.state_on``); "change", this mesh's level before plus
# the start's change since its level before (``StartState.change_on``; from the second level)
START_WAYS: tuple[str, ...] = ("carried", "change")


def _reach_from(
    run: KneeRun, start_state: StartState, lv: Level, since: StartState | None = None, change_first: bool = False
) -> tuple[int, int, bool, str | None]:
    """Solve level ``lv`` from ``start_state``'s state on ``run``'s knee, each of ``START_WAYS`` in
    turn: carried over (``StartState.state_on``), or, with ``since`` (the start's level before)
    and this mesh at its own solution of that level, that solution plus the start's change
    (``StartState.change_on``). From the start the bodies creep to this mesh's equilibrium on
    re-anchored springs (``KneeRun.traverse``), then the springs are released and the level
    tightened (``KneeRun.reach_tightened``). Where a start's first traverse pass fails, the
    state before it is put back and the next way tried; after the last, the level is solved
    along the study's own path from the level before (for the first level, the reference
    state): a carried-over state can stall at the tibia's soft rotation or invert an element
    where the meshes differ most, and the own path always remains. Returns the solves logged for the level (the
    carried-over states' entries and failed starts' included), the settle passes, whether the
    level was tightened and the way it was started (None: along the own path).
    ``change_first``: the change is tried before the carried-over state."""
    before, logged = run.snapshot(), len(run.log)
    ways = [way for way in START_WAYS if way != "change" or since is not None]
    if change_first:
        ways.sort(key=lambda way: way != "change")
    for way in ways:
        base = since if way == "change" else None
        start_state.impose_on(run, lv.target, f"{lv.name} (start state{', its change' if base else ''})", 0, since=base)
        try:
            _, passes, tight = run.reach_tightened(lv.name, lv.target, 1, traverse_first=True, give_up_first=True)
            return len(run.log) - logged - passes, passes, tight, way
        except STEP_FAILURES:
            # the failed pass is not one of the level's stabilised solves: its path was put back
            failed = run.log[-1]
            failed.pop("stabilised", None)
            failed["carried_start_failed"] = True
            failed["then"] = "the state before the start put back"
        run.restore(before)
    if ways:
        run.log[-1]["then"] = "the level solved along the study's own path from the level before"
    _, passes, tight = run.reach_tightened(lv.name, lv.target, increments=lv.increments)
    return len(run.log) - logged - passes, passes, tight, None


def _identity(run: KneeRun, levels: list[Level], summary: dict) -> dict:
    """What a study's checkpoint must match to be continued: the study, the knee (by its
    fingerprint; ``dimensions`` only records what differs from the defaults of the day) and the
    levels (solver options may differ)."""
    skip = (
        "run",  # each run (a resumed one too) has its own
        "completed",
        "message",
        "wall_time_s",
        "earlier_runs_s",
        "resumed_with_other_options",
        "dimensions",
        "configuration",
    )
    meta = {k: v for k, v in summary["meta"].items() if k not in skip}
    return {"meta": meta, "levels": [float(lv.value) for lv in levels], "dofs": int(run.solver.u.size)}


def progress_line(head: str, level: dict, detail: str) -> str:
    """A level's progress line: ``head`` (its value), the tibiofemoral forces, the study's
    ``detail``, the tibia's internal rotation, the Newton iterations (and a traverse through a
    limit point or from a carried-over state, if there was one) and the time."""
    c = level["contact"]
    n = level.get("stabilised_solves", 0)
    # a level started from another mesh's state creeps from there on the same springs
    how = "from the carried-over state" if "start_from" in level else "through a limit point"
    traverse = f" ({how}: {n} stabilised solves)" if n else ""
    if "start_failed" in level:
        traverse += " (its carried-over start found no equilibrium nearby: solved from the level before)"
    return (
        f"  {head}: medial {c['tf_medial']['force_N']:7.1f} N, lateral {c['tf_lateral']['force_N']:7.1f} N, "
        f"{detail}, tibia internal {level['tibia']['rotation_deg']['internal']:5.1f} deg, "
        f"Newton {level['newton_iterations']}{traverse}, {level['seconds']:.1f} s"
    )
