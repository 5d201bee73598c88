"""Cohort files: one instant of stance per row (docs/cohorts.md).

A cohort file is CSV with ``# key: value`` header lines (name, origin, body_weight_N, mass_kg,
side, format) and the columns of ``COLUMNS``: angles in degrees (hip and knee Grood-Suntay JCS,
ankle dorsiflexion), external joint moments in N m (positive tending to flex, adduct, internally
rotate, dorsiflex) and the ground reaction force in body weights in the pelvis (lab) frame
(+X anterior, +Y up, +Z lateral).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict, dataclass, fields
from importlib import resources
from pathlib import Path

from warpknee.msk.skeleton import Pose

BUILTIN = ("normal", "severe-oa", "lenhart2015-overground17")


@dataclass(frozen=True)
class Instant:
    stance_pct: float
    hip_flexion_deg: float
    hip_adduction_deg: float
    hip_internal_deg: float
    knee_flexion_deg: float
    knee_adduction_deg: float
    knee_internal_deg: float
    ankle_dorsiflexion_deg: float
    hip_flexion_moment_Nm: float
    hip_adduction_moment_Nm: float
    hip_internal_moment_Nm: float
    knee_flexion_moment_Nm: float
    knee_adduction_moment_Nm: float
    knee_internal_moment_Nm: float
    ankle_dorsiflexion_moment_Nm: float
    grf_anterior_BW: float
    grf_vertical_BW: float
    grf_lateral_BW: float

    @property
    def pose(self) -> Pose:
        return Pose(
            (self.hip_flexion_deg, self.hip_adduction_deg, self.hip_internal_deg),
            (self.knee_flexion_deg, self.knee_adduction_deg, self.knee_internal_deg),
            self.ankle_dorsiflexion_deg,
        )

    @property
    def hip_moment(self) -> tuple[float, float, float]:
        return (self.hip_flexion_moment_Nm, self.hip_adduction_moment_Nm, self.hip_internal_moment_Nm)

    @property
    def knee_moment(self) -> tuple[float, float, float]:
        return (self.knee_flexion_moment_Nm, self.knee_adduction_moment_Nm, self.knee_internal_moment_Nm)

    @property
    def grf_BW(self) -> tuple[float, float, float]:
        return (self.grf_anterior_BW, self.grf_vertical_BW, self.grf_lateral_BW)


COLUMNS = tuple(f.name for f in fields(Instant))
# plausibility limits per column kind, to catch unit and sign-convention mistakes early
LIMITS = {"deg": 180.0, "Nm": 1000.0, "BW": 5.0}
# a subject's body weight (N) and mass (kg): from a small child to a heavy adult; outside,
# the value is almost surely in other units (a mass in g, a weight in kN)
SUBJECT_RANGES = {"body_weight_N": (100.0, 3000.0), "mass_kg": (10.0, 300.0)}
GRAVITY = 9.81  # m/s^2
# either limb, in the same anatomical conventions (adduction = varus, +Z lateral); a left limb is
# solved on the mirror image of the right knee (docs/cohorts.md, "Left limbs")
SIDES = ("right", "left")
WEIGHT_TOLERANCE = 0.05  # body weight against mass times g: rounding, local g, a weighed shoe


@dataclass
class Cohort:
    name: str
    origin: str
    body_weight_N: float
    mass_kg: float
    instants: dict[float, Instant]
    side: str = "right"

    def instant(self, pct: float) -> Instant:
        if pct not in self.instants:
            have = ", ".join(f"{p:g}" for p in sorted(self.instants))
            raise MissingInstantError(f"cohort {self.name} has no instant at {pct:g} % stance (has: {have})")
        return self.instants[pct]

    def to_csv(self) -> str:
        out = io.StringIO()
        for key, value in (
            ("name", self.name),
            ("origin", self.origin),
            ("format", "warpknee cohort 1"),
            ("body_weight_N", self.body_weight_N),
            ("mass_kg", self.mass_kg),
            ("side", self.side),
        ):
            out.write(f"# {key}: {value}\n")
        w = csv.writer(out, lineterminator="\n")
        w.writerow(COLUMNS)
        for pct in sorted(self.instants):
            row = asdict(self.instants[pct])
            w.writerow([repr(row[c]) for c in COLUMNS])
        return out.getvalue()

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_csv())


class MissingInstantError(KeyError):
    """An instant a cohort does not have (a KeyError, shown as its message, without quotes)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class CohortError(ValueError):
    """A bad cohort file: the message names the file, row, column and value."""


