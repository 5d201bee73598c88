"""Frictionless contact points against a master surface: BVH closest-point search, penalty with
augmented-Lagrangian multipliers.

A contact point x = sum_a N_a x_a lies on a slave face (a mortar quadrature point) or is a
slave node (N = (1, 0, 0, 0)). It finds its closest master triangle in a ``wp.Mesh`` (float32,
refit to the current configuration before every search). Each master quad is split into four
triangles about its centre c = (p0 + p1 + p2 + p3) / 4: for a flat quad this distributes a
uniform load to its nodes exactly as the bilinear quad does, where a split along one diagonal
would give its ends twice the share of the others. The gap g is float64: the signed distance of
x from the triangle's plane (outward normal of the master). The point carries a pressure
p = h(z), z = lambda - eps g, over its weight w (mm^2), from the potential (w / eps) H(z) with
H' = h. The ramp h is max(0, z) with its kink rounded over a band of width ``width`` (MPa):
h = (z + width/2)^2 / (2 width) for |z| < width/2 (``smoothed_pressure``), so the pressure and
its slope are continuous through first touch, and a point that grazes the master switches its
stiffness on gradually instead of all at once. The exact Hessian w eps h'(z) dg dg^T - w p d2g
is the tangent: symmetric, and including the rotation of the master face and the sliding of
the projection point, so Newton converges quadratically.
"""

import warp as wp

wp.set_module_options({"max_unroll": 1})

mat3x12 = wp.types.matrix(shape=(3, 12), dtype=wp.float64)
mat12 = wp.types.matrix(shape=(12, 12), dtype=wp.float64)
vec12 = wp.types.vector(length=12, dtype=wp.float64)


@wp.func
def smoothed_pressure(z: wp.float64, width: wp.float64):
    """Contact pressure h(z) (MPa) and its slope dh/dz for z = lambda - eps g (MPa): max(0, z)
    with the kink at z = 0 replaced by a parabola over |z| < width / 2 (width 0: the plain ramp).
    Above the band h = z exactly, so a patch in full contact is unchanged."""
    half = wp.float64(0.5) * width
    if z >= half:
        if z > wp.float64(0.0):
            return z, wp.float64(1.0)
        return wp.float64(0.0), wp.float64(0.0)
    if z <= -half:
        return wp.float64(0.0), wp.float64(0.0)
    s = z + half
    return s * s / (wp.float64(2.0) * width), s / width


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


