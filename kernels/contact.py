"""Frictionless node-to-surface contact: BVH closest-point search, penalty with augmented
Lagrangian multipliers.

Each slave node finds its closest master triangle (a ``wp.Mesh``, float32, refit to the current
configuration before every search). The gap is float64: g, the signed distance of the slave
node from that triangle's plane (outward normal of the master). The normal force is
f = w max(0, lambda - eps g) (w: the pass weight of a two-pass pair), from the potential
(w / 2 eps) <lambda - eps g>^2, whose exact Hessian w eps dg dg^T - f d2g is the tangent: it is
symmetric and includes the rotation of the master face and the sliding of the projection
point, so Newton converges quadratically while the active set is fixed.
"""

import warp as wp

wp.set_module_options({"max_unroll": 1})

mat3x12 = wp.types.matrix(shape=(3, 12), dtype=wp.float64)
mat12 = wp.types.matrix(shape=(12, 12), dtype=wp.float64)
vec12 = wp.types.vector(length=12, dtype=wp.float64)


@wp.func
def _skew(a: wp.vec3d):
    z = wp.float64(0.0)
    return wp.mat33d(z, -a[2], a[1], a[2], z, -a[0], -a[1], a[0], z)


@wp.func
def _put(m: mat3x12, block: int, b: wp.mat33d):
    for i in range(3):
        for j in range(3):
            m[i, 3 * block + j] = b[i, j]
    return m


@wp.func
def plane_gap(x: wp.vec3d, p0: wp.vec3d, p1: wp.vec3d, p2: wp.vec3d):
    """Signed distance g of x from the plane of triangle p0 p1 p2 (normal (p1-p0) x (p2-p0)),
    its gradient and Hessian with respect to z = (x, p0, p1, p2).

    The potential is built on this gap, so the tangent (its Hessian) is exact and symmetric:
    it includes the rotation of the master face and the sliding of the projection point.
    """
    a = p1 - p0
    b = p2 - p0
    d = x - p0
    nu = wp.cross(a, b)
    length = wp.length(nu)
    n = nu / length
    phi = wp.dot(d, nu)
    eye = wp.identity(n=3, dtype=wp.float64)
    dd = mat3x12()
    dd = _put(dd, 0, eye)
    dd = _put(dd, 1, -eye)
    am = mat3x12()
    am = _put(am, 1, -eye)
    am = _put(am, 2, eye)
    bm = mat3x12()
    bm = _put(bm, 1, -eye)
    bm = _put(bm, 3, eye)
    dnu = mat3x12()
    dnu = _put(dnu, 1, _skew(p2 - p1))
    dnu = _put(dnu, 2, -_skew(b))
    dnu = _put(dnu, 3, _skew(a))
    dphi = wp.transpose(dd) * nu + wp.transpose(dnu) * d
    dlen = wp.transpose(dnu) * n
    grad = dphi / length - (phi / (length * length)) * dlen
    # c . d2nu = -A^T S(c) B + B^T S(c) A (nu = a x b is bilinear)
    hd = wp.transpose(bm) * _skew(d) * am - wp.transpose(am) * _skew(d) * bm
    hn = wp.transpose(bm) * _skew(nu) * am - wp.transpose(am) * _skew(nu) * bm
    d2phi = wp.transpose(dd) * dnu + wp.transpose(dnu) * dd + hd
    proj = eye - wp.outer(n, n)
    d2len = (wp.transpose(dnu) * proj * dnu + hn) / length
    l2 = length * length
    hess = d2phi / length - (wp.outer(dphi, dlen) + wp.outer(dlen, dphi)) / l2
    hess = hess - (phi / l2) * d2len + (wp.float64(2.0) * phi / (l2 * length)) * wp.outer(dlen, dlen)
    return phi / length, grad, hess


