"""``warpknee stance``: muscle forces and the knee's response at instants of stance (METHOD 7).

Each instant is solved from the reference state by the driver (``warpknee.instant.driver``), in turn or,
with ``jobs``, several at once in worker processes (the instants are independent). After each
one its summary goes to ``instants/stance_PPP.json`` and its fields to ``fields/stance_PPP.vtu``,
and ``summary.json`` is rewritten, all atomically: an interrupted study keeps every finished
instant, and ``resume=True`` continues without recomputing them. While an instant runs, its
state after every muscle step is in ``instants/stance_PPP.partial.npz``: a resumed study goes
on from there (a refined-knee instant can take hours). A finished instant keeps
its final state in ``instants/stance_PPP.state.npz``, from which the same instant on another mesh
of the knee can start (``start_from``). Tables and figures are drawn from the summaries at the end.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import warpknee
from warpknee.deck.options_table import options_as_toml_values
from warpknee.fe.device import init_warp
from warpknee.fe.fields import write_fields
from warpknee.fe.launch import available_cores
from warpknee.gait.cohort import Cohort, load_cohort
from warpknee.instant.driver import InstantDriver
from warpknee.instant.options import DriverOptions, free_angles, passive_angles, prestrain_options
from warpknee.instant.passive_path import checkpoint_passive_path, passive_path_prestrain
from warpknee.instant.release import ROTATION_WORDS, solve_releasing
from warpknee.instant.result import IterationRecord
from warpknee.knee.model import Knee
from warpknee.knee.transfer import StartState, state_file, write_final_state
from warpknee.report.figures import plateau_pressure_map
from warpknee.report.progress import live_progress, verbose_progress
from warpknee.report.stance import cartilage_strain_map, stance_figures, stance_tables
from warpknee.store.atomic import sweep_temporaries, write_record_atomic
from warpknee.store.checkpoint import UnreadableFileError, read_checkpoint, read_json_record, set_aside
from warpknee.store.provenance import run_stamp
from warpknee.studies.levels import knee_changes, knee_run_record

SIX_INSTANTS = (0.0, 5.0, 25.0, 50.0, 75.0, 100.0)


def instant_file(out: Path, pct: float) -> Path:
    return out / "instants" / f"stance_{pct:05.1f}.json"


def checkpoint_file(out: Path, pct: float, released: tuple[str, ...] = (), restarted: bool = False) -> Path:
    """Where an unfinished instant keeps its state after every muscle step (``--resume``);
    ``released``: the knee rotations an attempt of it has released, in turn, and
    ``restarted``: solved again from the reference state (each attempt its own file)."""
    tag = "".join(f".released-{r}" for r in released) + (".restarted" if restarted else "")
    return out / "instants" / f"stance_{pct:05.1f}{tag}.partial.npz"


def _meta(knee: Knee, cohort: Cohort, options: DriverOptions) -> dict:
    return {
        "version": warpknee.__version__,
        "run": run_stamp(),
        "model": knee.name,
        "cohort": cohort.name,
        "side": cohort.side,
        "mode": options.mode,
        "device": options.run.device,
        "elements": knee.mesh.n_elements,
        "nodes": knee.mesh.n_nodes,
        "body_weight_N": cohort.body_weight_N,
        "tolerance_Nm": options.tolerance_Nm,
        "adduction": options.adduction,
        "internal_rotation": options.internal_rotation,
        "out_of_reach": options.out_of_reach,
        "knee_fingerprint": knee.fingerprint(),
        **knee_changes(knee),
    }


def configuration_record(options: DriverOptions, knee: Knee) -> dict:
    """The configuration a stance run solves with, by section (``warpknee config show stance``)."""
    return {
        "instant": options_as_toml_values(options),
        "optimization": options_as_toml_values(options.optimization),
        **knee_run_record(options.run, knee),
    }


def run_stance(
    knee: Knee,
    cohort: str | Cohort = "normal",
    instants=None,
    out: str | Path = "runs/stance",
    options: DriverOptions | None = None,
    resume: bool = False,
    progress: Callable[[str], None] = print,
    figures: bool = True,
    verbose: bool = False,
    jobs: int | str = 1,
    start_from: str | Path | None = None,
    config_source: str | None = None,
) -> dict:
    """Solve the instants (stance %); returns the summary (also in ``out/summary.json``).
    ``verbose``: a progress line for every FE solve too (its Newton iterations and seconds).
    ``jobs``: instants solved at once, each in its own process, after one shared prestrain
    (1: in turn, in this process; ``"auto"``: ``auto_jobs``). The instants are independent: the
    results are those of the study in turn, to the solver's tolerance. The workers are spawned,
    so a script that calls this with ``jobs > 1`` must do so under ``if __name__ == "__main__":``.
    ``start_from``: the
    output folder of a stance run of the same cohort and options on another mesh of this knee
    (the simplified one, for a refined study): each instant starts from the final state that
    run kept of it (``knee.transfer``) instead of from the reference state. ``config_source``: the
    configuration file the options came from, recorded with them in ``meta.configuration``."""
    if jobs != "auto" and (not isinstance(jobs, int) or jobs < 1):
        raise ValueError(f"stance: jobs must be a whole number of at least 1 or 'auto', got {jobs!r}")
    out, began = Path(out), time.perf_counter()
    cohort = load_cohort(cohort) if not isinstance(cohort, Cohort) else cohort
    knee = knee.for_side(cohort.side)  # a left limb's cohort on the mirror-image knee
    options = options or DriverOptions()
    wanted = [float(p) for p in (instants if instants is not None else SIX_INSTANTS)]
    for p in wanted:
        cohort.instant(p)  # a clear error now rather than after hours of work
    meta = _meta(knee, cohort, options)
    meta["configuration"] = {"source": config_source, **configuration_record(options, knee)}
    if start_from is not None:
        start_from = Path(start_from)
        for p in wanted:  # every start read now: a clear error before hours of work
            StartState.read(state_file(start_from, p), meta, p, knee=knee)
        meta["start_from"] = str(start_from)
    # what a write killed midway left (this run is the folder's only writer until its workers start)
    for folder, name in ((out, "summary.json"), (out / "instants", "stance_*")):
        if folder.is_dir():
            sweep_temporaries(folder, name)
    done = kept_instants(out, wanted, meta, progress) if resume else {}
    summary = {"meta": meta, "instants": []}

    def write_summary() -> None:
        summary["instants"] = [done[p] for p in wanted if p in done]
        # the instants' own times, so a resumed study counts the ones it kept too
        summary["meta"]["wall_time_s"] = sum(i["wall_time_s"] for i in summary["instants"])
        write_record_atomic(out / "summary.json", summary)

    progress(
        f"stance: {cohort.name} cohort, {options.mode} mode, {knee.name} knee "
        f"({knee.mesh.n_elements:,} elements), instants {', '.join(f'{p:g}' for p in wanted)} %"
    )
    job = _InstantJob(knee, cohort, options, out, meta, resume, verbose, figures, start_from)

    def finished(p: float, record: dict) -> None:
        done[p] = record
        write_summary()
        c = record["contact"]
        state = "converged" if record["converged"] else "NOT converged"
        extra = (
            f"medial {c['tf_medial']['force_N']:.0f} N, lateral {c['tf_lateral']['force_N']:.0f} N"
            if c
            else record["message"]
        )
        progress(f"  {p:5.1f} %: {state} in {record['iterations']} iterations, {extra}, {record['wall_time_s']:.0f} s")
        for r in (r for r in record.get("released", []) if not r.get("restarted")):
            progress(
                f"         {ROTATION_WORDS[r['rotation']]} released: held at the cohort's {r['held_deg']:.2f} "
                f"deg, the knee took {record['knee_angles_deg'][r['rotation']]:.2f} deg"
            )
        if not record["converged"]:
            progress(f"         {record['message']}")
            if "InfeasibleDemandError: knee" in record["message"] and meta["out_of_reach"] == "stop":
                progress(
                    "         (the cohort's knee angles may lie off this knee's passive path, where the "
                    "muscles cannot balance it: see --out-of-reach release, or --adduction and "
                    "--internal-rotation passive or free, in docs/stance.md)"
                )

    todo = [p for p in wanted if p not in done]
    if jobs == "auto":
        jobs = auto_jobs(len(todo), knee.mesh.n_elements, options.run.device)
    if jobs > 1 and len(todo) > 1:
        summary["meta"]["jobs"] = min(jobs, len(todo))
        _solve_in_parallel(job, todo, jobs, progress, finished, summary["meta"])
    else:
        prestrained = passive = None
        for p in todo:
            record, state, passive_state = job.solve(p, prestrained, progress, passive)
            # every instant starts from the same prestrained reference state, and every
            # passive path from the same prestrained one of its own: solve each once
            prestrained, passive = prestrained or state, passive or passive_state
            finished(p, record)
    write_summary()
    summary["meta"]["elapsed_s"] = time.perf_counter() - began  # this run's, on the clock
    summary["tables"] = stance_tables(out, summary["instants"], meta["body_weight_N"])
    if figures:
        summary["figures"] = stance_figures(out, summary["instants"], meta)
    write_record_atomic(out / "summary.json", summary)
    return summary


def kept_instants(out: Path, wanted: list[float], meta: dict, progress: Callable[[str], None]) -> dict[float, dict]:
    """The records ``--resume`` keeps: those in ``out/instants`` of the same knee (by its
    fingerprint), cohort, mode, tolerance and angle options, and, for one that did not converge,
    the same ``out_of_reach``. A record that cannot be read (cut short by a full disk or a killed
    copy) is set aside as ``.unreadable`` and its instant solved afresh."""
    done: dict[float, dict] = {}
    for p in wanted:
        f = instant_file(out, p)
        if not f.exists():
            continue
        try:
            saved = read_json_record(f)
            converged = bool(saved["instant"]["converged"])
        except (UnreadableFileError, KeyError, TypeError) as exc:
            reason = exc if isinstance(exc, UnreadableFileError) else f"{f}: no instant record in it"
            progress(f"  {p:5.1f} %: {reason}; set aside as {set_aside(f).name}, solving it afresh")
            continue
        kept = saved.get("meta", {})
        # the same knee by its fingerprint: "dimensions" records only what differs from
        # the defaults of the version that wrote it
        same = all(kept.get(k) == meta[k] for k in ("model", "knee_fingerprint", "cohort", "mode", "tolerance_Nm"))
        same = same and all(kept.get(k, "prescribed") == meta[k] for k in ("adduction", "internal_rotation"))
        # a converged instant is the same whatever an unconverged one would have done
        reach = kept.get("out_of_reach", "stop") == meta["out_of_reach"]
        if same and (converged or reach):
            done[p] = saved["instant"]
            progress(f"  {p:5.1f} %: kept from {f}")
    return done


def readable_checkpoint(partial: Path, pct: float, progress: Callable[[str], None]) -> None:
    """Set aside (``.unreadable``) an instant's checkpoint that cannot be read, so that the
    instant starts afresh instead of failing on it; a readable one is left for the driver."""
    if not partial.exists():
        return
    try:
        read_checkpoint(partial)
    except UnreadableFileError as exc:
        progress(f"  {pct:5.1f} %: {exc}; set aside as {set_aside(partial).name}, starting afresh")


@dataclass
class _InstantJob:
    """What solving one instant of a study needs; picklable, so a worker process can do it."""

    knee: Knee
    cohort: Cohort
    options: DriverOptions
    out: Path
    meta: dict
    resume: bool
    verbose: bool
    figures: bool
    start_from: Path | None = None

    def solve(
        self, p: float, prestrained: dict | None, progress: Callable[[str], None], passive_start: dict | None = None
    ) -> tuple[dict, dict | None, dict | None]:
        """Solve the instant at ``p`` % of stance from ``prestrained`` (None: prestrain first),
        its passive path (where the options take angles from it) from ``passive_start`` (None:
        prestrain it first), write its record, fields and figures; returns the record and the
        two prestrained states."""
        out, start = self.out, time.perf_counter()

        def on_iteration(h: IterationRecord) -> None:
            progress(
                f"  {p:5.1f} % iteration {h.iteration:2d}: largest unbalanced moment "
                f"{h.max_unbalanced_Nm:8.3f} N m  ({time.perf_counter() - start:6.1f} s)"
            )
            if h.note:
                progress(f"  {p:5.1f} %   {h.note}")

        def on_run(run) -> None:
            run.progress = lambda text: progress(f"  {p:5.1f} %   {text}")
            if self.verbose:
                verbose_progress(run, progress, f"{p:5.1f} %")
            live_progress(run, progress)

        if not self.resume:
            for f in _checkpoints(out, p):
                f.unlink()
        start_state = None
        if self.start_from is not None:
            start_state = StartState.read(state_file(self.start_from, p), self.meta, p, knee=self.knee)
            progress(f"  {p:5.1f} %: starting from {start_state.path} ({start_state.model} knee)")

        def attempt(options, start_state, released, restarted):
            partial = checkpoint_file(out, p, released, restarted)
            readable_checkpoint(partial, p, progress)
            # a resumed instant keeps the passive path its checkpoint was solved on
            driver = InstantDriver(
                self.knee,
                self.cohort,
                p,
                options,
                on_run=on_run,
                passive_path=checkpoint_passive_path(partial, options),
                passive_start=None if released or restarted else passive_start,
            )
            if partial.exists():
                progress(f"  {p:5.1f} %: going on from {partial}")
            return driver, driver.solve(
                on_iteration, start=None if start_state else prestrained, checkpoint=partial, start_state=start_state
            )

        result, first, driver = solve_releasing(
            attempt, self.options, start_state, lambda line: progress(f"  {p:5.1f} %: {line}")
        )
        record = result.summary()
        if driver.run.solver.last is not None:
            # the final state, for the same instant on another mesh to start from
            released = tuple(r["rotation"] for r in record.get("released", []) if not r.get("restarted"))
            carried = start_state.released if start_state is not None else ()
            released = tuple(r for r in carried if r not in released) + released
            write_final_state(
                state_file(out, p), driver.run, record["muscles"], self.meta, p, record["converged"], released
            )

            prob = driver.run.layout.problem
            prob.u.assign(driver.run.solver.u)
            path = out / "fields" / f"stance_{p:05.1f}.vtu"
            path.parent.mkdir(parents=True, exist_ok=True)
            write_fields(path, driver.run.solver, prob.solid.fields(prob.u))
            record["fields"] = str(path)
        if self.figures and driver.run.solver.last is not None:
            fig = out / "figures"
            record["figures"] = {
                "plateau_pressure": str(
                    plateau_pressure_map(
                        driver.run, fig / f"plateau_pressure_{p:05.1f}.png", f"Tibial plateau pressure, {p:g} % stance"
                    )
                ),
                "cartilage_strain": str(
                    cartilage_strain_map(
                        driver, fig / f"cartilage_strain_{p:05.1f}.png", f"Tibial cartilage strain, {p:g} % stance"
                    )
                ),
            }
        write_record_atomic(instant_file(out, p), {"meta": self.meta, "instant": record})
        for f in _checkpoints(out, p):
            f.unlink(missing_ok=True)
        return record, first.prestrained, first.passive_prestrained


def _checkpoints(out: Path, pct: float) -> list[Path]:
    """The instant's checkpoints: its own and those of its released attempts."""
    return sorted((out / "instants").glob(f"stance_{pct:05.1f}*.partial.npz"))


