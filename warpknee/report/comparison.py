"""A study's comparison: one row per case and instant, the quantities a comparison of gait
cases reports (METHOD 7): muscle groups and muscles, ligament bundles, tibiofemoral and
patellofemoral contact per compartment (covered and uncovered by the menisci, area, peak and
mean pressure), the medial / lateral ratio, the passive moments and the strain peaks per zone
(forces in N, areas in mm^2, pressures in MPa, moments in N m, strains in %); and the figure of
grouped bars, one group per instant and one bar per case, for the muscle groups, the ACL and
the patellar tendon, the tibiofemoral forces, their ratio and the plateaus' contact areas; and
each case's differences from the case it is compared with, instant by instant."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

from warpknee.msk.muscles import muscle_table

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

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


# what a difference row carries besides the differences
DIFFERENCE_KEYS = ("case", "compare_to", "stance_pct", "converged")


def comparison_differences(rows: list[dict[str, Any]], compare_to: dict[str, str]) -> list[dict[str, Any]]:
    """Each case's rows less those of the case it is compared with (``compare_to``: name ->
    name) at the same instant, column by numeric column, in the columns' units (the medial /
    lateral ratio and the menisci's share as plain differences). ``converged``: both rows
    converged; where either did not, the row is kept without differences, which would compare
    an equilibrium with a state that is none."""
    by = {(r["case"], r["stance_pct"]): r for r in rows}
    out = []
    for row in rows:
        other = by.get((compare_to.get(row["case"]), row["stance_pct"]))
        if other is None:
            continue
        both = bool(row["converged"]) and bool(other["converged"])
        diff: dict[str, Any] = {
            "case": row["case"],
            "compare_to": other["case"],
            "stance_pct": row["stance_pct"],
            "converged": both,
        }
        for key, value in row.items():
            if key in KEYS or key == "max_unbalanced_Nm" or isinstance(value, bool):
                continue
            base = other.get(key)
            numbers = isinstance(value, int | float) and isinstance(base, int | float) and not isinstance(base, bool)
            diff[key] = value - base if both and numbers else None
        out.append(diff)
    return out


def write_comparison(
    folder: str | Path,
    summaries: dict[str, dict],
    study: str,
    title: str,
    compare_to: dict[str, str],
    maps: bool = True,
) -> dict[str, str]:
    """A study's comparison of its finished cases' ``summaries`` (name -> summary.json) written
    under ``folder``: ``comparison.csv``, ``differences.csv`` and ``comparison.json`` (both
    tables), the grouped bars ``figures/comparison.png`` and, with ``maps``, the cases' maps;
    returns what was written (name -> path)."""
    from warpknee.report.case_maps import study_maps
    from warpknee.report.tables import write_csv_atomic
    from warpknee.store.atomic import write_record_atomic

    folder = Path(folder)
    rows = comparison_rows(summaries)
    columns = comparison_columns(rows)
    differences = comparison_differences(rows, compare_to)
    difference_columns = list(DIFFERENCE_KEYS) + [c for c in columns if c not in (*KEYS, "max_unbalanced_Nm")]
    written = {
        "csv": write_csv_atomic(folder / "comparison.csv", columns, [[r.get(c) for c in columns] for r in rows]),
        "differences_csv": write_csv_atomic(
            folder / "differences.csv",
            difference_columns,
            [[r.get(c) for c in difference_columns] for r in differences],
        ),
    }
    record = {
        "study": study,
        "columns": columns,
        "rows": rows,
        "compare_to": compare_to,
        "differences": {"columns": difference_columns, "rows": differences},
    }
    write_record_atomic(folder / "comparison.json", record)
    written["json"] = str(folder / "comparison.json")
    if rows:
        written["figure"] = str(comparison_bars(rows, folder / "figures" / "comparison.png", title))
        if maps:
            written["maps"] = study_maps(folder, summaries)
    return written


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


def case_folder_in(study_folder: str | Path, result: dict[str, Any]) -> Path:
    """A finished case's folder inside ``study_folder`` (``cases/NAME``), wherever the study was
    when it ran: a study copied or moved is read where it is now."""
    return Path(study_folder) / "cases" / Path(result["folder"]).name


def case_summaries(study_folder: str | Path, results: list[dict[str, Any]]) -> dict[str, dict]:
    """Each finished case's summary.json, by name, from a study's case results (the cases that
    failed have none)."""
    out = {}
    for r in results:
        if "folder" in r:
            out[r["name"]] = json.loads((case_folder_in(study_folder, r) / "summary.json").read_text())
    return out


# panel title -> (column or columns summed, unit)
PANELS: dict[str, tuple[tuple[str, ...], str]] = {
    "quadriceps": (("group quadriceps_N",), "N"),
    "lateral hamstrings": (("group lateral hamstrings_N",), "N"),
    "medial hamstrings": (("group medial hamstrings_N",), "N"),
    "gastrocnemius": (("group gastrocnemius_N",), "N"),
    "ACL": (("ligament ACL-am_N", "ligament ACL-pl_N"), "N"),
    "patellar tendon": (("ligament patellar-tendon_N",), "N"),
    "medial tibiofemoral": (("tf_medial force_N",), "N"),
    "lateral tibiofemoral": (("tf_lateral force_N",), "N"),
    "total tibiofemoral": (("tf total_N",), "N"),
    "medial / lateral": (("tf medial/lateral",), ""),
    "medial contact area": (("tf_medial area_mm2",), "mm²"),
    "lateral contact area": (("tf_lateral area_mm2",), "mm²"),
}


def _value(row: dict, columns: tuple[str, ...]) -> float:
    values = [row.get(c) for c in columns]
    return float(np.nan) if any(v is None for v in values) else float(sum(values))


def comparison_bars(rows: list[dict], path: str | Path, title: str) -> Path:
    """The comparison rows (``comparison_rows``) as grouped bars; an instant that did not
    converge is drawn hatched, and each panel's scale is that of the converged bars (a state
    out of equilibrium can hold any force: its bar is cut at the top)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cases = list(dict.fromkeys(r["case"] for r in rows))
    instants = sorted({r["stance_pct"] for r in rows})
    by = {(r["case"], r["stance_pct"]): r for r in rows}
    fig, axes = plt.subplots(3, 4, figsize=(15, 9.5), sharex=True)
    width = 0.8 / max(len(cases), 1)
    x = np.arange(len(instants))
    colours = plt.get_cmap("tab10")
    for ax, (panel, (columns, unit)) in zip(axes.ravel(), PANELS.items(), strict=True):
        settled: list[float] = []
        for k, case in enumerate(cases):
            heights = [_value(by[(case, p)], columns) if (case, p) in by else np.nan for p in instants]
            converged = [bool(by[(case, p)]["converged"]) if (case, p) in by else True for p in instants]
            settled += [h for h, ok in zip(heights, converged, strict=True) if ok and np.isfinite(h)]
            bars = ax.bar(x + (k - (len(cases) - 1) / 2) * width, heights, width, color=colours(k % 10))
            for bar, ok in zip(bars, converged, strict=True):
                if not ok:
                    bar.set_hatch("//")
                    bar.set_alpha(0.5)
        ax.set_title(panel, fontsize=10)
        ax.set_ylabel(unit)
        if settled:
            low, high = min(0.0, *settled), max(0.0, *settled)
            ax.set_ylim(low * 1.15, high * 1.15 if high > 0 else 1.0)
        if unit == "N" and ax.get_ylim()[1] < 1.0:  # an optimiser's round-off, not a force
            ax.set_ylim(top=1.0)
        ax.set_xticks(x, [f"{p:g} %" for p in instants])
        ax.grid(axis="y", lw=0.3)
    handles = [Patch(color=colours(k % 10), label=case) for k, case in enumerate(cases)]
    labels = list(cases)
    fig.legend(handles, labels, loc="upper center", ncol=min(len(cases), 6), fontsize=9, bbox_to_anchor=(0.5, 0.955))
    fig.suptitle(f"{title} (hatched: not converged)")
    fig.supxlabel("stance")
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
