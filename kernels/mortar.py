"""Segment-to-segment (mortar) contact integration.

Both surfaces are split into four triangles per quad about the quad's centre (as the BVH is).
A segment is one slave triangle s and one master triangle t whose projections along s's normal
overlap: the master triangle is clipped against s in s's plane (Sutherland-Hodgman), the
overlap polygon is fanned into triangles, and each carries a three-point rule (exact for the
products of linear functions that the mortar integrals hold). Each point x on s carries the
pressure p = h(lambda(x) - eps g) (contact.smoothed_pressure: max(0, .) with its kink rounded
over a band of ``width`` MPa), g the signed distance of x from t's plane and lambda
interpolated from the slave nodes' multipliers; its potential (w / eps) H(lambda - eps g),
H' = h, has the exact Hessian (contact.plane_gap) with the point held at its place on s. Weights are
in reference area (mm^2): nominal pressure, the same measure as the nodes' tributary areas.

A segment's cell is [slave quad's 4 nodes, master quad's 4 nodes]: forces (8), blocks (64).
"""

import warp as wp

from .contact import centre_split_coefficients, centre_split_triangle, plane_gap, plane_gap_gradient, smoothed_pressure

wp.set_module_options({"max_unroll": 1})

vec8d = wp.types.vector(length=8, dtype=wp.float64)


@wp.func
def _clip(px: vec8d, py: vec8d, n: int, ax: wp.float64, ay: wp.float64, bx: wp.float64, by: wp.float64):
    """Clip polygon (px, py, n vertices) to the left half-plane of the directed edge a -> b."""
    qx = vec8d()
    qy = vec8d()
    m = int(0)
    ex = bx - ax
    ey = by - ay
    for i in range(n):
        j = (i + n - 1) % n
        di = ex * (py[i] - ay) - ey * (px[i] - ax)
        dj = ex * (py[j] - ay) - ey * (px[j] - ax)
        if (di >= wp.float64(0.0)) != (dj >= wp.float64(0.0)):
            s = dj / (dj - di)
            if m < 8:
                qx[m] = px[j] + s * (px[i] - px[j])
                qy[m] = py[j] + s * (py[i] - py[j])
                m += 1
        if di >= wp.float64(0.0) and m < 8:
            qx[m] = px[i]
            qy[m] = py[i]
            m += 1
    return qx, qy, m


@wp.func
def _frame(a: wp.vec3d, b: wp.vec3d, c: wp.vec3d):
    """Orthonormal in-plane axes of triangle a b c (e1 along a -> b) and its unit normal."""
    e1 = wp.normalize(b - a)
    nrm = wp.normalize(wp.cross(b - a, c - a))
    return e1, wp.cross(nrm, e1), nrm


@wp.func
def _project_on(a: wp.vec3d, e1: wp.vec3d, e2: wp.vec3d, pa: wp.vec3d, pb: wp.vec3d, pc: wp.vec3d):
    """Triangle (pa, pb, pc) in the 2D frame (origin a, axes e1, e2): its vertices (px, py)."""
    px = vec8d()
    py = vec8d()
    px[0] = wp.dot(pa - a, e1)
    py[0] = wp.dot(pa - a, e2)
    px[1] = wp.dot(pb - a, e1)
    py[1] = wp.dot(pb - a, e2)
    px[2] = wp.dot(pc - a, e1)
    py[2] = wp.dot(pc - a, e2)
    return px, py


@wp.func
def _projected(a: wp.vec3d, b: wp.vec3d, c: wp.vec3d, pa: wp.vec3d, pb: wp.vec3d, pc: wp.vec3d):
    """Master triangle (pa, pb, pc) projected on slave triangle (a, b, c)'s plane, in the
    slave's 2D frame (origin a, b at (bx, 0), c at (cx, cy) with cy > 0)."""
    e1, e2, nrm = _frame(a, b, c)
    px, py = _project_on(a, e1, e2, pa, pb, pc)
    bx = wp.dot(b - a, e1)
    cx = wp.dot(c - a, e1)
    cy = wp.dot(c - a, e2)
    return px, py, bx, cx, cy


