"""A study's cases run: each an ordinary stance run in its own folder (``out/cases/NAME``), in
turn, over local worker processes (``jobs``) or as tasks of a Dask distributed cluster
(``scheduler``). A case is resumable like any stance run; its folder keeps the case's identity
(``case.json``), so that a finished case is never solved again and a folder is never taken over by
a case of other settings. Cases that start from another case's solution (``start_from``) run in a
later round than it."""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from warpknee.store.atomic import write_record_atomic
from warpknee.store.checkpoint import read_json_record
from warpknee.studies.study_file import Case, Study

CASE_FILE = "case.json"
EXECUTORS = ("in turn", "processes", "dask")


class CaseMismatchError(ValueError):
    """A case folder that holds a case solved with other settings."""


def case_folder(out: Path, case: Case) -> Path:
    return Path(out) / "cases" / case.folder_name


def claim_folder(case: Case, out: Path) -> Path:
    """The case's folder, with its identity written there (``case.json``); a folder holding
    another case, or this case under other settings, is refused with what differs."""
    folder = case_folder(out, case)
    path = folder / CASE_FILE
    identity = case.identity()
    if path.exists():
        kept = read_json_record(path)
        if kept.get("identity") != identity:
            differ = _differences(kept.get("identity", {}), identity)
            raise CaseMismatchError(
                f"{folder}: holds case {kept.get('name')!r} solved with other settings ({differ}); "
                "give the study another --out, or remove the folder to solve the case afresh"
            )
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    write_record_atomic(path, {"name": case.name, "identity": identity, "case": case.to_dict()})
    return folder


def _differences(kept: dict, now: dict, prefix: str = "") -> str:
    """The keys (dotted) whose values differ between two identities, "KEY THEIRS (here MINE)"."""
    out = []
    for key in sorted(set(kept) | set(now)):
        a, b = kept.get(key), now.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            inner = _differences(a, b, f"{prefix}{key}.")
            if inner:
                out.append(inner)
        elif a != b:
            out.append(f"{prefix}{key} {a!r} (here {b!r})")
    return ", ".join(out)


def run_case(
    data: dict[str, Any], out: str, start_folder: str | None = None, figures: bool = False, verbose: bool = False
) -> dict[str, Any]:
    """Solve one case (``Case.to_dict``'s ``data``) in its folder under ``out``, going on from
    whatever it holds: a module-level function, so that a worker process or a Dask worker can
    run it. ``start_folder``: the folder of the case it starts from. Returns the case's result
    (``case_result``); an error is returned in it, not raised, so the other cases go on."""
    from warpknee.fe.device import init_warp
    from warpknee.gait.cohort import load_cohort
    from warpknee.knee.model import Knee
    from warpknee.studies.stance import run_stance

    case = Case.from_dict(data)
    began = time.perf_counter()
    try:
        folder = claim_folder(case, Path(out))
        init_warp()
        config = case.configuration
        knee = Knee.parametric(case.model, config["dimensions"], config["tissues"])
        cohort = case.gait.apply(load_cohort(case.cohort))

        def progress(line: str) -> None:
            print(f"[{case.name}] {line}", flush=True)

        run_stance(
            knee,
            cohort,
            list(case.instants),
            folder,
            config.driver_options(),
            resume=True,
            progress=progress,
            figures=figures,
            verbose=verbose,
            start_from=start_folder,
        )
    except Exception as exc:  # noqa: BLE001 - a case's failure is its result; the others go on
        return {"name": case.name, "error": f"{type(exc).__name__}: {exc}", "seconds": time.perf_counter() - began}
    return {**case_result(case, folder), "seconds": time.perf_counter() - began}


def case_result(case: Case, folder: Path) -> dict[str, Any]:
    """A finished case as the study's summary lists it: its folder and which instants converged."""
    summary = read_json_record(folder / "summary.json")
    return {
        "name": case.name,
        "folder": str(folder),
        "instants": [i["stance_pct"] for i in summary["instants"]],
        "converged": [i["stance_pct"] for i in summary["instants"] if i["converged"]],
        "wall_time_s": summary["meta"].get("wall_time_s"),
    }


def run_cases(
    study: Study,
    out: Path,
    jobs: int = 1,
    scheduler: str | None = None,
    progress: Callable[[str], None] = print,
    figures: bool = False,
    verbose: bool = False,
    on_case: Callable[[list[dict[str, Any]], str], None] | None = None,
) -> tuple[list[dict[str, Any]], str]:
    """Solve the study's cases under ``out``, round by round (``Study.waves``): in this process
    (``jobs`` 1), over ``jobs`` worker processes, or as tasks of the Dask cluster whose scheduler
    is at ``scheduler`` (an address, "tcp://host:8786"). Every case's folder is claimed first, so
    a mismatch stops the study before anything is solved. ``on_case(results, executor)``, if
    given, is called as each case ends with the results so far, in the file's order. Returns
    each case's result in the file's order, and the executor used."""
    out = Path(out)
    for case in study.cases:
        claim_folder(case, out)
    executor = "dask" if scheduler else "processes" if jobs > 1 and len(study.cases) > 1 else "in turn"
    results: dict[str, dict[str, Any]] = {}
    client = _dask_client(scheduler) if scheduler else None
    try:
        for wave in study.waves():
            tasks = [
                (
                    case.to_dict(),
                    str(out),
                    None if case.start_from is None else str(case_folder(out, study.case(case.start_from))),
                    figures,
                    verbose,
                )
                for case in wave
            ]
            for result in _run_wave(tasks, executor, jobs, client):
                results[result["name"]] = result
                progress(_result_line(result))
                if on_case is not None:
                    on_case([results[c.name] for c in study.cases if c.name in results], executor)
    finally:
        if client is not None:
            client.close()
    return [results[c.name] for c in study.cases], executor


def _run_wave(tasks: list[tuple], executor: str, jobs: int, client) -> Iterator[dict[str, Any]]:
    """The wave's case results, each as its case ends."""
    if executor == "dask":
        futures = client.map(run_case, *zip(*tasks, strict=True), pure=False)
        from distributed import as_completed as dask_completed

        for f in dask_completed(futures):
            yield f.result()
    elif executor == "processes" and len(tasks) > 1:
        # spawned, not forked: Warp and the linear solvers' threads do not survive a fork
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=context) as pool:
            futures = [pool.submit(run_case, *task) for task in tasks]
            for f in as_completed(futures):
                yield f.result()
    else:
        for task in tasks:
            yield run_case(*task)


def _dask_client(scheduler: str):
    try:
        from distributed import Client
    except ImportError:
        raise RuntimeError(
            f"--scheduler {scheduler}: Dask's distributed scheduler is not installed (pip install 'warpknee[cluster]')"
        ) from None
    return Client(scheduler)


def _result_line(result: dict[str, Any]) -> str:
    if "error" in result:
        return f"case {result['name']}: failed: {result['error']}"
    n, ok = len(result["instants"]), len(result["converged"])
    return f"case {result['name']}: {ok} of {n} instants converged, {result['seconds']:.0f} s ({result['folder']})"


def study_summary(study: Study, results: list[dict[str, Any]], executor: str, began: float, **meta: Any) -> dict:
    """The study's summary.json: what ran, where and how each case ended."""
    import warpknee
    from warpknee.store.provenance import run_stamp

    return {
        "meta": {
            "version": warpknee.__version__,
            "run": run_stamp(),
            "study": study.name,
            "title": study.title,
            "file": study.file,
            "executor": executor,
            **meta,
            "elapsed_s": time.perf_counter() - began,
        },
        "cases": results,
    }
