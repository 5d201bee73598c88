"""A study's comparison table: one row per case and instant, the quantities a comparison of
gait cases reports (METHOD 7): muscle groups and muscles, ligament bundles, tibiofemoral and
patellofemoral contact per compartment (covered and uncovered by the menisci, area, peak and
mean pressure), the medial / lateral ratio, the passive moments and the strain peaks per zone.
Forces in N, areas in mm^2, pressures in MPa, moments in N m, strains in %."""

from __future__ import annotations

from typing import Any

from warpknee.msk.muscles import muscle_table

CONTACT = ("tf_medial", "tf_lateral", "pf")
CONTACT_FIELDS = ("force_N", "covered_N", "uncovered_N", "area_mm2", "peak_MPa", "mean_MPa")
# the hamstrings split as the original study reports them
HAMSTRINGS = {"lateral hamstrings": ("BFLH", "BFSH"), "medial hamstrings": ("SM", "ST")}
KEYS = ("case", "stance_pct", "converged")


def comparison_rows(summaries: dict[str, dict]) -> list[dict[str, Any]]:
    """One flat row per case (in the given order) and instant of its summary.json; an instant
    that did not converge keeps its row with what it has (``converged`` false)."""
    table = muscle_table()
    rows = []
    for case, summary in summaries.items():
        for inst in summary["instants"]:
            row: dict[str, Any] = {"case": case, "stance_pct": inst["stance_pct"], "converged": inst["converged"]}
            row["max_unbalanced_Nm"] = inst.get("max_unbalanced_Nm")
            muscles = inst.get("muscles") or {}
            groups: dict[str, float] = {}
            for name, force in muscles.items():
                if name in table:
                    groups[table[name].group] = groups.get(table[name].group, 0.0) + float(force)
            for name, members in HAMSTRINGS.items():
                groups[name] = sum(float(muscles.get(m, 0.0)) for m in members)
            row.update({f"group {g}_N": v for g, v in sorted(groups.items())})
            row.update({f"muscle {m}_N": float(f) for m, f in muscles.items()})
            row.update({f"ligament {b}_N": float(f) for b, f in (inst.get("ligaments") or {}).items()})
            contact = inst.get("contact") or {}
            for key in CONTACT:
                for f in CONTACT_FIELDS:
                    row[f"{key} {f}"] = (contact.get(key) or {}).get(f)
            medial, lateral = row["tf_medial force_N"], row["tf_lateral force_N"]
            row["tf total_N"] = None if medial is None else medial + lateral
            row["tf medial/lateral"] = medial / lateral if medial is not None and lateral else None
            row["menisci share"] = contact.get("menisci_share")
            for axis, value in (inst.get("passive_moment_Nm") or {}).items():
                row[f"passive {axis}_Nm"] = value
            row.update(_flat("peak", inst.get("peaks") or {}))
            rows.append(row)
    return rows


def _flat(prefix: str, values: dict) -> dict[str, Any]:
    """Nested read-outs (measure -> part -> zone -> value, or fewer levels) as flat columns."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, dict):
            out.update(_flat(f"{prefix} {key}", value))
        else:
            out[f"{prefix} {key}"] = value
    return out


def comparison_columns(rows: list[dict[str, Any]]) -> list[str]:
    """Every column any row has: the keys first, then in the order they first appear."""
    columns = list(KEYS)
    for row in rows:
        columns += [k for k in row if k not in columns]
    return columns
