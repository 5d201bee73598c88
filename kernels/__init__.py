"""Warp kernels and ``@wp.func`` building blocks of warpknee (installed as ``warpknee.kernels``).

Kernels know arrays, not knees: they gather element data, compute local tensors and scatter
them. Everything is float64. Model logic (which material, which boundary) stays in
``warpknee``.
"""
