"""A cohort from an OpenSim trial: inverse kinematics, inverse dynamics and ground reaction files
(docs/cohorts.md, "From OpenSim files").

Angles come from the coordinates (degrees), external moments are the negated inverse-dynamics
generalised forces (N m) of the same coordinates, and the ground reaction on the limb's foot is
rotated from the ground frame into the pelvis frame with the trial's pelvis angles and given in
body weights. Each instant of stance is interpolated linearly in time in every file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpknee.gait.cohort import COLUMNS, GRAVITY, Cohort, Instant, parse_cohort
from warpknee.gait.external_loads import read_external_loads, read_xml
from warpknee.gait.storage import Storage, read_storage
from warpknee.model.bodies import CARDAN


class TrialError(ValueError):
    """An OpenSim trial that cannot become a cohort: the message names the file and what is missing."""


# cohort angle -> coordinate names tried in order ({s}: r or l); each counts the cohort's positive
# sense positive (flexion, adduction, internal rotation, dorsiflexion), as the gait2392-family
# models (Rajagopal 2016, Lenhart 2015) define both legs
COORDINATES: dict[str, tuple[str, ...]] = {
    "hip_flexion": ("hip_flexion_{s}", "hip_flex_{s}"),
    "hip_adduction": ("hip_adduction_{s}", "hip_add_{s}"),
    "hip_internal": ("hip_rotation_{s}", "hip_rot_{s}"),
    "knee_flexion": ("knee_flex_{s}", "knee_flexion_{s}", "knee_angle_{s}"),
    "knee_adduction": ("knee_add_{s}", "knee_adduction_{s}"),
    "knee_internal": ("knee_rot_{s}", "knee_rotation_{s}"),
    "ankle_dorsiflexion": ("ankle_flex_{s}", "ankle_angle_{s}"),
}
# the pelvis's orientation in the ground frame: body-fixed rotations Z (tilt), X (list), Y
# (rotation), the Cardan sequence of warpknee.model.bodies.CARDAN
PELVIS = (("pelvis_tilt",), ("pelvis_list",), ("pelvis_rotation", "pelvis_rot"))
FOOT_BODIES = {"right": ("calcn_r", "talus_r", "toes_r"), "left": ("calcn_l", "talus_l", "toes_l")}
# a knee flexion angle below this in stance is a coordinate that counts flexion negative
# (gait2392's knee_angle_r), not a hyperextended knee
KNEE_FLEXION_FLOOR_DEG = -30.0
DEFAULT_THRESHOLD_N = 20.0


@dataclass(frozen=True)
class Coordinate:
    """A model coordinate standing for one cohort angle; sign -1 when it counts the other way."""

    name: str
    sign: float = 1.0

    @classmethod
    def parse(cls, text: str) -> Coordinate:
        text = text.strip()
        return cls(text[1:], -1.0) if text.startswith("-") else cls(text, 1.0)


def model_mass_kg(path: str | Path) -> float:
    """The sum of the bodies' masses (kg) of an OpenSim model file (``.osim``)."""
    path = Path(path)
    masses = []
    for body in read_xml(path, TrialError).iter("Body"):
        m = body.find("mass")
        if m is not None and m.text:
            try:
                masses.append(float(m.text))
            except ValueError:
                raise TrialError(
                    f"{path}: <Body name={body.get('name')!r}> has mass {m.text!r}, not a number"
                ) from None
    if not masses:
        raise TrialError(f"{path}: no <Body> with a <mass> (not an OpenSim model file)")
    return float(sum(masses))


def _find(table: Storage, candidates: tuple[str, ...], side_tag: str) -> str | None:
    for pattern in candidates:
        name = pattern.format(s=side_tag)
        if table.has(name):
            return name
    return None


def _ground_reaction_columns(grf: Storage, side: str, external_loads: str | Path | None) -> list[tuple[str, str, str]]:
    """The (x, y, z) force columns acting on the limb's foot, summed when several plates do."""
    if external_loads is not None:
        loads = read_external_loads(external_loads)
        on_foot = loads.on_bodies(FOOT_BODIES[side])
        if not on_foot:
            bodies = ", ".join(sorted({f.applied_to_body for f in loads.forces}))
            raise TrialError(
                f"{loads.source}: no ExternalForce acts on the {side} foot ({', '.join(FOOT_BODIES[side])}); "
                f"it names {bodies}"
            )
        for f in on_foot:
            if f.force_expressed_in_body != "ground":
                raise TrialError(
                    f"{loads.source}: ExternalForce {f.name!r} is expressed in {f.force_expressed_in_body!r}; "
                    "only forces expressed in ground are read"
                )
            missing = [c for c in f.force_columns() if not grf.has(c)]
            if missing:
                raise TrialError(
                    f"{grf.source}: no column(s) {', '.join(missing)} named by ExternalForce {f.name!r} "
                    f"of {loads.source}"
                )
        return [f.force_columns() for f in on_foot]
    tag = side[0]
    for pattern in ("ground_force_{s}_v", "{s}_ground_force_v", "{s}_ground_force_{s}_v"):
        prefix = pattern.format(s=tag)
        cols = tuple(f"{prefix}{axis}" for axis in "xyz")
        if all(grf.has(c) for c in cols):
            return [cols]
    raise TrialError(
        f"{grf.source}: which force columns act on the {side} foot is not evident from their names; "
        "give the trial's ExternalLoads file (--external-loads FILE.xml)"
    )


