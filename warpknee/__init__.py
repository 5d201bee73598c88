"""warpknee: knee biomechanics in gait with Warp finite-element kernels."""

__version__ = "0.1.0"