# -- instants in worker processes ------------------------------------------------------------
# one process's memory: a base and a share per hexahedron (about 7 GB for the refined knee)
PROCESS_BASE_BYTES = 0.5e9
PROCESS_BYTES_PER_ELEMENT = 1.1e5


def available_memory_bytes() -> float | None:
    """MemAvailable of /proc/meminfo (bytes), None where the system does not say."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return None


def auto_jobs(n_instants: int, n_elements: int, device: str = "cpu") -> int:
    """Processes for ``jobs="auto"``: one per core this process may use, no more than the
    instants, and no more than fit in the available memory at about 0.5 GB + 0.11 MB per
    hexahedron each (the refined knee: 7.0 GB). One on a GPU: the instants would share it."""
    if not str(device).startswith("cpu"):
        return 1
    jobs = min(available_cores(), max(1, n_instants))
    memory = available_memory_bytes()
    if memory is not None:
        jobs = min(jobs, int(memory // (PROCESS_BASE_BYTES + PROCESS_BYTES_PER_ELEMENT * n_elements)))
    return max(1, jobs)


_worker_lines = None  # in a worker process: the queue its progress lines go to


def _start_worker(lines, threads: int) -> None:
    """A worker's set-up: its progress lines go to the study's process; the threaded libraries
    (MKL's PARDISO, loaded on first use) share the cores with the other workers."""
    global _worker_lines
    _worker_lines = lines
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "WARPKNEE_THREADS"):  # WARPKNEE_THREADS: fe/launch.py
        os.environ.setdefault(var, str(threads))

    init_warp()


