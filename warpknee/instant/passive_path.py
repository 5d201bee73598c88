"""The knee's own passive path: the adduction and internal rotation it takes at an instant's
flexion under the prestrain, preload and quadriceps tone alone (METHOD section 6)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from warpknee.instant.options import COMPONENTS, INSTANT_ANGLE_FIELDS, DriverOptions
from warpknee.knee.model import Knee
from warpknee.knee.run import KneeRun
from warpknee.store.checkpoint import read_checkpoint


def passive_path_deg(
    knee: Knee,
    instant,
    options: DriverOptions,
    free: tuple[str, ...] = ("adduction",),
    on_run: Callable[[KneeRun], None] | None = None,
    start: dict | None = None,
) -> tuple[dict[str, float], int, dict]:
    """The knee's own angles (deg) named in ``free`` ("adduction", "internal") at ``instant``'s
    flexion and its other angle, the Newton iterations it took and the path's prestrained
    state: those rotations and the tibia's translations free, the joint loaded only by the
    ligament prestrain, the axial preload and the quadriceps tone (the passive flexion study's
    loads), the stabilising springs released. The prestrain is solved with the held angles at
    zero, so its state is the same for every instant of a knee, its run options and ``free``:
    ``start`` adopts one solved before instead (on the refined knee it takes 11 minutes)."""
    o = options
    held = {0: instant.knee_flexion_deg}  # JCS column (COMPONENTS): angle (deg)
    for name, field_name in INSTANT_ANGLE_FIELDS.items():
        if name not in free:
            held[COMPONENTS.index(name)] = getattr(instant, field_name)
    run = _prestrained_path(knee, o, free, on_run, start)
    prestrained = run.snapshot()
    target = run.loads(axial_N=o.run.preload_N)
    r = run.layout.rotation_node("tibia")
    for i, deg in held.items():
        target.displacement[r, i] = math.radians(deg)
    largest = max(abs(d) for d in held.values())
    run.reach_released("passive path: rotate", target, increments=max(1, math.ceil(largest / o.rotation_step_deg)))
    newton = sum(e.get("newton_iterations", 0) for e in run.log)
    return {n: float(np.degrees(run.solver.u[r, COMPONENTS.index(n)])) for n in free}, newton, prestrained


def passive_path_prestrain(
    knee: Knee, options: DriverOptions, free: tuple[str, ...], on_run: Callable[[KneeRun], None] | None = None
) -> dict:
    """The passive path's prestrained state (``passive_path_deg``'s third result) solved alone,
    for a study's instants to start their paths from: the same for all of them."""
    return _prestrained_path(knee, options, free, on_run).snapshot()


def _prestrained_path(
    knee: Knee,
    options: DriverOptions,
    free: tuple[str, ...],
    on_run: Callable[[KneeRun], None] | None = None,
    start: dict | None = None,
) -> KneeRun:
    """The passive path's FE knee (flexion held, and the angles not in ``free``), prestrained
    with its held angles at zero under the preload and quadriceps tone, or put in ``start`` (a
    ``KneeRun.snapshot``: with its stabilising springs' anchors, so that the rotation that
    follows starts as it does in place)."""
    bad = set(free) - set(INSTANT_ANGLE_FIELDS)
    if bad or not free:
        raise ValueError(f"driver: the passive path frees adduction and/or internal rotation, got {free!r}")
    held = (0, *(COMPONENTS.index(name) for name in INSTANT_ANGLE_FIELDS if name not in free))
    run = KneeRun.start(knee, options.run, held_rotations=tuple(sorted(held)))
    if on_run is not None:
        on_run(run)
    if start is not None:
        run.restore(start)
        run.log.append({"step": "passive path: prestrain", "reused": True, "newton_iterations": 0, "seconds": 0.0})
    else:
        run.reach_released("passive path: prestrain", run.loads(axial_N=options.run.preload_N), increments=4)
    return run


def checkpoint_passive_path(path, options: DriverOptions) -> dict | None:
    """The passive path an instant's checkpoint at ``path`` was solved on (``InstantDriver``'s
    ``passive_path``), or None where there is no checkpoint, it has none, or it took other
    angles from the knee than ``options`` do (resuming it then fails on its identity)."""

    if path is None or not Path(path).exists():
        return None
    _, info = read_checkpoint(path)
    identity = info.get("identity", {})
    if (identity.get("adduction"), identity.get("internal_rotation")) != (options.adduction, options.internal_rotation):
        return None
    return info.get("passive_path") or None