@wp.func
def _boxes_apart(px: vec8d, py: vec8d, bx: wp.float64, cx: wp.float64, cy: wp.float64):
    """Whether the projected master triangle's bounding box misses the slave triangle's: then
    their overlap is empty and the clipping can be skipped (most candidates of a search)."""
    z = wp.float64(0.0)
    lo_x = wp.min(wp.min(px[0], px[1]), px[2])
    hi_x = wp.max(wp.max(px[0], px[1]), px[2])
    lo_y = wp.min(wp.min(py[0], py[1]), py[2])
    hi_y = wp.max(wp.max(py[0], py[1]), py[2])
    return hi_x < wp.min(z, cx) or lo_x > wp.max(bx, cx) or hi_y < z or lo_y > cy


@wp.func
def _clipped(px: vec8d, py: vec8d, bx: wp.float64, cx: wp.float64, cy: wp.float64):
    """The projected master triangle clipped to the slave triangle: (px, py, n)."""
    z = wp.float64(0.0)
    px, py, n = _clip(px, py, 3, z, z, bx, z)
    px, py, n = _clip(px, py, n, bx, z, cx, cy)
    px, py, n = _clip(px, py, n, cx, cy, z, z)
    return px, py, n


@wp.func
def _overlap(a: wp.vec3d, b: wp.vec3d, c: wp.vec3d, pa: wp.vec3d, pb: wp.vec3d, pc: wp.vec3d):
    """Master triangle (pa, pb, pc) projected on slave triangle (a, b, c)'s plane, clipped to it:
    polygon in the slave's 2D frame (origin a)."""
    px, py, bx, cx, cy = _projected(a, b, c, pa, pb, pc)
    px, py, n = _clipped(px, py, bx, cx, cy)
    return px, py, n, bx, cx, cy


@wp.func
def _polygon_area(px: vec8d, py: vec8d, n: int):
    s = wp.float64(0.0)
    for i in range(n):
        j = (i + 1) % n
        s += px[i] * py[j] - px[j] * py[i]
    return wp.abs(wp.float64(0.5) * s)


@wp.func
def _centre(quads: wp.array2d(dtype=wp.int32), f: int, x: wp.array(dtype=wp.vec3d)):
    c = wp.vec3d()
    for a in range(4):
        c = c + wp.float64(0.25) * x[quads[f, a]]
    return c


@wp.func
def _facing(a: wp.vec3d, b: wp.vec3d, c: wp.vec3d, pa: wp.vec3d, pb: wp.vec3d, pc: wp.vec3d, min_cos: wp.float64):
    """Whether the two triangles face each other (outward normals within acos(min_cos) of opposite)."""
    ns = wp.normalize(wp.cross(b - a, c - a))
    nm = wp.normalize(wp.cross(pb - pa, pc - pa))
    return wp.dot(ns, nm) <= -min_cos