def _worker_solve(job: _InstantJob, p: float, prestrained: dict | None, passive_start: dict | None) -> dict:
    record, _, _ = job.solve(p, prestrained, _worker_lines.put, passive_start)
    return record


def _forward(lines, progress: Callable[[str], None]) -> None:
    """Pass the workers' progress lines that have arrived on to ``progress``."""
    while True:
        try:
            progress(lines.get_nowait())
        except queue.Empty:
            return


def _solve_in_parallel(
    job: _InstantJob,
    todo: list[float],
    jobs: int,
    progress: Callable[[str], None],
    finished: Callable[[float, dict], None],
    meta: dict,
) -> None:
    """Solve the instants ``todo`` in ``jobs`` worker processes (spawned: Warp and the direct
    solvers hold state a fork would share), each from one prestrained state solved here first;
    ``finished`` gets each record as it arrives. An instant that raises does not stop the
    others: their records are kept, and the first error is raised once all have ended."""
    workers = min(jobs, len(todo))
    prestrained = passive = None
    # start-stateed instants need no shared prestrain (each starts from its own state); nor do
    # resumed ones that all have checkpoints
    if job.start_from is None and (not job.resume or not all(checkpoint_file(job.out, p).exists() for p in todo)):
        t0 = time.perf_counter()
        # the prestrain is solved at the reference pose: whatever the instants' angles
        first = InstantDriver(job.knee, job.cohort, todo[0], prestrain_options(job.options))
        if job.verbose:
            verbose_progress(first.run, progress, "shared")
        prestrained = first.prestrain_state()  # None where each instant prestrains at its own pose
        del first  # its FE problem is not needed while the workers run
        o = job.options
        if passive_angles(o):  # the passive paths' own prestrain, with their angles free
            on_run = (lambda run: verbose_progress(run, progress, "shared")) if job.verbose else None
            passive = passive_path_prestrain(job.knee, o, passive_angles(o) + free_angles(o), on_run)
        if prestrained is not None:
            meta["shared_prestrain_s"] = time.perf_counter() - t0
            progress(
                f"  prestrained once for all instants ({meta['shared_prestrain_s']:.1f} s); "
                f"{len(todo)} instants in {workers} processes"
            )
    context = multiprocessing.get_context("spawn")
    lines = context.Queue()
    threads = max(1, available_cores() // workers)
    errors: list[tuple[float, BaseException]] = []
    with ProcessPoolExecutor(workers, mp_context=context, initializer=_start_worker, initargs=(lines, threads)) as pool:
        pending = {pool.submit(_worker_solve, job, p, prestrained, passive): p for p in todo}
        while pending:
            ended, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            _forward(lines, progress)
            for future in ended:
                p = pending.pop(future)
                try:
                    finished(p, future.result())
                except Exception as exc:  # the other instants go on; this one is reported at the end
                    progress(f"  {p:5.1f} %: stopped by {type(exc).__name__}: {exc}")
                    errors.append((p, exc))
    _forward(lines, progress)
    if errors:
        p, exc = errors[0]
        hint = ""
        if isinstance(exc, BrokenProcessPool):
            hint = (
                "; a worker process ended abruptly: out of memory (fewer jobs), or a script that calls "
                "run_stance outside `if __name__ == '__main__':` (spawned workers import it again)"
            )
        failed = f"{len(errors)} of {len(todo)} instants failed; the others are kept"
        what = f"{type(exc).__name__}: {exc}"
        raise RuntimeError(f"stance: the instant at {p:g} % raised {what} ({failed}){hint}") from exc
