"""Changes to a cohort's gait values at every instant: an offset added to a column (an angle in
degrees, a moment in N m, a force in body weights) or a factor on it. The adduction study of
METHOD 7 is the normal cohort with the knee's adduction angle offset by +-1.5 degrees, or its
adduction moment scaled by 0.5 and 1.5."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from warpknee.gait.cohort import COLUMNS, Cohort, CohortError

# the columns a change may act on: every gait value (the stance percentage is the instant's name)
CHANGEABLE = tuple(c for c in COLUMNS if c != "stance_pct")


@dataclass(frozen=True)
class GaitChanges:
    """``offsets``: column -> value added at every instant (the column's unit); ``scales``:
    column -> factor. A column may take both: it is scaled, then offset."""

    offsets: dict[str, float] = field(default_factory=dict)
    scales: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for kind, values in (("offsets", self.offsets), ("scales", self.scales)):
            for column, value in values.items():
                if column not in CHANGEABLE:
                    raise CohortError(
                        f"gait {kind}: {column!r} is not a gait column (the columns: {', '.join(CHANGEABLE)})"
                    )
                if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                    raise CohortError(f"gait {kind}: {column} = {value!r}: expected a finite number")

    def __bool__(self) -> bool:
        return bool(self.offsets or self.scales)

    def describe(self) -> str:
        """The changes in words: "knee_adduction_deg +1.5, knee_adduction_moment_Nm x 1.5"."""
        words = [f"{c} x {v:g}" for c, v in self.scales.items()]
        words += [f"{c} {v:+g}" for c, v in self.offsets.items()]
        return ", ".join(words)

    def to_dict(self) -> dict[str, dict[str, float]]:
        return {"offsets": dict(self.offsets), "scales": dict(self.scales)}

    def apply(self, cohort: Cohort) -> Cohort:
        """``cohort`` with the changes at every instant, named after them ("normal,
        knee_adduction_deg +1.5"), so that a run of it is not taken for the unchanged cohort's."""
        if not self:
            return cohort
        instants = {}
        for pct, instant in cohort.instants.items():
            values = {
                c: getattr(instant, c) * self.scales.get(c, 1.0) + self.offsets.get(c, 0.0)
                for c in set(self.offsets) | set(self.scales)
            }
            instants[pct] = replace(instant, **values)
        origin = f"{cohort.origin}; changed at every instant: {self.describe()}"
        return replace(cohort, name=f"{cohort.name}, {self.describe()}", origin=origin, instants=instants)