def _vertical_force(grf: Storage, columns: list[tuple[str, str, str]]) -> np.ndarray:
    return sum(grf.column(c[1]) for c in columns)


def detect_stance(
    grf: Storage, columns: list[tuple[str, str, str]], threshold_N: float = DEFAULT_THRESHOLD_N
) -> tuple[float, float]:
    """The first whole stance (s): the first and last samples of the first run of samples whose
    vertical force on the foot is at least ``threshold_N`` and that neither starts nor ends the file."""
    above = _vertical_force(grf, columns) >= threshold_N
    t = grf.time
    runs = []
    i = 0
    while i < len(above):
        if above[i]:
            j = i
            while j + 1 < len(above) and above[j + 1]:
                j += 1
            runs.append((i, j))
            i = j + 1
        else:
            i += 1
    whole = [(i, j) for i, j in runs if i > 0 and j < len(above) - 1 and j > i]
    if not whole:
        raise TrialError(
            f"{grf.source}: no whole stance: the vertical force on the foot never rises to {threshold_N:g} N "
            "and falls below it again within the file (give --stance START,END in seconds)"
        )
    i, j = whole[0]
    return float(t[i]), float(t[j])


def _stance_pcts(every: float) -> list[float]:
    if not 0.0 < every <= 100.0:
        raise TrialError(f"--every = {every:g} must lie in (0, 100] % of stance")
    n = 100.0 / every
    if abs(n - round(n)) > 1e-9:
        raise TrialError(f"--every = {every:g} does not divide 100 % of stance into whole steps")
    return [round(k * every, 9) for k in range(int(round(n)) + 1)]


