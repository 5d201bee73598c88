"""warpknee: knee biomechanics in gait with Warp finite-element kernels."""

__version__ = "0.1.0"

__all__ = ["Knee"]


def __getattr__(name: str):
    # lazy: importing warpknee stays cheap (no Warp start-up) until the knee is asked for
    if name == "Knee":
        from .knee import Knee

        return Knee
    raise AttributeError(f"module 'warpknee' has no attribute {name!r}")
