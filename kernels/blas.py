"""Vector kernels for the Krylov solvers (float64, deterministic reductions).

Dot products reduce in fixed-size chunks, then sum the chunk partials in one thread: the result
does not depend on thread scheduling, and on a CPU it avoids per-element atomics.
"""

import warp as wp

wp.set_module_options({"max_unroll": 1})

DOT_CHUNK = 4096


@wp.kernel(enable_backward=False)
def dot_partials(
    a: wp.array(dtype=wp.float64), b: wp.array(dtype=wp.float64), chunk: int, partial: wp.array(dtype=wp.float64)
):
    c = wp.tid()
    start = c * chunk
    stop = wp.min(start + chunk, a.shape[0])
    acc = wp.float64(0.0)
    for i in range(start, stop):
        acc += a[i] * b[i]
    partial[c] = acc


@wp.kernel(enable_backward=False)
def sum_partials(partial: wp.array(dtype=wp.float64), out: wp.array(dtype=wp.float64), slot: int):
    acc = wp.float64(0.0)
    for c in range(partial.shape[0]):
        acc += partial[c]
    out[slot] = acc


@wp.kernel(enable_backward=False)
def cg_update_xr(
    scalars: wp.array(dtype=wp.float64),
    p: wp.array(dtype=wp.float64),
    ap: wp.array(dtype=wp.float64),
    x: wp.array(dtype=wp.float64),
    r: wp.array(dtype=wp.float64),
):
    """alpha = rz / pAp (scalars[0] / scalars[1]); x += alpha p; r -= alpha Ap."""
    i = wp.tid()
    alpha = scalars[0] / scalars[1]
    x[i] = x[i] + alpha * p[i]
    r[i] = r[i] - alpha * ap[i]


@wp.kernel(enable_backward=False)
def cg_update_p(scalars: wp.array(dtype=wp.float64), z: wp.array(dtype=wp.float64), p: wp.array(dtype=wp.float64)):
    """beta = rz_new / rz_old (scalars[2] / scalars[0]); p = z + beta p."""
    i = wp.tid()
    beta = scalars[2] / scalars[0]
    p[i] = z[i] + beta * p[i]


@wp.kernel(enable_backward=False)
def axpy(alpha: wp.float64, x: wp.array(dtype=wp.float64), y: wp.array(dtype=wp.float64)):
    i = wp.tid()
    y[i] = y[i] + alpha * x[i]


@wp.kernel(enable_backward=False)
def xpby(x: wp.array(dtype=wp.float64), beta: wp.float64, y: wp.array(dtype=wp.float64)):
    """y = x + beta y."""
    i = wp.tid()
    y[i] = x[i] + beta * y[i]


@wp.kernel(enable_backward=False)
def sub(a: wp.array(dtype=wp.float64), b: wp.array(dtype=wp.float64), out: wp.array(dtype=wp.float64)):
    i = wp.tid()
    out[i] = a[i] - b[i]


@wp.kernel(enable_backward=False)
def mask_mul(v: wp.array(dtype=wp.float64), free: wp.array(dtype=wp.float64)):
    """v[i] *= free[i] (zero the constrained entries)."""
    i = wp.tid()
    v[i] = v[i] * free[i]
