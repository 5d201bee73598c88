"""``warpknee stance``: muscle forces and the knee's response at instants of stance (METHOD 7).

Each instant is solved from the reference state by the driver (``warpknee.driver``). After each
one its summary goes to ``instants/stance_PPP.json`` and its fields to ``fields/stance_PPP.vtu``,
and ``summary.json`` is rewritten, all atomically: an interrupted study keeps every finished
instant, and ``resume=True`` continues without recomputing them. While an instant runs, its
state after every muscle step is in ``instants/stance_PPP.partial.npz``: a resumed study goes
on from there (a refined-knee instant can take longer than one sitting). Tables and figures are drawn
from the summaries at the end.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import warpknee
from warpknee.driver import DriverOptions, InstantDriver, IterationRecord
from warpknee.gait.cohort import Cohort, load_cohort
from warpknee.knee import Knee
from warpknee.report.atomic import write_json_atomic
from warpknee.studies.knee_state import live_progress, verbose_progress

from .stance_report import stance_figures, stance_tables

SIX_INSTANTS = (0.0, 5.0, 25.0, 50.0, 75.0, 100.0)


def instant_file(out: Path, pct: float) -> Path:
    return out / "instants" / f"stance_{pct:05.1f}.json"


def checkpoint_file(out: Path, pct: float) -> Path:
    """Where an unfinished instant keeps its state after every muscle step (``--resume``)."""
    return out / "instants" / f"stance_{pct:05.1f}.partial.npz"


def _meta(knee: Knee, cohort: Cohort, options: DriverOptions) -> dict:
    return {"version": warpknee.__version__, "model": knee.name, "cohort": cohort.name, "mode": options.mode,
            "device": options.run.device, "elements": knee.mesh.n_elements, "nodes": knee.mesh.n_nodes,
            "body_weight_N": cohort.body_weight_N, "tolerance_Nm": options.tolerance_Nm,
            **({"dimensions": knee.changed_dimensions()} if knee.changed_dimensions() else {})}  # fmt: skip


def run_stance(knee: Knee, cohort: str | Cohort = "normal", instants=None, out: str | Path = "runs/stance",
               options: DriverOptions | None = None, resume: bool = False, progress: Callable[[str], None] = print,
               figures: bool = True, verbose: bool = False) -> dict:  # fmt: skip
    """Solve the instants (stance %) in turn; returns the summary (also in ``out/summary.json``).
    ``verbose``: a progress line for every FE solve too (its Newton iterations and seconds)."""
    out = Path(out)
    cohort = load_cohort(cohort) if not isinstance(cohort, Cohort) else cohort
    options = options or DriverOptions()
    wanted = [float(p) for p in (instants if instants is not None else SIX_INSTANTS)]
    for p in wanted:
        cohort.instant(p)  # a clear error now rather than after hours of work
    meta = _meta(knee, cohort, options)
    done: dict[float, dict] = {}
    if resume:
        for p in wanted:
            f = instant_file(out, p)
            if f.exists():
                saved = json.loads(f.read_text())
                kept = saved.get("meta", {})
                same = all(kept.get(k) == meta[k] for k in ("model", "cohort", "mode", "tolerance_Nm"))
                same = same and kept.get("dimensions", {}) == meta.get("dimensions", {})
                if same:
                    done[p] = saved["instant"]
                    progress(f"  {p:5.1f} %: kept from {f}")
    summary = {"meta": meta, "instants": []}

    def write_summary() -> None:
        summary["instants"] = [done[p] for p in wanted if p in done]
        # the instants' own times, so a resumed study counts the ones it kept too
        summary["meta"]["wall_time_s"] = sum(i["wall_time_s"] for i in summary["instants"])
        write_json_atomic(out / "summary.json", summary)

    progress(f"stance: {cohort.name} cohort, {options.mode} mode, {knee.name} knee "
             f"({knee.mesh.n_elements:,} elements), instants {', '.join(f'{p:g}' for p in wanted)} %")  # fmt: skip
    prestrained = None
    for p in wanted:
        if p in done:
            continue
        start = time.perf_counter()

        def say(h: IterationRecord, p=p, start=start) -> None:
            progress(f"  {p:5.1f} % iteration {h.iteration:2d}: largest unbalanced moment "
                     f"{h.max_unbalanced_Nm:8.3f} N m  ({time.perf_counter() - start:6.1f} s)")  # fmt: skip
            if h.note:
                progress(f"  {p:5.1f} %   {h.note}")

        driver = InstantDriver(knee, cohort, p, options)
        driver.run.notify = lambda text, p=p: progress(f"  {p:5.1f} %   {text}")
        if verbose:
            verbose_progress(driver.run, progress, f"{p:5.1f} %")
        live_progress(driver.run, progress)
        partial = checkpoint_file(out, p)
        if partial.exists():
            if resume:
                progress(f"  {p:5.1f} %: going on from {partial}")
            else:
                partial.unlink()
        # every instant starts from the same prestrained reference state: solve it once
        result = driver.solve(say, start=prestrained, checkpoint=partial)
        prestrained = prestrained or driver.prestrained
        record = result.summary()
        if driver.run.solver.last is not None:
            from warpknee.deck.run import write_fields

            prob = driver.run.layout.problem
            prob.u.assign(driver.run.solver.u)
            path = out / "fields" / f"stance_{p:05.1f}.vtu"
            path.parent.mkdir(parents=True, exist_ok=True)
            write_fields(path, driver.run.solver, prob.solid.fields(prob.u))
            record["fields"] = str(path)
        if figures and driver.run.solver.last is not None:
            from .figures import plateau_pressure_map
            from .stance_report import cartilage_strain_map

            fig = out / "figures"
            record["figures"] = {
                "plateau_pressure": str(plateau_pressure_map(driver.run, fig / f"plateau_pressure_{p:05.1f}.png",
                                                             f"Tibial plateau pressure, {p:g} % stance")),
                "cartilage_strain": str(cartilage_strain_map(driver, fig / f"cartilage_strain_{p:05.1f}.png",
                                                             f"Tibial cartilage strain, {p:g} % stance")),
            }  # fmt: skip
        write_json_atomic(instant_file(out, p), {"meta": meta, "instant": record})
        partial.unlink(missing_ok=True)
        done[p] = record
        write_summary()
        c = record["contact"]
        state = "converged" if record["converged"] else "NOT converged"
        extra = (f"medial {c['tf_medial']['force_N']:.0f} N, lateral {c['tf_lateral']['force_N']:.0f} N"
                 if c else record["message"])  # fmt: skip
        progress(f"  {p:5.1f} %: {state} in {record['iterations']} iterations, {extra}, "
                 f"{record['wall_time_s']:.0f} s")  # fmt: skip
        if not record["converged"]:
            progress(f"         {record['message']}")
    write_summary()
    summary["tables"] = stance_tables(out, summary["instants"])
    if figures:
        summary["figures"] = stance_figures(out, summary["instants"], meta)
    write_json_atomic(out / "summary.json", summary)
    return summary