@wp.func
def plane_gap_gradient(x: wp.vec3d, p0: wp.vec3d, p1: wp.vec3d, p2: wp.vec3d):
    """plane_gap's g and gradient without the Hessian (cheaper, for sums over many points)."""
    a = p1 - p0
    b = p2 - p0
    d = x - p0
    nu = wp.cross(a, b)
    length = wp.length(nu)
    n = nu / length
    phi = wp.dot(d, nu)
    grad = vec12()
    # d phi: d (x - p0) . nu + d . d nu; d nu = S(p2 - p1) dp0 - S(b) dp1 + S(a) dp2 (as in plane_gap)
    g0 = -nu + wp.transpose(_skew(p2 - p1)) * d
    g1 = -(wp.transpose(_skew(b)) * d)
    g2 = wp.transpose(_skew(a)) * d
    l0 = wp.transpose(_skew(p2 - p1)) * n
    l1 = -(wp.transpose(_skew(b)) * n)
    l2 = wp.transpose(_skew(a)) * n
    c = phi / (length * length)
    for i in range(3):
        grad[i] = nu[i] / length
        grad[3 + i] = g0[i] / length - c * l0[i]
        grad[6 + i] = g1[i] / length - c * l1[i]
        grad[9 + i] = g2[i] / length - c * l2[i]
    return phi / length, grad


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
def surface_positions(
    nodes: wp.array(dtype=wp.int32),
    local_quads: wp.array2d(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    disp: wp.array(dtype=wp.vec3d),
    out: wp.array(dtype=wp.vec3),
):
    """Current positions of a surface's nodes, then of its quads' centres, for the (float32) BVH."""
    i = wp.tid()
    n = nodes.shape[0]
    x = wp.vec3d()
    if i < n:
        x = x_ref[nodes[i]] + disp[nodes[i]]
    else:
        for a in range(4):
            node = nodes[local_quads[i - n, a]]
            x = x + wp.float64(0.25) * (x_ref[node] + disp[node])
    out[i] = wp.vec3(wp.float32(x[0]), wp.float32(x[1]), wp.float32(x[2]))


vec4d = wp.types.vector(length=4, dtype=wp.float64)


@wp.func
def centre_split_triangle(
    quads: wp.array2d(dtype=wp.int32), t: int, x_ref: wp.array(dtype=wp.vec3d), disp: wp.array(dtype=wp.vec3d)
):
    """Vertices of triangle t = 4 f + k of the centre split: quad f's nodes k, k + 1, its centre."""
    f = t // 4
    k = t % 4
    c = wp.vec3d()
    for a in range(4):
        c = c + wp.float64(0.25) * (x_ref[quads[f, a]] + disp[quads[f, a]])
    na = quads[f, k]
    nb = quads[f, (k + 1) % 4]
    return x_ref[na] + disp[na], x_ref[nb] + disp[nb], c


@wp.func
def centre_split_coefficients(a: int, nsh: vec4d, k: int):
    """How cell node a enters z = (x, pa, pb, c): slave nodes a < 4 through x with N_a, master
    quad node j = a - 4 as pa (j = k), pb (j = k + 1) and a quarter of the centre."""
    c = vec4d()
    if a < 4:
        c[0] = nsh[a]
    else:
        j = a - 4
        if j == k:
            c[1] = wp.float64(1.0)
        if j == (k + 1) % 4:
            c[2] = wp.float64(1.0)
        c[3] = wp.float64(0.25)
    return c


@wp.kernel(enable_backward=False)
def surface_points(
    mesh: wp.uint64,
    master_quads: wp.array2d(dtype=wp.int32),
    slave_quads: wp.array2d(dtype=wp.int32),
    slave_local: wp.array2d(dtype=wp.int32),
    point_face: wp.array(dtype=wp.int32),
    point_shape: wp.array(dtype=vec4d),
    point_weight: wp.array(dtype=wp.float64),
    x_ref: wp.array(dtype=wp.vec3d),
    disp: wp.array(dtype=wp.vec3d),
    multiplier: wp.array(dtype=wp.float64),
    penalty: wp.float64,
    width: wp.float64,
    weight: wp.float64,
    max_distance: wp.float32,
    keep_tolerance: wp.float64,
    face: wp.array(dtype=wp.int32),
    conn: wp.array2d(dtype=wp.int32),
    fe: wp.array2d(dtype=wp.vec3d),
    ke: wp.array2d(dtype=wp.mat33d),
    gap: wp.array(dtype=wp.float64),
    pressure: wp.array(dtype=wp.float64),
):
    """Contact cell q: point q of a slave row against its closest master triangle.

    Cells are [4 slave row nodes, 4 master quad nodes] with local forces (8) and tangent blocks
    (64). lambda(x) = sum_a N_a lambda_a interpolates the slave nodes' multipliers; ``weight``
    is the pass weight (1/2 in a two-pass pair)."""
    q = wp.tid()
    sf = point_face[q]
    nsh = point_shape[q]
    for a in range(8):
        conn[q, a] = slave_quads[sf, 0]
        fe[q, a] = wp.vec3d()
    for ab in range(64):
        ke[q, ab] = wp.mat33d()
    pressure[q] = wp.float64(0.0)
    x = wp.vec3d()
    lam = wp.float64(0.0)
    for a in range(4):
        node = slave_quads[sf, a]
        conn[q, a] = node
        x = x + nsh[a] * (x_ref[node] + disp[node])
        lam = lam + nsh[a] * multiplier[slave_local[sf, a]]
    # a point with no master triangle within reach is open by at least max_distance
    gap[q] = wp.float64(max_distance)
    qr = wp.mesh_query_point_no_sign(mesh, wp.vec3(wp.float32(x[0]), wp.float32(x[1]), wp.float32(x[2])), max_distance)
    if not qr.result:
        face[q] = -1
        return
    t = qr.face
    prev = face[q]
    if prev >= 0 and prev != t:
        # keep the previous triangle while the point still projects (nearly) inside it: deformed
        # faces meeting at an edge are not coplanar, and flipping between them stalls Newton
        h0, h1, h2 = centre_split_triangle(master_quads, prev, x_ref, disp)
        wb = plane_bary(x, h0, h1, h2)
        if wp.min(wp.min(wb[0], wb[1]), wb[2]) >= -keep_tolerance:
            t = prev
    face[q] = t
    mf = t // 4
    k = t % 4
    for j in range(4):
        conn[q, 4 + j] = master_quads[mf, j]
    pa, pb, pc = centre_split_triangle(master_quads, t, x_ref, disp)
    if wp.length(wp.cross(pb - pa, pc - pa)) <= wp.float64(0.0):
        return
    g, dg, hg = plane_gap(x, pa, pb, pc)
    gap[q] = g
    p, slope = smoothed_pressure(lam - penalty * g, width)
    if p <= wp.float64(0.0):
        return
    pressure[q] = p
    wt = weight * point_weight[q]
    kz = (wt * penalty * slope) * wp.outer(dg, dg) - (wt * p) * hg
    for a in range(8):
        ca = centre_split_coefficients(a, nsh, k)
        fa = wp.vec3d()
        for za in range(4):
            fa = fa + ca[za] * wp.vec3d(dg[3 * za], dg[3 * za + 1], dg[3 * za + 2])
        fe[q, a] = (-wt * p) * fa
        for b in range(8):
            cb = centre_split_coefficients(b, nsh, k)
            blk = wp.mat33d()
            for za in range(4):
                for zb in range(4):
                    c = ca[za] * cb[zb]
                    if c != wp.float64(0.0):
                        for i in range(3):
                            for j in range(3):
                                blk[i, j] = blk[i, j] + c * kz[3 * za + i, 3 * zb + j]
            ke[q, 8 * a + b] = blk


@wp.kernel(enable_backward=False)
def weighted_sums(
    offsets: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.int32),
    coefficients: wp.array(dtype=wp.float64),
    values: wp.array(dtype=wp.float64),
    out: wp.array(dtype=wp.float64),
):
    """out[i] = sum_k c_k values[points_k] over row i of a CSR map, in a fixed order (deterministic)."""
    i = wp.tid()
    s = wp.float64(0.0)
    for k in range(offsets[i], offsets[i + 1]):
        s = s + coefficients[k] * values[points[k]]
    out[i] = s


@wp.kernel(enable_backward=False)
def edge_hits(
    mesh: wp.uint64, tri: wp.array2d(dtype=wp.int32), pts: wp.array(dtype=wp.vec3), hits: wp.array(dtype=wp.int32)
):
    """hits[t] = 1 where an edge of triangle t crosses a triangle it does not share a vertex
    with (a self-intersecting surface)."""
    t, k = wp.tid()
    a = tri[t, k]
    b = tri[t, (k + 1) % 3]
    d = pts[b] - pts[a]
    length = wp.length(d)
    q = wp.mesh_query_ray(mesh, pts[a], d / length, length)
    if q.result and q.t > 1.0e-4 * length and q.t < (1.0 - 1.0e-4) * length:
        f = q.face
        ok = tri[f, 0] != a and tri[f, 1] != a and tri[f, 2] != a and tri[f, 0] != b and tri[f, 1] != b
        if ok and tri[f, 2] != b:
            hits[t] = 1
