"""Follower pressure on 4-node quadrilateral faces (current configuration).

The face nodes are ordered so that x_xi x x_eta points out of the body; a positive pressure
pushes inwards: f_a = -p * integral N_a (x_xi x x_eta) dxi deta (N). The load stiffness
df_a/dx_b is returned in full; it is not symmetric on its own.
"""

import warp as wp

from .hex8 import GAUSS

wp.set_module_options({"max_unroll": 1})


@wp.func
def quad_natural(a: int):
    xs = wp.float64(2.0 * float(((a + 1) // 2) % 2) - 1.0)
    ys = wp.float64(2.0 * float(a // 2) - 1.0)
    return wp.vec2d(xs, ys)


@wp.func
def quad_shape(a: int, s: wp.vec2d):
    na = quad_natural(a)
    q = wp.float64(0.25)
    one = wp.float64(1.0)
    return q * (one + na[0] * s[0]) * (one + na[1] * s[1])


@wp.func
def quad_dshape(a: int, s: wp.vec2d):
    na = quad_natural(a)
    q = wp.float64(0.25)
    one = wp.float64(1.0)
    return wp.vec2d(q * na[0] * (one + na[1] * s[1]), q * na[1] * (one + na[0] * s[0]))


@wp.func
def skew(a: wp.vec3d):
    """Matrix S with S v = a x v."""
    z = wp.float64(0.0)
    return wp.mat33d(z, -a[2], a[1], a[2], z, -a[0], -a[1], a[0], z)


@wp.kernel(enable_backward=False)
def quad_pressure(
    faces: wp.array2d(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    disp: wp.array(dtype=wp.vec3d),
    pressure: wp.array(dtype=wp.float64),
    want_tangent: int,
    ff: wp.array2d(dtype=wp.vec3d),
    kf: wp.array2d(dtype=wp.mat33d),
    area: wp.array(dtype=wp.float64),
):
    """External force ff[f, a] (N), load stiffness kf[f, 4a + b] = dff_a/dx_b and current area."""
    f = wp.tid()
    p = pressure[f]
    for a in range(4):
        ff[f, a] = wp.vec3d()
    if want_tangent != 0:
        for ab in range(16):
            kf[f, ab] = wp.mat33d()
    ar = wp.float64(0.0)
    for q in range(4):
        s = GAUSS * quad_natural(q)
        xs = wp.vec3d()
        xe = wp.vec3d()
        for a in range(4):
            n = faces[f, a]
            x = x_ref[n] + disp[n]
            d = quad_dshape(a, s)
            xs += d[0] * x
            xe += d[1] * x
        nrm = wp.cross(xs, xe)
        ar += wp.length(nrm)
        for a in range(4):
            na = quad_shape(a, s)
            ff[f, a] = ff[f, a] - p * na * nrm
            if want_tangent != 0:
                for b in range(4):
                    db = quad_dshape(b, s)
                    kf[f, 4 * a + b] = kf[f, 4 * a + b] - p * na * (db[1] * skew(xs) - db[0] * skew(xe))
    area[f] = ar


@wp.kernel(enable_backward=False)
def load_stiffness_blocks(kf: wp.array2d(dtype=wp.mat33d), symmetric: int, out: wp.array2d(dtype=wp.mat33d)):
    """out = -df_ext/dx, or its symmetric part -(kf_ab + kf_ba^T)/2 when ``symmetric``.

    PCG needs a symmetric matrix; dropping the skew part of a follower load's stiffness costs
    quadratic convergence only where pressure loads dominate. A direct solver takes it whole.
    """
    f = wp.tid()
    for a in range(4):
        for b in range(4):
            blk = -kf[f, 4 * a + b]
            if symmetric != 0:
                blk = wp.float64(-0.5) * (kf[f, 4 * a + b] + wp.transpose(kf[f, 4 * b + a]))
            out[f, 4 * a + b] = blk
