"""Block-sparse kernels specialised per block shape (multigrid levels: 3x3, 3x6, 6x6, ...).

Kernels are built by factories and cached per shape, following Warp's own practice of one
kernel per type; ``module="unique"`` gives each specialisation its own compiled module.
"""

from functools import cache

import warp as wp


@cache
def block_types(rows: int, cols: int):
    """(matrix, row vector, column vector) float64 types for a rows x cols block."""
    return (
        wp.types.matrix(shape=(rows, cols), dtype=wp.float64),
        wp.types.vector(length=rows, dtype=wp.float64),
        wp.types.vector(length=cols, dtype=wp.float64),
    )


@cache
def bsr_mv_kernel(rows: int, cols: int):
    """y = A x for a BSR matrix of rows x cols blocks."""
    mat_t, vr_t, vc_t = block_types(rows, cols)

    @wp.kernel(enable_backward=False, module="unique")
    def bsr_mv_blocks(
        offsets: wp.array(dtype=wp.int32),
        columns: wp.array(dtype=wp.int32),
        values: wp.array(dtype=mat_t),
        x: wp.array(dtype=vc_t),
        y: wp.array(dtype=vr_t),
    ):
        i = wp.tid()
        acc = vr_t()
        for k in range(offsets[i], offsets[i + 1]):
            acc += values[k] * x[columns[k]]
        y[i] = acc

    return bsr_mv_blocks


@cache
def block_jacobi_sweep_kernel(size: int):
    """x_new = x + omega D^-1 (b - A x) with D the diagonal blocks (inverses given)."""
    mat_t, v_t, _ = block_types(size, size)

    @wp.kernel(enable_backward=False, module="unique")
    def block_jacobi_sweep(
        offsets: wp.array(dtype=wp.int32),
        columns: wp.array(dtype=wp.int32),
        values: wp.array(dtype=mat_t),
        dinv: wp.array(dtype=mat_t),
        omega: wp.float64,
        b: wp.array(dtype=v_t),
        x: wp.array(dtype=v_t),
        x_new: wp.array(dtype=v_t),
    ):
        i = wp.tid()
        acc = v_t()
        for k in range(offsets[i], offsets[i + 1]):
            acc += values[k] * x[columns[k]]
        x_new[i] = x[i] + omega * (dinv[i] * (b[i] - acc))

    return block_jacobi_sweep
