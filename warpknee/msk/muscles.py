"""The muscle table and gait2392 path points shipped with warpknee (METHOD section 5)."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np

MAX_STRESS_MPA = 0.6  # PCSA = Fmax / 0.6 MPa; upper bound F <= Fp + 0.6 MPa * PCSA
BODIES = ("pelvis", "femur_r", "tibia_r", "calcn_r")  # proximal to distal


@dataclass(frozen=True)
class Muscle:
    name: str
    gait2392: str
    fmax_N: float
    pcsa_mm2: float
    group: str
    crosses: frozenset[str]


@dataclass(frozen=True)
class PathPoint:
    """A gait2392 path point (metres, unscaled, in the frame of ``body``).

    ``condition`` = (coordinate, low, high) in radians for conditional points: the knee angle
    (gait2392 sign: negative in flexion) for points of knee muscles, hip flexion for the pelvis
    points of iliacus and psoas.
    """

    body: str
    position: tuple[float, float, float]
    condition: tuple[str, float, float] | None = None

    def active(self, hip_flexion_rad: float, knee_flexion_rad: float) -> bool:
        if self.condition is None:
            return True
        coord, lo, hi = self.condition
        value = hip_flexion_rad if coord == "hip_flexion" else -knee_flexion_rad
        return lo <= value <= hi


def _rows(name: str) -> list[dict[str, str]]:
    text = resources.files("warpknee.data").joinpath(name).read_text()
    lines = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    return list(csv.DictReader(lines))


@cache
def muscle_table() -> dict[str, Muscle]:
    """The 34 muscles (33 of gait2392 plus tibialis anterior), keyed by METHOD's names."""
    out = {}
    for r in _rows("muscles.csv"):
        out[r["name"]] = Muscle(
            r["name"],
            r["gait2392"],
            float(r["fmax_N"]),
            float(r["pcsa_mm2"]),
            r["group"],
            frozenset(r["crosses"].split()),
        )
    return out


@cache
def muscle_paths() -> dict[str, tuple[PathPoint, ...]]:
    """Path points per warpknee muscle name, in path order (moving points excluded)."""
    by_g2392: dict[str, list[PathPoint]] = {}
    for r in _rows("gait2392_paths.csv"):
        cond = None
        if r["condition"]:
            lo, hi = (float(v) for v in r["condition"].split())
            coord = "hip_flexion" if r["body"] == "pelvis" else "knee_angle"
            cond = (coord, lo, hi)
        p = PathPoint(r["body"], (float(r["x_m"]), float(r["y_m"]), float(r["z_m"])), cond)
        by_g2392.setdefault(r["muscle"], []).append(p)
    return {m.name: tuple(by_g2392[m.gait2392]) for m in muscle_table().values()}


def pcsa(names: list[str]) -> np.ndarray:
    t = muscle_table()
    return np.array([t[n].pcsa_mm2 for n in names])
