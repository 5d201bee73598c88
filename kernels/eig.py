"""Symmetric 3x3 eigen-decomposition in float64 (cyclic Jacobi).

Jacobi rotations are used instead of a closed-form (Cardano) solution because they stay
accurate when eigenvalues coincide, which is the common case for a material point at rest.
"""

import warp as wp


@wp.func
def _jacobi_rotate(a: wp.mat33d, v: wp.mat33d, p: int, q: int):
    apq = a[p, q]
    r = wp.mat33d(
        wp.float64(1.0), wp.float64(0.0), wp.float64(0.0),
        wp.float64(0.0), wp.float64(1.0), wp.float64(0.0),
        wp.float64(0.0), wp.float64(0.0), wp.float64(1.0),
    )  # fmt: skip
    scale = wp.abs(a[p, p]) + wp.abs(a[q, q]) + wp.float64(1.0e-300)
    if wp.abs(apq) > wp.float64(1.0e-300) and wp.abs(apq) > wp.float64(1.0e-18) * scale:
        theta = (a[q, q] - a[p, p]) / (wp.float64(2.0) * apq)
        sgn = wp.float64(1.0)
        if theta < wp.float64(0.0):
            sgn = wp.float64(-1.0)
        t = sgn / (wp.abs(theta) + wp.sqrt(theta * theta + wp.float64(1.0)))
        c = wp.float64(1.0) / wp.sqrt(t * t + wp.float64(1.0))
        s = t * c
        r[p, p] = c
        r[q, q] = c
        r[p, q] = s
        r[q, p] = -s
    a2 = wp.transpose(r) * a * r
    v2 = v * r
    return a2, v2


@wp.func
def eig_sym3(m: wp.mat33d):
    """Eigenvalues (vec3d) and eigenvectors (columns of a mat33d) of a symmetric matrix."""
    a = m
    v = wp.mat33d(
        wp.float64(1.0), wp.float64(0.0), wp.float64(0.0),
        wp.float64(0.0), wp.float64(1.0), wp.float64(0.0),
        wp.float64(0.0), wp.float64(0.0), wp.float64(1.0),
    )  # fmt: skip
    for _sweep in range(6):
        a, v = _jacobi_rotate(a, v, 0, 1)
        a, v = _jacobi_rotate(a, v, 0, 2)
        a, v = _jacobi_rotate(a, v, 1, 2)
    return wp.vec3d(a[0, 0], a[1, 1], a[2, 2]), v
