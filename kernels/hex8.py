"""Eight-node hexahedron: internal force, consistent tangent, energy and stress recovery.

Two formulations, and blends of them, share one kernel, set by ``mean_dilatation`` (m, the
share of the volumetric potential taken on the element's mean dilatation):

* ``m = 1`` (default): the Q1/P0 mean-dilatation element. The volumetric potential is evaluated
  once per element at theta = v_e / V_e (current over reference volume) and the rest of the
  energy at the 2x2x2 Gauss points. It is the displacement form of the three-field
  Simo-Taylor-Pister element with element-constant pressure and dilatation, so it is free of
  volumetric locking, exact for homogeneous states and has a *symmetric* consistent tangent
  (unlike F-bar), which keeps PCG applicable. It resists only the element's mean volume change:
  under a concentrated contact load one Gauss point's volume can collapse while another's grows.
* ``m = 0``: the plain fully integrated element (the volumetric potential at each Gauss point),
  kept as the locking reference.
* ``0 < m < 1``: the energy m V U(theta) + (1 - m) sum_q w_q U(J_q). Each part is exact for
  homogeneous states and has its own consistent tangent, so the blend keeps both properties;
  the Gauss points feel (1 - m) of the bulk modulus, which stops their volumes collapsing and
  locks far less than full integration.

Node order is VTK's (0-3 bottom face counter-clockwise, 4-7 top). Lengths in mm, stresses in MPa.
"""

import warp as wp

from .eig import eig_sym3
from .materials import dev_law, vol_law, vol_point_stress_tangent
from .types import mat99d, vec24d

# Element loops stay loops: unrolling 8 Gauss points x 64 node pairs makes compilation explode.
wp.set_module_options({"max_unroll": 1})

mat39d = wp.types.matrix(shape=(3, 9), dtype=wp.float64)

GAUSS = wp.constant(wp.float64(0.5773502691896257645))