def cohort_from_opensim(
    ik: str | Path,
    inverse_dynamics: str | Path,
    grf: str | Path,
    *,
    mass_kg: float,
    external_loads: str | Path | None = None,
    knee_secondary: str | Path | None = None,
    side: str = "right",
    stance: tuple[float, float] | None = None,
    every: float = 5.0,
    threshold_N: float = DEFAULT_THRESHOLD_N,
    coordinates: dict[str, str] | None = None,
    name: str | None = None,
) -> Cohort:
    """A cohort of one OpenSim trial, every ``every`` % of its stance.

    ik: coordinates (``.mot`` from inverse kinematics, or a states/values ``.sto``);
    inverse_dynamics: its generalised forces (``<coordinate>_moment`` columns, N m);
    grf: the ground reaction forces (N, ground frame); knee_secondary: a coordinates file whose
    knee adduction and internal rotation replace the IK's (e.g. COMAK's predicted values);
    coordinates: cohort angle (``knee_flexion``, ...) to coordinate name, ``-name`` when the
    coordinate counts the other way.
    """
    if side not in FOOT_BODIES:
        raise TrialError(f"side = {side!r} must be right or left")
    if not (math.isfinite(mass_kg) and mass_kg > 0):
        raise TrialError(f"mass = {mass_kg!r} kg must be a positive number")
    tag = side[0]
    kin = read_storage(ik)
    dyn = read_storage(inverse_dynamics)
    forces = read_storage(grf)
    secondary = read_storage(knee_secondary) if knee_secondary is not None else None
    unknown = sorted(set(coordinates or {}) - set(COORDINATES))
    if unknown:
        raise TrialError(f"unknown cohort angle(s) {', '.join(unknown)} (known: {', '.join(COORDINATES)})")

    chosen: dict[str, tuple[Coordinate, Storage]] = {}
    for angle, candidates in COORDINATES.items():
        table = secondary if secondary is not None and angle in ("knee_adduction", "knee_internal") else kin
        if coordinates and angle in coordinates:
            coord = Coordinate.parse(coordinates[angle])
            if not table.has(coord.name):
                raise TrialError(f"{table.source}: no coordinate {coord.name!r} (given for {angle})")
        else:
            found = _find(table, candidates, tag)
            if found is None:
                names = ", ".join(p.format(s=tag) for p in candidates)
                hint = (
                    " (a knee with flexion only has none: give a file that has it with --knee-secondary, "
                    "or name it with --coordinate)"
                    if angle in ("knee_adduction", "knee_internal")
                    else " (name it with --coordinate)"
                )
                raise TrialError(
                    f"{table.source}: no coordinate for {angle.replace('_', ' ')}: looked for {names}{hint}"
                )
            coord = Coordinate(found)
        moment = f"{coord.name}_moment"
        if not dyn.has(moment):
            raise TrialError(
                f"{dyn.source}: no generalised force {moment!r} for {angle.replace('_', ' ')}: inverse dynamics "
                "on a model without that coordinate gives none; warpknee needs all seven moments"
            )
        chosen[angle] = (coord, table)
    pelvis = []
    for candidates in PELVIS:
        found = next((c for c in candidates if kin.has(c)), None)
        if found is None:
            raise TrialError(
                f"{kin.source}: no {' or '.join(candidates)}: the pelvis's angles are needed to give the "
                "ground reaction in the pelvis frame"
            )
        pelvis.append(found)

    grf_columns = _ground_reaction_columns(forces, side, external_loads)
    if stance is None:
        t0, t1 = detect_stance(forces, grf_columns, threshold_N)
        how = f"vertical force >= {threshold_N:g} N"
    else:
        t0, t1 = (float(v) for v in stance)
        if not t1 > t0:
            raise TrialError(f"--stance {t0:g},{t1:g}: the end must come after the start")
        how = "given"
    for table in (kin, dyn, forces, *([secondary] if secondary is not None else [])):
        if t0 < table.time[0] - 1e-9 or t1 > table.time[-1] + 1e-9:
            raise TrialError(
                f"{table.source}: the stance {t0:.4f}-{t1:.4f} s does not lie within the file's "
                f"{table.time[0]:.4f}-{table.time[-1]:.4f} s"
            )
    body_weight = mass_kg * GRAVITY
    mirror = -1.0 if side == "left" else 1.0  # the left limb's lateral is the ground's -Z
    instants: dict[float, Instant] = {}
    for pct in _stance_pcts(every):
        t = t0 + (t1 - t0) * pct / 100.0
        values: dict[str, float] = {"stance_pct": pct}
        for angle, (coord, table) in chosen.items():
            a = table.at(coord.name, t)
            values[f"{angle}_deg"] = coord.sign * (a if table.in_degrees else math.degrees(a))
            values[f"{angle}_moment_Nm"] = -coord.sign * dyn.at(f"{coord.name}_moment", t)
        ang = [kin.at(c, t) for c in pelvis]
        if kin.in_degrees:
            ang = [math.radians(a) for a in ang]
        f_ground = np.array([sum(forces.at(c[k], t) for c in grf_columns) for k in range(3)])
        f_pelvis = CARDAN.rotation(ang, degrees=False).T @ f_ground / body_weight
        values["grf_anterior_BW"] = float(f_pelvis[0])
        values["grf_vertical_BW"] = float(f_pelvis[1])
        values["grf_lateral_BW"] = float(mirror * f_pelvis[2])
        instants[pct] = Instant(**{c: round(values[c], 6) for c in COLUMNS})
    flexion = min(i.knee_flexion_deg for i in instants.values())
    if flexion < KNEE_FLEXION_FLOOR_DEG:
        coord = chosen["knee_flexion"][0]
        raise TrialError(
            f"{chosen['knee_flexion'][1].source}: knee flexion reaches {flexion:.1f} deg in stance: the coordinate "
            f"{coord.name!r} seems to count flexion negative (as gait2392's knee_angle_r does); give "
            f"--coordinate knee_flexion={'' if coord.sign < 0 else '-'}{coord.name}"
        )
    files = f"IK {Path(ik).name}, ID {Path(inverse_dynamics).name}, GRF {Path(grf).name}"
    if external_loads is not None:
        files += f" with {Path(external_loads).name}"
    if knee_secondary is not None:
        files += f", knee adduction and rotation from {Path(knee_secondary).name}"
    origin = (
        f"Converted with warpknee cohort from-opensim from {files}; {side} limb, stance {t0:.4f}-{t1:.4f} s "
        f"({how}), mass {mass_kg:g} kg; moments external (negated inverse dynamics), GRF in the pelvis frame."
    )
    cohort = Cohort(name or Path(ik).stem, origin, round(body_weight, 3), mass_kg, instants, side)
    # the cohort reader's checks (ranges, units) on what was made, with its messages
    return parse_cohort(cohort.to_csv(), f"cohort from {Path(ik).name}")
