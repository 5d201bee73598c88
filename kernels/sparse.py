"""Deterministic assembly and sparse algebra on 3x3-block (BSR) matrices.

Assembly is a gather, not an atomic scatter: each global block sums its contributing local
blocks in a fixed order (``slot_offsets``/``slots``), so results are bitwise reproducible on
CPU and GPU alike.
"""

import warp as wp

wp.set_module_options({"max_unroll": 1})


@wp.kernel(enable_backward=False)
def gather_vectors(
    local: wp.array(dtype=wp.vec3d),
    slot_offsets: wp.array(dtype=wp.int32),
    slots: wp.array(dtype=wp.int32),
    out: wp.array(dtype=wp.vec3d),
):
    """out[n] = sum of local[slots[s]] over the element slots of node n."""
    n = wp.tid()
    acc = wp.vec3d()
    for s in range(slot_offsets[n], slot_offsets[n + 1]):
        acc += local[slots[s]]
    out[n] = acc


@wp.kernel(enable_backward=False)
def bsr_mv(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.mat33d),
    x: wp.array(dtype=wp.vec3d),
    y: wp.array(dtype=wp.vec3d),
):
    """y = A x for a square 3x3-block matrix."""
    i = wp.tid()
    acc = wp.vec3d()
    for k in range(offsets[i], offsets[i + 1]):
        acc += values[k] * x[columns[k]]
    y[i] = acc


@wp.kernel(enable_backward=False)
def bsr_apply_dirichlet(
    block_rows: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    fixed: wp.array(dtype=wp.vec3d),
    values: wp.array(dtype=wp.mat33d),
):
    """Zero the rows and columns of constrained dofs (fixed[n][c] = 1) and put 1 on the diagonal."""
    k = wp.tid()
    i = block_rows[k]
    j = columns[k]
    blk = values[k]
    fi = fixed[i]
    fj = fixed[j]
    for r in range(3):
        for c in range(3):
            if fi[r] != wp.float64(0.0) or fj[c] != wp.float64(0.0):
                blk[r, c] = wp.float64(0.0)
                if i == j and r == c:
                    blk[r, c] = wp.float64(1.0)
    values[k] = blk


@wp.kernel(enable_backward=False)
def bsr_diag_inverse(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.mat33d),
    inv: wp.array(dtype=wp.mat33d),
):
    """Inverse of each diagonal 3x3 block (the block-Jacobi preconditioner)."""
    i = wp.tid()
    d = wp.mat33d()
    for k in range(offsets[i], offsets[i + 1]):
        if columns[k] == i:
            d = values[k]
    inv[i] = wp.inverse(d)


@wp.kernel(enable_backward=False)
def block_mv(blocks: wp.array(dtype=wp.mat33d), x: wp.array(dtype=wp.vec3d), y: wp.array(dtype=wp.vec3d)):
    """y[i] = blocks[i] x[i]."""
    i = wp.tid()
    y[i] = blocks[i] * x[i]


@wp.kernel(enable_backward=False)
def dense_mv(a: wp.array2d(dtype=wp.float64), x: wp.array(dtype=wp.float64), y: wp.array(dtype=wp.float64)):
    """y = A x for a small dense matrix (the coarsest multigrid level)."""
    i = wp.tid()
    acc = wp.float64(0.0)
    for j in range(a.shape[1]):
        acc += a[i, j] * x[j]
    y[i] = acc


@wp.func
def transformed_sum(
    acc: wp.mat33d,
    first: int,
    end: int,
    local: wp.array(dtype=wp.mat33d),
    slots: wp.array(dtype=wp.int32),
    left: wp.array(dtype=wp.int32),
    right: wp.array(dtype=wp.int32),
    left_ops: wp.array(dtype=wp.mat33d),
    right_ops: wp.array(dtype=wp.mat33d),
):
    """acc plus L_c local[slot_c] R_c over the contributions c in first:end, in their order."""
    total = acc
    for c in range(first, end):
        blk = local[slots[c]]
        if left[c] >= 0:
            blk = left_ops[left[c]] * blk
        if right[c] >= 0:
            blk = blk * right_ops[right[c]]
        total += blk
    return total