@wp.func
def node_natural(a: int):
    """Natural coordinates (+-1) of node a."""
    xs = wp.float64(2.0 * float(((a + 1) // 2) % 2) - 1.0)
    ys = wp.float64(2.0 * float((a // 2) % 2) - 1.0)
    zs = wp.float64(2.0 * float(a // 4) - 1.0)
    return wp.vec3d(xs, ys, zs)


@wp.func
def gauss_natural(q: int):
    """Natural coordinates of Gauss point q of the 2x2x2 rule (unit weights)."""
    return GAUSS * node_natural(q)


@wp.func
def dshape_natural(a: int, xi: wp.vec3d):
    """dN_a / d(xi, eta, zeta) of the trilinear shape function of node a."""
    na = node_natural(a)
    one = wp.float64(1.0)
    eighth = wp.float64(0.125)
    fx = one + na[0] * xi[0]
    fy = one + na[1] * xi[1]
    fz = one + na[2] * xi[2]
    return wp.vec3d(eighth * na[0] * fy * fz, eighth * na[1] * fx * fz, eighth * na[2] * fx * fy)


@wp.func
def reference_jacobian(conn: wp.array2d(dtype=wp.int32), x_ref: wp.array(dtype=wp.vec3d), e: int, xi: wp.vec3d):
    """J0[i, j] = dX_i / dxi_j at natural point xi."""
    j0 = wp.mat33d()
    for a in range(8):
        j0 += wp.outer(x_ref[conn[e, a]], dshape_natural(a, xi))
    return j0


mat89d = wp.types.matrix(shape=(8, 9), dtype=wp.float64)


@wp.func
def deformation_gradient_at(
    conn: wp.array2d(dtype=wp.int32),
    disp: wp.array(dtype=wp.vec3d),
    grad0: wp.array2d(dtype=wp.vec3d),
    e: int,
    q: int,
):
    """F = I + sum_a u_a (x) dN_a/dX at Gauss point q, from the element's reference gradients."""
    f = wp.identity(n=3, dtype=wp.float64)
    for a in range(8):
        f += wp.outer(disp[conn[e, a]], grad0[e, 8 * q + a])
    return f


@wp.kernel(enable_backward=False)
def hex_reference_gradients(
    conn: wp.array2d(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    grad0: wp.array2d(dtype=wp.vec3d),
    w0: wp.array2d(dtype=wp.float64),
):
    """Per element and Gauss point q: dN_a/dX (grad0[e, 8 q + a], 1/mm) and det(dX/dxi)
    (w0[e, q], mm^3, the point's reference volume with the rule's unit weights). They depend on
    the reference mesh only, so the element kernels read them instead of rebuilding and
    inverting the reference Jacobian at every point of every evaluation."""
    e = wp.tid()
    for q in range(8):
        xi = gauss_natural(q)
        j0 = reference_jacobian(conn, x_ref, e, xi)
        w0[e, q] = wp.determinant(j0)
        j0it = wp.transpose(wp.inverse(j0))
        for a in range(8):
            grad0[e, 8 * q + a] = j0it * dshape_natural(a, xi)


@wp.func
def add_gauss_point(
    fe: wp.array2d(dtype=wp.vec3d),
    ke: wp.array2d(dtype=wp.mat33d),
    e: int,
    grad0: wp.array2d(dtype=wp.vec3d),
    q: int,
    w0: wp.float64,
    p: wp.mat33d,
    amat: mat99d,
    want_tangent: int,
    geo: wp.float64,
    fit: wp.mat33d,
):
    """Add one Gauss point's P : grad N_a (force) and grad N_a . A . grad N_b (tangent) blocks,
    plus geo (g_a g_b - g_b g_a) with g = F^-T grad N (the mean-dilatation pressure's geometric
    part; geo = 0 elsewhere).

    Only the blocks with b >= a are added: the laws are hyperelastic (A has major symmetry), and
    swapping a and b in the geometric term g_a g_b^T - g_b g_a^T gives its transpose, so
    K_ba = K_ab^T and ``mirror_lower_blocks`` fills the rest once per element (the tangent costs
    36 blocks a point instead of 64)."""
    for a in range(8):
        fe[e, a] = fe[e, a] + (p * grad0[e, 8 * q + a]) * w0
    if want_tangent == 0:
        return
    for a in range(8):
        dna = grad0[e, 8 * q + a]
        ga = fit * dna
        t = mat39d()
        for i in range(3):
            for kl in range(9):
                t[i, kl] = (dna[0] * amat[3 * i, kl] + dna[1] * amat[3 * i + 1, kl] + dna[2] * amat[3 * i + 2, kl]) * w0
        for b in range(a, 8):
            dnb = grad0[e, 8 * q + b]
            blk = wp.mat33d()
            for i in range(3):
                for k in range(3):
                    blk[i, k] = t[i, 3 * k] * dnb[0] + t[i, 3 * k + 1] * dnb[1] + t[i, 3 * k + 2] * dnb[2]
            if geo != wp.float64(0.0):
                gb = fit * dnb
                blk += geo * (wp.outer(ga, gb) - wp.outer(gb, ga))
            ke[e, 8 * a + b] = ke[e, 8 * a + b] + blk


@wp.func
def mirror_lower_blocks(ke: wp.array2d(dtype=wp.mat33d), e: int):
    """K_ab = K_ba^T for b < a (the element tangent is symmetric; see add_gauss_point)."""
    for a in range(1, 8):
        for b in range(a):
            ke[e, 8 * a + b] = wp.transpose(ke[e, 8 * b + a])


@wp.kernel(enable_backward=False)
def hex_local(
    conn: wp.array2d(dtype=wp.int32),
    grad0: wp.array2d(dtype=wp.vec3d),
    w0s: wp.array2d(dtype=wp.float64),
    disp: wp.array(dtype=wp.vec3d),
    model: wp.array(dtype=wp.int32),
    params: wp.array2d(dtype=wp.float64),
    mean_dilatation: wp.float64,
    want_tangent: int,
    fe: wp.array2d(dtype=wp.vec3d),
    ke: wp.array2d(dtype=wp.mat33d),
    energy: wp.array(dtype=wp.float64),
    jmin: wp.array(dtype=wp.float64),
):
    """Local internal force fe[e, a] (N), tangent ke[e, 8 a + b] (N/mm), energy (mJ), min det F.

    params[e] = (mu, kvol, alpha): shear modulus, volumetric modulus (Lame lambda for
    neo-Hookean, bulk K for Ogden) in MPa, and the Ogden exponent; grad0, w0s: the reference
    gradients and point volumes of ``hex_reference_gradients``.
    """
    e = wp.tid()
    mdl = model[e]
    mu = params[e, 0]
    kvol = params[e, 1]
    alpha = params[e, 2]
    zero3 = wp.vec3d()
    for a in range(8):
        fe[e, a] = zero3
    if want_tangent != 0:
        for ab in range(64):
            ke[e, ab] = wp.mat33d()

    # pass 1: volumes, volume gradient, smallest Jacobian
    vol_ref = wp.float64(0.0)
    vol_cur = wp.float64(0.0)
    dv = vec24d()
    jlow = wp.float64(1.0e300)
    fs = mat89d()  # F at the Gauss points, row q, for pass 2
    for q in range(8):
        w0 = w0s[e, q]
        f = deformation_gradient_at(conn, disp, grad0, e, q)
        for i in range(3):
            for j in range(3):
                fs[q, 3 * i + j] = f[i, j]
        jf = wp.determinant(f)
        jlow = wp.min(jlow, jf)
        vol_ref += w0
        vol_cur += jf * w0
        if jf > wp.float64(0.0):
            fit = wp.transpose(wp.inverse(f))
            for a in range(8):
                g = fit * grad0[e, 8 * q + a]
                for i in range(3):
                    dv[3 * a + i] = dv[3 * a + i] + jf * w0 * g[i]
    jmin[e] = jlow
    if jlow <= wp.float64(0.0):
        energy[e] = wp.float64(1.0e300)
        return

    e_tot = wp.float64(0.0)
    u1_el = wp.float64(0.0)
    u2_el = wp.float64(0.0)
    m_el = mean_dilatation  # share of the volumetric potential on the mean dilatation
    m_pt = wp.float64(1.0) - m_el  # and on the Gauss points
    if m_el > wp.float64(0.0):
        theta = vol_cur / vol_ref
        u0, u1_el, u2_el = vol_law(mdl, theta, kvol)
        u1_el = m_el * u1_el
        u2_el = m_el * u2_el
        e_tot += vol_ref * m_el * u0
        for a in range(8):
            fe[e, a] = wp.vec3d(dv[3 * a], dv[3 * a + 1], dv[3 * a + 2]) * u1_el

    # pass 2: Gauss-point terms
    for q in range(8):
        w0 = w0s[e, q]
        f = wp.mat33d()
        for i in range(3):
            for j in range(3):
                f[i, j] = fs[q, 3 * i + j]
        jf = wp.determinant(f)
        wa, p, amat = dev_law(mdl, f, mu, alpha)
        e_tot += wa * w0
        if m_pt > wp.float64(0.0):
            u0, u1, u2 = vol_law(mdl, jf, kvol)
            pv, av = vol_point_stress_tangent(f, m_pt * u1, m_pt * u2)
            p += pv
            amat += av
            e_tot += m_pt * u0 * w0
        geo = wp.float64(0.0)
        if m_el > wp.float64(0.0):
            geo = u1_el * jf * w0  # element-constant pressure m U'(theta) acting on this point's volume
        add_gauss_point(fe, ke, e, grad0, q, w0, p, amat, want_tangent, geo, wp.transpose(wp.inverse(f)))
    energy[e] = e_tot
    if want_tangent != 0:
        if m_el > wp.float64(0.0):
            c = u2_el / vol_ref
            for a in range(8):
                dva = wp.vec3d(dv[3 * a], dv[3 * a + 1], dv[3 * a + 2])
                for b in range(a, 8):
                    dvb = wp.vec3d(dv[3 * b], dv[3 * b + 1], dv[3 * b + 2])
                    ke[e, 8 * a + b] = ke[e, 8 * a + b] + c * wp.outer(dva, dvb)
        mirror_lower_blocks(ke, e)


@wp.kernel(enable_backward=False)
def hex_reference_check(
    conn: wp.array2d(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    detj_min: wp.array(dtype=wp.float64),
    volume: wp.array(dtype=wp.float64),
):
    """Smallest det(dX/dxi) over the Gauss points and nodes, and the reference volume."""
    e = wp.tid()
    low = wp.float64(1.0e300)
    vol = wp.float64(0.0)
    for q in range(8):
        j0 = reference_jacobian(conn, x_ref, e, gauss_natural(q))
        vol += wp.determinant(j0)
        low = wp.min(low, wp.determinant(reference_jacobian(conn, x_ref, e, node_natural(q))))
        low = wp.min(low, wp.determinant(j0))
    detj_min[e] = low
    volume[e] = vol


@wp.kernel(enable_backward=False)
def hex_stress(
    conn: wp.array2d(dtype=wp.int32),
    grad0: wp.array2d(dtype=wp.vec3d),
    w0s: wp.array2d(dtype=wp.float64),
    disp: wp.array(dtype=wp.vec3d),
    model: wp.array(dtype=wp.int32),
    params: wp.array2d(dtype=wp.float64),
    mean_dilatation: wp.float64,
    cauchy: wp.array(dtype=wp.mat33d),
    log_strain: wp.array(dtype=wp.mat33d),
    jac: wp.array(dtype=wp.float64),
):
    """Element averages (reference-volume weighted) of Cauchy stress (MPa), Hencky strain and J
    (grad0, w0s: ``hex_reference_gradients``)."""
    e = wp.tid()
    mdl = model[e]
    mu = params[e, 0]
    kvol = params[e, 1]
    alpha = params[e, 2]
    vol_ref = wp.float64(0.0)
    vol_cur = wp.float64(0.0)
    for q in range(8):
        w0 = w0s[e, q]
        f = deformation_gradient_at(conn, disp, grad0, e, q)
        vol_ref += w0
        vol_cur += wp.determinant(f) * w0
    theta = vol_cur / vol_ref
    u0, u1_el, u2_el = vol_law(mdl, theta, kvol)
    sig = wp.mat33d()
    eps = wp.mat33d()
    for q in range(8):
        w0 = w0s[e, q]
        f = deformation_gradient_at(conn, disp, grad0, e, q)
        jf = wp.determinant(f)
        wa, p, amat = dev_law(mdl, f, mu, alpha)
        s = p * wp.transpose(f) / jf
        v0, v1, v2 = vol_law(mdl, jf, kvol)
        vol = mean_dilatation * u1_el + (wp.float64(1.0) - mean_dilatation) * v1
        s += vol * wp.identity(n=3, dtype=wp.float64)
        sig += s * w0
        lam, nv = eig_sym3(f * wp.transpose(f))
        h = wp.mat33d()
        for k in range(3):
            nk = wp.vec3d(nv[0, k], nv[1, k], nv[2, k])
            h += wp.float64(0.5) * wp.log(lam[k]) * wp.outer(nk, nk)
        eps += h * w0
    cauchy[e] = sig / vol_ref
    log_strain[e] = eps / vol_ref
    jac[e] = theta
