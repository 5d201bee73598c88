"""warpknee: knee biomechanics in gait with Warp finite-element kernels."""

__version__ = "0.1.0"

__all__ = ["Knee", "solve_instant", "run_study"]


def __getattr__(name: str):
    # lazy: importing warpknee stays cheap (no Warp start-up) until the knee is asked for
    if name == "Knee":
        from warpknee.knee.model import Knee

        return Knee
    if name == "solve_instant":
        from warpknee.instant.driver import solve_instant

        return solve_instant
    if name == "run_study":
        from warpknee.studies.run import run_study

        return run_study
    raise AttributeError(f"module 'warpknee' has no attribute {name!r}")
