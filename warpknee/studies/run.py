"""``wk.run_study(name, ...)``: the studies by name, as the command line runs them."""

from __future__ import annotations

from pathlib import Path

STUDIES = ("stance", "compression")


def run_study(name: str, model: str = "simplified", out: str | Path | None = None, **options) -> dict:
    """Run a study on the built-in knee ``model`` and return its summary.

    stance: cohort ("normal"), mode ("global"), instants (the six), device ("cpu"), resume,
    jobs (1: instants in turn; more: at once in worker processes, see ``run_stance``).
    compression: max_force_N (2000), levels (8), device ("cpu").
    """
    from warpknee.knee.model import Knee

    if name not in STUDIES:
        raise ValueError(f"unknown study {name!r}: expected one of {', '.join(STUDIES)}")
    knee = Knee.parametric(model)
    device = options.pop("device", "cpu")
    if name == "stance":
        from warpknee.instant.options import DriverOptions
        from warpknee.knee.options import KneeRunOptions
        from warpknee.studies.stance import run_stance

        mode = options.pop("mode", "global")
        opts = DriverOptions(mode=mode, run=KneeRunOptions(device=device))
        cohort = options.pop("cohort", "normal")
        return run_stance(knee, cohort, options.pop("instants", None), out or f"runs/stance-{cohort}-{mode}-{model}",
                          opts, **options)  # fmt: skip
    from warpknee.knee.options import KneeRunOptions
    from warpknee.studies.compression import run_compression

    return run_compression(knee, out or f"runs/compression-{model}", options.pop("max_force_N", 2000.0),
                           options.pop("levels", 8), KneeRunOptions(device=device), **options)  # fmt: skip
