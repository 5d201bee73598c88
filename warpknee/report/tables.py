"""CSV tables of the knee studies, one row per load level or angle."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from warpknee.store.atomic import write_atomic


def write_levels_csv(path: str | Path, levels: list[dict], x_key: str) -> None:
    """Contact (force, covered, uncovered, area, peak, mean, centre of pressure per compartment), menisci share,
    tibial pose, the patella's angles, ligament forces and solver effort (Newton and linear iterations, solves of a
    stabilised traverse through a limit point) per row."""
    rows = []
    for lv in levels:
        row = {x_key: lv[x_key]}
        for comp in ("tf_medial", "tf_lateral", "pf"):
            for k, v in lv["contact"][comp].items():
                if k == "cop_mm":  # the centre of pressure, a point: one column an axis
                    for axis, x in zip("xyz", v or (None,) * 3, strict=True):
                        row[f"{comp}_cop_{axis}_mm"] = x
                else:
                    row[f"{comp}_{k}"] = v
        row["menisci_share"] = lv["contact"]["menisci_share"]
        for i, axis in enumerate("xyz"):
            row[f"tibia_{axis}_mm"] = lv["tibia"]["translation_mm"][i]
        for k, v in lv["tibia"]["rotation_deg"].items():
            row[f"tibia_{k}_deg"] = v
        if "patella" in lv:  # levels of a study resumed from an older checkpoint may lack it
            for k, v in lv["patella"]["rotation_deg"].items():
                row[f"patella_{k}_deg"] = v
            row["patella_trochlear_angle_deg"] = lv["patella"]["trochlear_angle_deg"]
        for k, v in lv["ligaments_N"].items():
            row[f"{k}_N"] = v
        if lv.get("rotation_stiffness"):
            row["rotation_stiffness_min_Nm_per_deg"] = lv["rotation_stiffness"]["smallest_Nm_per_deg"]
        if "flexion_moment_Nm" in lv:
            row["flexion_moment_Nm"] = lv["flexion_moment_Nm"]
        row["newton_iterations"] = lv["newton_iterations"]
        row["linear_iterations"] = lv["linear_iterations"]
        row["stabilised_solves"] = lv.get("stabilised_solves", 0)
        row["seconds"] = lv["seconds"]
        rows.append(row)
    header = list(dict.fromkeys(k for r in rows for k in r))
    write_csv_atomic(path, header, [[r.get(k, "") for k in header] for r in rows])


def write_csv_atomic(path: str | Path, header: list[str], rows: list[list]) -> str:
    """A CSV table written in one step (temporary sibling, then rename); returns its path."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    text = buf.getvalue()
    write_atomic(path, lambda tmp: Path(tmp).write_text(text))
    return str(path)
