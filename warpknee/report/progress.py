"""Progress lines of a knee solve: live Newton iterations, each FE solve and each increment."""

from __future__ import annotations

import sys

from warpknee.knee.run import KneeRun


def live_progress(run: KneeRun, progress) -> None:
    """On a terminal, one rewritten line per Newton iteration: load factor, iteration, residual."""
    if progress is print and sys.stdout.isatty():

        def live(t: float, it: int, r: float, _lin: int) -> None:
            print(f"\r    increment at {t:5.3f}: Newton {it:3d}, relative residual {r:.1e}   ", end="", flush=True)

        run.solver.on_iteration = live


def solve_line(entry: dict, lead: str = "") -> str:
    """One FE solve as a progress line, from its log entry: its Newton iterations (or why it
    failed) and seconds; ``lead`` says where it belongs (an instant's percentage)."""
    how = f"failed ({entry['failed']})" if "failed" in entry else f"Newton {entry.get('newton_iterations', 0)}"
    return f"  {lead}     solve {entry['step']}: {how}, {entry['seconds']:.1f} s"


def verbose_progress(run: KneeRun, progress, lead: str = "") -> None:
    """A progress line for every FE solve of ``run`` (``solve_line``): for long runs, the
    refined knee's, where a level or an instant takes many minutes. A step ramped over several
    increments also gets a line for each increment before its last, and any step a line for
    each increment that failed and was cut back (``increment_line``): a refined level's load
    control can spend 40 minutes in one solve."""
    run.on_solve = lambda entry: progress(solve_line(entry, lead))

    def increment(name: str, t: float, iterations: int, seconds: float, failure: str | None) -> None:
        if failure is not None or t < 1.0 - 1e-12:
            progress(increment_line(name, t, iterations, seconds, failure, lead))

    run.solver.on_increment = increment


def increment_line(
    name: str, t: float, iterations: int, seconds: float, failure: str | None = None, lead: str = ""
) -> str:
    """One increment of a step as a progress line: its load factor, its Newton iterations and
    seconds, and why it failed if it did."""
    how = f"failed after {iterations} Newton iterations ({failure})" if failure else f"Newton {iterations}"
    return f"  {lead}       increment of {name} at load factor {t:.4f}: {how}, {seconds:.1f} s"