@wp.kernel(enable_backward=False)
def gather_blocks_transformed(
    local: wp.array(dtype=wp.mat33d),
    slot_offsets: wp.array(dtype=wp.int32),
    slots: wp.array(dtype=wp.int32),
    left: wp.array(dtype=wp.int32),
    right: wp.array(dtype=wp.int32),
    left_ops: wp.array(dtype=wp.mat33d),
    right_ops: wp.array(dtype=wp.mat33d),
    accumulate: int,
    values: wp.array(dtype=wp.mat33d),
):
    """values[k] (+)= sum of L_c local[slot_c] R_c over the contributions c of block k.

    L_c = left_ops[left[c]] and R_c = right_ops[right[c]] where those indices are >= 0: the
    maps from a rigid body's degrees of freedom to its tied nodes (master-slave elimination).
    """
    k = wp.tid()
    acc = wp.mat33d()
    if accumulate != 0:
        acc = values[k]
    values[k] = transformed_sum(
        acc, slot_offsets[k], slot_offsets[k + 1], local, slots, left, right, left_ops, right_ops
    )


@wp.kernel(enable_backward=False)
def gather_blocks_at(
    blocks: wp.array(dtype=wp.int32),
    local: wp.array(dtype=wp.mat33d),
    slot_offsets: wp.array(dtype=wp.int32),
    slots: wp.array(dtype=wp.int32),
    left: wp.array(dtype=wp.int32),
    right: wp.array(dtype=wp.int32),
    left_ops: wp.array(dtype=wp.mat33d),
    right_ops: wp.array(dtype=wp.mat33d),
    values: wp.array(dtype=wp.mat33d),
):
    """values[blocks[i]] += sum of L_c local[slot_c] R_c over the contributions
    slot_offsets[i]:slot_offsets[i + 1]: ``gather_blocks_transformed`` adding to the listed
    blocks only (a family that touches few of the pattern's blocks). ``blocks`` holds each
    block once."""
    i = wp.tid()
    k = blocks[i]
    acc = values[k]
    values[k] = transformed_sum(
        acc, slot_offsets[i], slot_offsets[i + 1], local, slots, left, right, left_ops, right_ops
    )


@wp.kernel(enable_backward=False)
def add_blocks(index: wp.array(dtype=wp.int32), blocks: wp.array(dtype=wp.mat33d), values: wp.array(dtype=wp.mat33d)):
    """values[index[i]] += blocks[i] (a few body blocks per evaluation)."""
    i = wp.tid()
    values[index[i]] = values[index[i]] + blocks[i]


@wp.kernel(enable_backward=False)
def block_asymmetry(
    own: wp.array(dtype=wp.mat33d),
    values: wp.array(dtype=wp.mat33d),
    transpose: wp.array(dtype=wp.int32),
    out: wp.array(dtype=wp.vec2d),
):
    """out[k] = (largest entry of |own[k] - values[transpose[k]]^T|, largest |entry| of own[k]):
    block k's departure from symmetry, its mirror block being values[transpose[k]]. ``own`` is
    ``values`` itself, passed apart so that a launch over a range of blocks reads its own rows."""
    k = wp.tid()
    a = own[k]
    b = values[transpose[k]]
    d = wp.float64(0.0)
    m = wp.float64(0.0)
    for i in range(3):
        for j in range(3):
            d = wp.max(d, wp.abs(a[i, j] - b[j, i]))
            m = wp.max(m, wp.abs(a[i, j]))
    out[k] = wp.vec2d(d, m)


@wp.kernel(enable_backward=False)
def gather_scalars(src: wp.array(dtype=wp.float64), index: wp.array(dtype=wp.int64), out: wp.array(dtype=wp.float64)):
    """out[i] = src[index[i]] (a matrix's entries in another order)."""
    i = wp.tid()
    out[i] = src[index[i]]
