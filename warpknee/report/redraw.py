"""``warpknee report DIR``: the tables and figures of a finished run drawn again from what it
wrote, without solving: a study of cases (its comparison, and each case's stance tables and
figures), a stance run, a compression or flexion study, a laxity study or a validation. A
study's maps are drawn from its cases' fields files; a single run's pressure maps need the
solved state and are drawn only by the run itself."""

from __future__ import annotations

import json
from pathlib import Path

from warpknee.report.comparison import case_folder_in, case_summaries, write_comparison
from warpknee.report.figures import curves, laxity_chart, validation_chart
from warpknee.report.stance import stance_figures, stance_tables
from warpknee.report.tables import write_levels_csv
from warpknee.store.checkpoint import read_json_record

# a passive study's x axis: its levels' key and label
LEVEL_AXES = {"compression": ("axial_force_N", "axial force (N)"), "flexion": ("flexion_deg", "flexion (deg)")}


def redraw(folder: str | Path) -> dict[str, str]:
    """Draw again what the run in ``folder`` drew; returns what was written (name -> path). A
    folder that holds no finished run is an error that says what was looked for."""
    folder = Path(folder)
    if (folder / "validation.json").is_file():
        record = read_json_record(folder / "validation.json")
        title = f"Validation ({record['meta']['model']} knee)"
        return {"validation": str(validation_chart(record["criteria"], folder / "figures" / "validation.png", title))}
    path = folder / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"{folder}: no summary.json or validation.json: not the output folder of a finished "
            "warpknee stance, study or validate run"
        )
    summary = read_json_record(path)
    meta = summary.get("meta", {})
    if "cases" in summary:
        return _study_of_cases(folder, summary)
    if "instants" in summary:
        if not summary["instants"]:
            return {}
        written = stance_tables(folder, summary["instants"], meta["body_weight_N"])
        written.update(stance_figures(folder, summary["instants"], meta))
        return written
    study = meta.get("study")
    if study in LEVEL_AXES and summary.get("levels"):
        key, label = LEVEL_AXES[study]
        title = f"{'Compression at full extension' if study == 'compression' else 'Passive flexion'} ({meta['model']})"
        write_levels_csv(folder / "levels.csv", summary["levels"], key)
        figure = curves(summary["levels"], key, label, folder / "figures" / f"{study}.png", title)
        return {"levels": str(folder / "levels.csv"), "curves": str(figure)}
    if study == "laxity" and summary.get("angles"):
        title = f"Laxity ({meta['model']} knee)"
        return {"laxity": str(laxity_chart(summary, folder / "figures" / "laxity.png", title))}
    raise ValueError(f"{path}: a run warpknee report does not know (meta.study {study!r}) or one with nothing finished")


def _study_of_cases(folder: Path, summary: dict) -> dict[str, str]:
    written: dict[str, str] = {}
    summaries = case_summaries(folder, summary["cases"])
    for case in summary["cases"]:
        if "folder" in case:
            for name, p in redraw(case_folder_in(folder, case)).items():
                written[f"{case['name']}: {name}"] = p
    meta = summary["meta"]
    comparison = write_comparison(
        folder, summaries, meta["study"], meta.get("title", ""), meta.get("compare_to", _first_case(summary))
    )
    maps = comparison.pop("maps", {})
    written.update({f"comparison_{name}": path for name, path in comparison.items()})
    written.update(maps)
    return written


def _first_case(summary: dict) -> dict[str, str]:
    """A study summary written before the study recorded its comparisons: every case compared
    with the first, the study file's default."""
    names = [c["name"] for c in summary["cases"]]
    return {n: names[0] for n in names[1:]}


def describe(written: dict[str, str]) -> str:
    """What ``redraw`` wrote, a line each."""
    return "\n".join(f"  {name}: {path}" for name, path in written.items()) or "  nothing to draw"


def as_json(written: dict[str, str]) -> str:
    return json.dumps(written, indent=2)