@wp.kernel(enable_backward=False)
def count_segments(
    mesh: wp.uint64,
    master_quads: wp.array2d(dtype=wp.int32),
    slave_quads: wp.array2d(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    disp: wp.array(dtype=wp.vec3d),
    reach: wp.float32,
    min_cos: wp.float64,
    min_area: wp.float64,
    offsets: wp.array(dtype=wp.int32),
    limit: wp.array(dtype=wp.int32),
    segments: wp.array2d(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
):
    """Slave triangle s = 4 f + k: count the master triangles within ``reach`` (mm) that face it
    and overlap it by more than min_area (relative), and list the first limit[s] of them from
    segments[offsets[s]]."""
    s = wp.tid()
    a, b, c = centre_split_triangle(slave_quads, s, x_ref, disp)
    lo = wp.min(wp.min(a, b), c)
    hi = wp.max(wp.max(a, b), c)
    r = wp.float64(reach)
    lo = lo - wp.vec3d(r, r, r)
    hi = hi + wp.vec3d(r, r, r)
    q = wp.mesh_query_aabb(
        mesh,
        wp.vec3(wp.float32(lo[0]), wp.float32(lo[1]), wp.float32(lo[2])),
        wp.vec3(wp.float32(hi[0]), wp.float32(hi[1]), wp.float32(hi[2])),
    )
    # the slave triangle's frame once; per candidate the cheap rejections first (projected
    # bounding boxes apart, then not facing), the clipping only for the few that remain (most
    # of a padded box's candidates miss the triangle: this halved the search's time)
    e1, e2, ns = _frame(a, b, c)
    bx = wp.dot(b - a, e1)
    cx = wp.dot(c - a, e1)
    cy = wp.dot(c - a, e2)
    t = int(0)
    n_found = int(0)
    while wp.mesh_query_aabb_next(q, t):
        pa, pb, pc = centre_split_triangle(master_quads, t, x_ref, disp)
        px, py = _project_on(a, e1, e2, pa, pb, pc)
        if _boxes_apart(px, py, bx, cx, cy):
            continue
        nm = wp.normalize(wp.cross(pb - pa, pc - pa))
        if wp.dot(ns, nm) > -min_cos:
            continue
        px, py, n = _clipped(px, py, bx, cx, cy)
        if n >= 3:
            if _polygon_area(px, py, n) > min_area * wp.float64(0.5) * bx * cy:
                if n_found < limit[s]:
                    segments[offsets[s] + n_found, 0] = s
                    segments[offsets[s] + n_found, 1] = t
                n_found += 1
    count[s] = n_found


mat44d = wp.types.matrix(shape=(4, 4), dtype=wp.float64)
mat49d = wp.types.matrix(shape=(4, 9), dtype=wp.float64)
mat99d = wp.types.matrix(shape=(9, 9), dtype=wp.float64)
vec9d = wp.types.vector(length=9, dtype=wp.float64)


@wp.func
def _block(m: mat99d, i: int, j: int):
    b = wp.mat33d()
    for r in range(3):
        for c in range(3):
            b[r, c] = m[3 * i + r, 3 * j + c]
    return b


@wp.func
def _point_shape(px: vec8d, py: vec8d, i: int, r: int, bx: wp.float64, cx: wp.float64, cy: wp.float64, ks: int):
    """Point r of the interior three-point rule (barycentric (2/3, 1/6, 1/6) and its rotations)
    on fan triangle (0, i, i + 1) of the overlap polygon, as shape values of the slave quad's
    nodes (its place on slave triangle ks, whose frame has b at (bx, 0) and c at (cx, cy))."""
    l0 = wp.float64(1.0) / wp.float64(6.0)
    l1 = wp.float64(1.0) / wp.float64(6.0)
    l2 = wp.float64(1.0) / wp.float64(6.0)
    if r == 0:
        l0 = wp.float64(2.0) / wp.float64(3.0)
    elif r == 1:
        l1 = wp.float64(2.0) / wp.float64(3.0)
    else:
        l2 = wp.float64(2.0) / wp.float64(3.0)
    ux = l0 * px[0] + l1 * px[i] + l2 * px[i + 1]
    uy = l0 * py[0] + l1 * py[i] + l2 * py[i + 1]
    lc = uy / cy
    lb = (ux - cx * lc) / bx
    la = wp.float64(1.0) - lb - lc
    quarter = lc * wp.float64(0.25)
    nsh = wp.vec4d(quarter, quarter, quarter, quarter)
    nsh[ks] = nsh[ks] + la
    nsh[(ks + 1) % 4] = nsh[(ks + 1) % 4] + lb
    return nsh


@wp.kernel(enable_backward=False)
def mortar_segments(
    master_quads: wp.array2d(dtype=wp.int32),
    slave_quads: wp.array2d(dtype=wp.int32),
    slave_local: wp.array2d(dtype=wp.int32),
    segments: wp.array2d(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    disp: wp.array(dtype=wp.vec3d),
    multiplier: wp.array(dtype=wp.float64),
    penalty: wp.float64,
    width: wp.float64,
    weight: wp.float64,
    conn: wp.array2d(dtype=wp.int32),
    fe: wp.array2d(dtype=wp.vec3d),
    ke: wp.array2d(dtype=wp.mat33d),
    nodal: wp.array2d(dtype=wp.vec4d),
    stiff: wp.array(dtype=wp.int32),
    want_tangent: int,
):
    """Segment q: its cell's forces and, if ``want_tangent``, tangent blocks (written only where
    some point carries pressure: stiff[q] = 1) and its slave nodes' integrals
    nodal[q] = (int N_a w, int N_a g w, int N_a p w) (mm^2, mm^3, N).

    For a fixed master plane the gap is linear in x, so its x-x Hessian vanishes and its x-p
    Hessian and dg/dx = n are constant over the segment: the sums over points reduce to a
    4 x 4 scalar matrix (slave-slave), 4 x 9 (slave-master) and 9 x 9 (master-master) terms."""
    q = wp.tid()
    s = segments[q, 0]
    t = segments[q, 1]
    f = s // 4
    ks = s % 4
    km = t % 4
    mf = t // 4
    a0, b0, c0 = centre_split_triangle(slave_quads, s, x_ref, disp)
    pa, pb, pc = centre_split_triangle(master_quads, t, x_ref, disp)
    px, py, n, bx, cx, cy = _overlap(a0, b0, c0, pa, pb, pc)
    # reference over current area of the slave triangle: weights in reference measure
    xa = x_ref[slave_quads[f, ks]]
    ref_area = wp.length(wp.cross(x_ref[slave_quads[f, (ks + 1) % 4]] - xa, _centre(slave_quads, f, x_ref) - xa))
    ratio = ref_area / (bx * cy)
    w_n = wp.vec4d()
    g_n = wp.vec4d()
    p_n = wp.vec4d()
    ss = mat44d()  # sum w eps h' N_a N_b
    sm = mat49d()  # sum w eps h' N_a dg/dp
    mm = mat99d()  # sum w (eps h' dg/dp dg/dp^T - p d2g/dp2)
    fm = vec9d()  # sum w p dg/dp
    hxp = mat49d()  # d2g/dx dp (rows 0-2 used), constant over the segment
    nrm = wp.vec3d()
    pw = wp.float64(0.0)
    xw = wp.vec3d()
    active = int(0)
    for i in range(1, n - 1):
        ex0 = px[i] - px[0]
        ey0 = py[i] - py[0]
        tri_area = wp.abs(wp.float64(0.5) * (ex0 * (py[i + 1] - py[0]) - (px[i + 1] - px[0]) * ey0))
        for r in range(3):
            nsh = _point_shape(px, py, i, r, bx, cx, cy, ks)
            w = tri_area / wp.float64(3.0) * ratio
            x = wp.vec3d()
            lam = wp.float64(0.0)
            for a in range(4):
                node = slave_quads[f, a]
                x = x + nsh[a] * (x_ref[node] + disp[node])
                lam = lam + nsh[a] * multiplier[slave_local[f, a]]
            g, dg = plane_gap_gradient(x, pa, pb, pc)
            p, slope = smoothed_pressure(lam - penalty * g, width)
            w_n = w_n + w * nsh
            g_n = g_n + (w * g) * nsh
            if p > wp.float64(0.0):
                active = 1
                wt = weight * w
                nrm = wp.vec3d(dg[0], dg[1], dg[2])
                if want_tangent != 0:
                    ks_ = wt * penalty * slope
                    for a in range(4):
                        for b in range(4):
                            ss[a, b] = ss[a, b] + ks_ * nsh[a] * nsh[b]
                        for c in range(9):
                            sm[a, c] = sm[a, c] + ks_ * nsh[a] * dg[3 + c]
                    for r2 in range(9):
                        for c in range(9):
                            mm[r2, c] = mm[r2, c] + ks_ * dg[3 + r2] * dg[3 + c]
                p_n = p_n + (wt * p) * nsh
                pw = pw + wt * p
                xw = xw + (wt * p) * x
                for r2 in range(9):
                    fm[r2] = fm[r2] + wt * p * dg[3 + r2]
    nodal[q, 0] = w_n
    nodal[q, 1] = g_n
    nodal[q, 2] = p_n
    stiff[q] = active
    if active == 0:
        return
    # forces: slave nodes along the normal, master nodes through the plane's coefficients
    nsh0 = wp.vec4d()
    for a in range(4):
        conn[q, a] = slave_quads[f, a]
        conn[q, 4 + a] = master_quads[mf, a]
        fe[q, a] = -p_n[a] * nrm
    for j in range(4):
        cm = centre_split_coefficients(4 + j, nsh0, km)
        fj = wp.vec3d()
        for zb in range(1, 4):
            fj = fj + cm[zb] * wp.vec3d(fm[3 * (zb - 1)], fm[3 * (zb - 1) + 1], fm[3 * (zb - 1) + 2])
        fe[q, 4 + j] = -fj
    if want_tangent == 0:
        return
    if pw > wp.float64(0.0):  # always, once active
        # the gap's Hessian is affine in x: its pressure-weighted sum is the Hessian at the
        # pressure-weighted centroid
        _g, _dg, hg = plane_gap(xw / pw, pa, pb, pc)
        for r2 in range(9):
            for c in range(9):
                mm[r2, c] = mm[r2, c] - pw * hg[3 + r2, 3 + c]
        for r2 in range(3):
            for c in range(9):
                hxp[r2, c] = hg[r2, 3 + c]
    nn = wp.outer(nrm, nrm)
    for a in range(4):
        for b in range(4):
            ke[q, 8 * a + b] = ss[a, b] * nn
    for j in range(4):
        cm = centre_split_coefficients(4 + j, nsh0, km)
        for a in range(4):
            blk = wp.mat33d()
            for zb in range(1, 4):
                col = 3 * (zb - 1)
                v = wp.vec3d(sm[a, col], sm[a, col + 1], sm[a, col + 2])
                h = wp.mat33d()
                for r2 in range(3):
                    for c in range(3):
                        h[r2, c] = hxp[r2, col + c]
                blk = blk + cm[zb] * (wp.outer(nrm, v) - p_n[a] * h)
            ke[q, 8 * a + 4 + j] = blk
            ke[q, 8 * (4 + j) + a] = wp.transpose(blk)
        for i in range(4):
            ci = centre_split_coefficients(4 + i, nsh0, km)
            blk = wp.mat33d()
            for za in range(1, 4):
                for zb in range(1, 4):
                    blk = blk + (ci[za] * cm[zb]) * _block(mm, za - 1, zb - 1)
            ke[q, 8 * (4 + i) + 4 + j] = blk


@wp.kernel(enable_backward=False)
def merge_cell_forces(
    offsets: wp.array(dtype=wp.int32),
    order: wp.array(dtype=wp.int32),
    conn: wp.array2d(dtype=wp.int32),
    fe: wp.array2d(dtype=wp.vec3d),
    conn_out: wp.array2d(dtype=wp.int32),
    fe_out: wp.array2d(dtype=wp.vec3d),
):
    """``merge_cells`` for the nodes and forces only (a residual without its tangent)."""
    i, k = wp.tid()
    conn_out[i, k] = conn[order[offsets[i]], k]
    f = wp.vec3d()
    for j in range(offsets[i], offsets[i + 1]):
        f = f + fe[order[j], k]
    fe_out[i, k] = f


@wp.kernel(enable_backward=False)
def merge_cells(
    offsets: wp.array(dtype=wp.int32),
    order: wp.array(dtype=wp.int32),
    conn: wp.array2d(dtype=wp.int32),
    fe: wp.array2d(dtype=wp.vec3d),
    ke: wp.array2d(dtype=wp.mat33d),
    conn_out: wp.array2d(dtype=wp.int32),
    fe_out: wp.array2d(dtype=wp.vec3d),
    ke_out: wp.array2d(dtype=wp.mat33d),
):
    """Cell i sums the segments order[offsets[i]:offsets[i + 1]], which share its 8 nodes (one
    slave quad against one master quad), in a fixed order."""
    i, k = wp.tid()
    first = order[offsets[i]]
    if k < 8:
        conn_out[i, k] = conn[first, k]
        f = wp.vec3d()
        for j in range(offsets[i], offsets[i + 1]):
            f = f + fe[order[j], k]
        fe_out[i, k] = f
    b = wp.mat33d()
    for j in range(offsets[i], offsets[i + 1]):
        b = b + ke[order[j], k]
    ke_out[i, k] = b


mat83d = wp.types.matrix(shape=(8, 3), dtype=wp.float64)
vec4d = wp.vec4d


@wp.func
def _row(x: mat83d, b: int):
    return wp.vec3d(x[b, 0], x[b, 1], x[b, 2])


@wp.func
def _split_triangle(x: mat83d, base: int, k: int):
    """Triangle k of the centre split of the quad whose nodes are rows base..base+3 of x."""
    c = wp.float64(0.25) * (_row(x, base) + _row(x, base + 1) + _row(x, base + 2) + _row(x, base + 3))
    return _row(x, base + k), _row(x, base + (k + 1) % 4), c


@wp.func
def segment_forces(
    x: mat83d,
    lam: vec4d,
    ks: int,
    km: int,
    ref_area: wp.float64,
    penalty: wp.float64,
    width: wp.float64,
    weight: wp.float64,
):
    """The forces of one segment (rows: its cell's 8 nodes, as ``mortar_segments`` writes them)
    as a function of the cell's current node positions x (rows 0-3 the slave quad, 4-7 the
    master quad) and the slave nodes' multipliers: the same integration, overlap clipping
    included, so that differentiating it gives the overlaps' motion as well."""
    a0, b0, c0 = _split_triangle(x, 0, ks)
    pa, pb, pc = _split_triangle(x, 4, km)
    px, py, n, bx, cx, cy = _overlap(a0, b0, c0, pa, pb, pc)
    ratio = ref_area / (bx * cy)
    p_n = vec4d()
    fm = vec9d()
    nrm = wp.vec3d()
    for i in range(1, n - 1):
        ex0 = px[i] - px[0]
        ey0 = py[i] - py[0]
        tri_area = wp.abs(wp.float64(0.5) * (ex0 * (py[i + 1] - py[0]) - (px[i + 1] - px[0]) * ey0))
        for r in range(3):
            nsh = _point_shape(px, py, i, r, bx, cx, cy, ks)
            w = tri_area / wp.float64(3.0) * ratio
            xp = wp.vec3d()
            lm = wp.float64(0.0)
            for a in range(4):
                xp = xp + nsh[a] * _row(x, a)
                lm = lm + nsh[a] * lam[a]
            g, dg = plane_gap_gradient(xp, pa, pb, pc)
            p, _slope = smoothed_pressure(lm - penalty * g, width)
            if p > wp.float64(0.0):
                wt = weight * w
                nrm = wp.vec3d(dg[0], dg[1], dg[2])
                p_n = p_n + (wt * p) * nsh
                for r2 in range(9):
                    fm[r2] = fm[r2] + wt * p * dg[3 + r2]
    f = mat83d()
    nsh0 = wp.vec4d()
    for a in range(4):
        fa = -p_n[a] * nrm
        for i in range(3):
            f[a, i] = fa[i]
    for j in range(4):
        cm = centre_split_coefficients(4 + j, nsh0, km)
        fj = wp.vec3d()
        for zb in range(1, 4):
            fj = fj + cm[zb] * wp.vec3d(fm[3 * (zb - 1)], fm[3 * (zb - 1) + 1], fm[3 * (zb - 1) + 2])
        for i in range(3):
            f[4 + j, i] = -fj[i]
    return f


@wp.kernel(enable_backward=False)
def mortar_segment_jacobian(
    master_quads: wp.array2d(dtype=wp.int32),
    slave_quads: wp.array2d(dtype=wp.int32),
    slave_local: wp.array2d(dtype=wp.int32),
    segments: wp.array2d(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    disp: wp.array(dtype=wp.vec3d),
    multiplier: wp.array(dtype=wp.float64),
    penalty: wp.float64,
    width: wp.float64,
    weight: wp.float64,
    step: wp.float64,
    stiff: wp.array(dtype=wp.int32),
    ke: wp.array2d(dtype=wp.mat33d),
):
    """Segment q (one that carries pressure): its tangent blocks as forward differences of
    ``segment_forces`` with node moves of ``step`` mm (25 integrations of the segment; the
    truncation error, step times the forces' second derivative, is 1e-6 of a block at 1e-6 mm),
    written over ``mortar_segments``' blocks.
    Unlike those, they include how the overlap polygons move as the surfaces slide (and are not
    symmetric)."""
    q = wp.tid()
    if stiff[q] == 0:
        return
    s = segments[q, 0]
    t = segments[q, 1]
    f = s // 4
    ks = s % 4
    km = t % 4
    mf = t // 4
    x = mat83d()
    lam = vec4d()
    for a in range(4):
        ns = slave_quads[f, a]
        nm = master_quads[mf, a]
        lam[a] = multiplier[slave_local[f, a]]
        for i in range(3):
            x[a, i] = x_ref[ns][i] + disp[ns][i]
            x[4 + a, i] = x_ref[nm][i] + disp[nm][i]
    xa = x_ref[slave_quads[f, ks]]
    ref_area = wp.length(wp.cross(x_ref[slave_quads[f, (ks + 1) % 4]] - xa, _centre(slave_quads, f, x_ref) - xa))
    base = segment_forces(x, lam, ks, km, ref_area, penalty, width, weight)
    for b in range(8):
        d0 = mat83d()
        d1 = mat83d()
        d2 = mat83d()
        for j in range(3):
            xp = x + mat83d()  # a copy
            xp[b, j] = x[b, j] + step
            d = (segment_forces(xp, lam, ks, km, ref_area, penalty, width, weight) - base) / step
            if j == 0:
                d0 = d
            elif j == 1:
                d1 = d
            else:
                d2 = d
        for a in range(8):
            blk = wp.mat33d()
            for i in range(3):
                blk[i, 0] = d0[a, i]
                blk[i, 1] = d1[a, i]
                blk[i, 2] = d2[a, i]
            ke[q, 8 * a + b] = blk