@wp.kernel(enable_backward=False)
def copy_positions(
    nodes: wp.array(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    disp: wp.array(dtype=wp.vec3d),
    out: wp.array(dtype=wp.vec3),
):
    """Current positions of the master surface's nodes for the (float32) BVH."""
    i = wp.tid()
    x = x_ref[nodes[i]] + disp[nodes[i]]
    out[i] = wp.vec3(wp.float32(x[0]), wp.float32(x[1]), wp.float32(x[2]))


@wp.func
def plane_bary(x: wp.vec3d, p0: wp.vec3d, p1: wp.vec3d, p2: wp.vec3d):
    """Barycentric weights of x projected on the plane of the triangle (may be negative)."""
    a = p1 - p0
    b = p2 - p0
    d = x - p0
    m = wp.mat22d(wp.dot(a, a), wp.dot(a, b), wp.dot(a, b), wp.dot(b, b))
    xi = wp.inverse(m) * wp.vec2d(wp.dot(a, d), wp.dot(b, d))
    return wp.vec3d(wp.float64(1.0) - xi[0] - xi[1], xi[0], xi[1])


@wp.kernel(enable_backward=False)
def node_to_surface(
    mesh: wp.uint64,
    tri: wp.array2d(dtype=wp.int32),
    master_nodes: wp.array(dtype=wp.int32),
    slaves: wp.array(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    disp: wp.array(dtype=wp.vec3d),
    penalty: wp.array(dtype=wp.float64),
    multiplier: wp.array(dtype=wp.float64),
    weight: wp.float64,
    max_distance: wp.float32,
    keep_tolerance: wp.float64,
    face: wp.array(dtype=wp.int32),
    conn: wp.array2d(dtype=wp.int32),
    fe: wp.array2d(dtype=wp.vec3d),
    ke: wp.array2d(dtype=wp.mat33d),
    gap: wp.array(dtype=wp.float64),
    force: wp.array(dtype=wp.float64),
    normal: wp.array(dtype=wp.vec3d),
):
    """Contact cell s: slave node s against its closest master triangle; cells are
    [slave node, 3 master triangle nodes], local forces (4) and tangent blocks (16)."""
    s = wp.tid()
    n_s = slaves[s]
    for a in range(4):
        conn[s, a] = n_s
        fe[s, a] = wp.vec3d()
    for ab in range(16):
        ke[s, ab] = wp.mat33d()
    gap[s] = wp.float64(1.0e30)
    force[s] = wp.float64(0.0)
    normal[s] = wp.vec3d()
    x = x_ref[n_s] + disp[n_s]
    qr = wp.mesh_query_point_no_sign(mesh, wp.vec3(wp.float32(x[0]), wp.float32(x[1]), wp.float32(x[2])), max_distance)
    if not qr.result:
        face[s] = -1
        return
    f_id = qr.face
    prev = face[s]
    if prev >= 0 and prev != f_id:
        # keep the previous face while the node still projects (nearly) inside it: deformed
        # faces meeting at an edge are not coplanar, and flipping between them stalls Newton
        h0 = master_nodes[tri[prev, 0]]
        h1 = master_nodes[tri[prev, 1]]
        h2 = master_nodes[tri[prev, 2]]
        w = plane_bary(x, x_ref[h0] + disp[h0], x_ref[h1] + disp[h1], x_ref[h2] + disp[h2])
        if wp.min(wp.min(w[0], w[1]), w[2]) >= -keep_tolerance:
            f_id = prev
    face[s] = f_id
    g0 = master_nodes[tri[f_id, 0]]
    g1 = master_nodes[tri[f_id, 1]]
    g2 = master_nodes[tri[f_id, 2]]
    p0 = x_ref[g0] + disp[g0]
    p1 = x_ref[g1] + disp[g1]
    p2 = x_ref[g2] + disp[g2]
    nrm = wp.cross(p1 - p0, p2 - p0)
    if wp.length(nrm) <= wp.float64(0.0):
        return
    g, dg, hg = plane_gap(x, p0, p1, p2)
    gap[s] = g
    normal[s] = wp.normalize(nrm)
    conn[s, 1] = g0
    conn[s, 2] = g1
    conn[s, 3] = g2
    lam = multiplier[s] - penalty[s] * g
    if lam <= wp.float64(0.0):
        return
    f = weight * lam
    force[s] = f
    for a in range(4):
        fe[s, a] = -f * wp.vec3d(dg[3 * a], dg[3 * a + 1], dg[3 * a + 2])
    k = weight * penalty[s] * wp.outer(dg, dg) - f * hg
    for a in range(4):
        for b in range(4):
            blk = wp.mat33d()
            for i in range(3):
                for j in range(3):
                    blk[i, j] = k[3 * a + i, 3 * b + j]
            ke[s, 4 * a + b] = blk
