"""``warpknee study run FILE.toml``: a study file's cases solved (``studies.cases``) and compared
(``report.comparison``): ``out/summary.json`` (the study and how each case ended),
``out/comparison.json`` and ``out/comparison.csv`` (case x instant), ``out/differences.csv`` (each
case less the case it is compared with), ``out/figures/comparison.png``
(grouped bars), ``out/figures/plateau_pressure_PPP.png``, ``tibial_strain_PPP.png`` and
``femoral_strain_PPP.png`` (the cases' maps at each instant), each case's own stance outputs
under ``out/cases/NAME``."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from warpknee.report.comparison import case_summaries, write_comparison
from warpknee.store.atomic import write_record_atomic
from warpknee.studies.cases import run_cases, study_summary
from warpknee.studies.study_file import Study, read_study


def run_study_file(
    study: str | Path | Study,
    out: str | Path | None = None,
    jobs: int = 1,
    scheduler: str | None = None,
    progress: Callable[[str], None] = print,
    figures: bool = False,
    verbose: bool = False,
) -> dict:
    """Solve every case of ``study`` (a study file, or one read) under ``out`` (default
    ``runs/study-NAME``) and compare them; returns the study's summary (also in
    ``out/summary.json``). ``jobs``: cases solved at once in worker processes; ``scheduler``:
    the address of a Dask distributed scheduler to send the cases to instead. As each case ends,
    ``summary.json`` and the comparison tables and bars are written for the cases finished so
    far (``meta.pending`` names the others), so a study stopped part-way can be read and
    redrawn; the maps are drawn at the end. A run that stops part-way keeps every finished case
    and instant: running it again goes on from there."""
    began = time.perf_counter()
    study = study if isinstance(study, Study) else read_study(study)
    out = Path(out or f"runs/study-{study.name}")
    progress(f"study {study.name}: {len(study.cases)} cases ({', '.join(c.name for c in study.cases)}) in {out}")

    def write(results: list[dict], executor: str, maps: bool) -> dict:
        summary = study_summary(study, results, executor, began, jobs=jobs, scheduler=scheduler)
        ended = {r["name"] for r in results}
        summary["meta"]["compare_to"] = study.compare_to
        summary["meta"]["pending"] = [c.name for c in study.cases if c.name not in ended]
        summary["comparison"] = write_comparison(
            out, case_summaries(out, results), study.name, study.title, study.compare_to, maps=maps
        )
        write_record_atomic(out / "summary.json", summary)
        return summary

    def case_ended(results: list[dict], executor: str) -> None:
        if len(results) < len(study.cases):
            write(results, executor, maps=False)

    results, executor = run_cases(study, out, jobs, scheduler, progress, figures, verbose, on_case=case_ended)
    return write(results, executor, maps=True)