def parse_cohort(text: str, source: str) -> Cohort:
    """A cohort from its CSV text; ``source`` names it in errors."""
    meta: dict[str, str] = {}
    body: list[str] = []
    for line in text.splitlines():
        if line.startswith("#"):
            key, _, value = line[1:].partition(":")
            meta[key.strip()] = value.strip()
        elif line.strip():
            body.append(line)
    if not body:
        raise CohortError(f"{source}: no data rows")
    reader = csv.DictReader(body)
    missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise CohortError(f"{source}: missing column(s) {', '.join(missing)}")
    extra = [c for c in reader.fieldnames if c not in COLUMNS]
    if extra:
        raise CohortError(f"{source}: unknown column(s) {', '.join(extra)}")
    subject = {}
    for key, (low, high) in SUBJECT_RANGES.items():
        try:
            v = float(meta.get(key, "nan"))
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v > 0):
            raise CohortError(f"{source}: header '{key}' = {meta.get(key)!r} must be a positive number")
        if not low <= v <= high:
            raise CohortError(f"{source}: header '{key}' = {v:g} is outside {low:g}..{high:g} (check units)")
        subject[key] = v
    weight = subject["mass_kg"] * GRAVITY
    if abs(subject["body_weight_N"] - weight) > WEIGHT_TOLERANCE * weight:
        raise CohortError(
            f"{source}: header 'body_weight_N' = {subject['body_weight_N']:g} does not match 'mass_kg' = "
            f"{subject['mass_kg']:g} (their weight is {weight:.1f} N; allowed within {WEIGHT_TOLERANCE:.0%})"
        )
    if meta.get("side", "right") not in SIDES:
        raise CohortError(f"{source}: header 'side' = {meta['side']!r} must be right or left")
    instants: dict[float, Instant] = {}
    for i, row in enumerate(reader, start=1):
        if None in row or any(row[c] is None for c in COLUMNS):
            given = len(row.get(None) or []) + sum(row[c] is not None for c in reader.fieldnames)
            raise CohortError(
                f"{source}: row {i} has {given} values where the header names {len(reader.fieldnames)} columns"
            )
        values = {}
        for c in COLUMNS:
            try:
                v = float(row[c])
            except (TypeError, ValueError):
                raise CohortError(f"{source}: row {i}, column {c} = {row[c]!r} is not a number") from None
            limit = LIMITS[c.rsplit("_", 1)[-1]] if c != "stance_pct" else None
            if not math.isfinite(v) or (limit is not None and abs(v) > limit):
                raise CohortError(f"{source}: row {i}, column {c} = {v!r} is outside +-{limit} (check units)")
            values[c] = v
        pct = values["stance_pct"]
        if not 0.0 <= pct <= 100.0:
            raise CohortError(f"{source}: row {i}, column stance_pct = {pct!r} must lie in 0..100")
        if pct in instants:
            raise CohortError(f"{source}: row {i}, column stance_pct = {pct!r} appears twice")
        instants[pct] = Instant(**values)
    if not instants:
        raise CohortError(f"{source}: no data rows under the header")
    return Cohort(
        meta.get("name", Path(source).stem),
        meta.get("origin", ""),
        float(meta["body_weight_N"]),
        float(meta["mass_kg"]),
        instants,
        meta.get("side", "right"),
    )


def load_cohort(name_or_path: str | Path) -> Cohort:
    """A built-in cohort (normal, severe-oa, lenhart2015-overground17) or a cohort file."""
    if str(name_or_path) in BUILTIN:
        text = resources.files("warpknee.data").joinpath("cohorts", f"{name_or_path}.csv").read_text()
        return parse_cohort(text, f"cohort {name_or_path}")
    path = Path(name_or_path)
    if not path.exists():
        raise CohortError(f"{path}: no such cohort file (built-in cohorts: {', '.join(BUILTIN)})")
    if not path.is_file():
        raise CohortError(f"{path}: not a file (a cohort is a CSV file, docs/cohorts.md)")
    try:
        # utf-8-sig: a byte-order mark, as spreadsheets write one, is not part of the first name
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise CohortError(f"{path}: not UTF-8 text (byte {exc.start} is {exc.object[exc.start]:#04x})") from None
    except OSError as exc:
        raise CohortError(f"{path}: cannot be read ({exc.strerror})") from None
    return parse_cohort(text, str(path))
