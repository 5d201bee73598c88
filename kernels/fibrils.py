"""Collagen fibril networks (METHOD section 4.4): tension-only fibrils in hexahedra and membranes.

Fibril law in the fibril's Green strain e: sigma(e) = E_L e^2 / (2 e_t) for 0 < e <= e_t,
E_L (e - e_t / 2) beyond, 0 in compression. It is C1 at e = 0 and at e = e_t, so the tangent
passes continuously through zero as a fibril becomes taut: Newton sees no jump there. The
fibril stresses are 2nd Piola-Kirchhoff stresses of the energy phi * Psi(e), Psi' = sigma.

* Fixed-direction families: S = phi sigma(e) N (x) N, e = (N.C N - 1)/2, N a unit reference
  direction.
* The random (principal-direction) network: the three principal Green strains of C each carry
  phi / 3: S = sum_a phi/3 sigma(e_a) N_a (x) N_a, an isotropic function of C whose tangent
  takes the limits of its divided differences where principal strains coincide.
* Membranes (4-node quads on solid nodes, thickness t = phi h): the same laws on the surface
  Cauchy-Green tensor, along a fixed in-plane direction or with a uniform in-plane distribution
  (the two principal in-plane strains, t/2 each).
"""

import warp as wp

from .eig import eig_sym3
from .hex8 import add_gauss_point, deformation_gradient_at, mirror_lower_blocks
from .laws import toe_linear
from .materials import principal_stress_tangent
from .surface import quad_dshape, quad_natural
from .types import mat99d

wp.set_module_options({"max_unroll": 1})

GAUSS2 = wp.constant(wp.float64(0.5773502691896257645))
FIBRIL_FIXED = wp.constant(0)
FIBRIL_PRINCIPAL = wp.constant(1)

mat32d = wp.types.matrix(shape=(3, 2), dtype=wp.float64)
mat66d = wp.types.matrix(shape=(6, 6), dtype=wp.float64)
vec6d = wp.types.vector(length=6, dtype=wp.float64)


@wp.func
def fibril_stress(e: wp.float64, modulus: wp.float64, e_t: wp.float64):
    """sigma (MPa) and d sigma / d e (MPa) of the fibril law at Green strain e."""
    return toe_linear(e, modulus, e_t)


@wp.func
def fibril_point(kind: int, f: wp.mat33d, n: wp.vec3d, phi: wp.float64, modulus: wp.float64, e_t: wp.float64):
    """P and A (9x9) of a fibril family at deformation gradient f; also the largest fibril strain."""
    c = wp.transpose(f) * f
    if kind == FIBRIL_FIXED:
        e = wp.float64(0.5) * (wp.dot(n, c * n) - wp.float64(1.0))
        sig, dsig = fibril_stress(e, modulus, e_t)
        fn = f * n
        p = phi * sig * wp.outer(fn, n)
        am = mat99d()
        for i in range(3):
            for jj in range(3):
                for k in range(3):
                    for ll in range(3):
                        v = phi * dsig * fn[i] * n[jj] * fn[k] * n[ll]
                        if i == k:
                            v += phi * sig * n[ll] * n[jj]
                        am[3 * i + jj, 3 * k + ll] = v
        return p, am, e
    cv, nv = eig_sym3(c)
    s = wp.vec3d()
    ds = wp.mat33d()
    third = phi / wp.float64(3.0)
    emax = wp.float64(-1.0e30)
    for a in range(3):
        ea = wp.float64(0.5) * (cv[a] - wp.float64(1.0))
        sig, dsig = fibril_stress(ea, modulus, e_t)
        s[a] = third * sig
        ds[a, a] = wp.float64(0.5) * third * dsig
        emax = wp.max(emax, ea)
    p, am = principal_stress_tangent(f, cv, nv, s, ds)
    return p, am, emax


@wp.kernel(enable_backward=False)
def hex_fibrils(
    conn: wp.array2d(dtype=wp.int32),
    grad0: wp.array2d(dtype=wp.vec3d),
    w0s: wp.array2d(dtype=wp.float64),
    disp: wp.array(dtype=wp.vec3d),
    kind: wp.array(dtype=wp.int32),
    direction: wp.array(dtype=wp.vec3d),
    phi: wp.array(dtype=wp.float64),
    modulus: wp.array(dtype=wp.float64),
    e_t: wp.array(dtype=wp.float64),
    want_tangent: int,
    fe: wp.array2d(dtype=wp.vec3d),
    ke: wp.array2d(dtype=wp.mat33d),
    strain: wp.array(dtype=wp.float64),
):
    """Local force/tangent of one fibril family in one hexahedron (conn row r = its element;
    grad0, w0s: its reference gradients, ``hex8.hex_reference_gradients``)."""
    r = wp.tid()
    for a in range(8):
        fe[r, a] = wp.vec3d()
    if want_tangent != 0:
        for ab in range(64):
            ke[r, ab] = wp.mat33d()
    emax = wp.float64(-1.0e30)
    for q in range(8):
        w0 = w0s[r, q]
        f = deformation_gradient_at(conn, disp, grad0, r, q)
        p, am, e = fibril_point(kind[r], f, direction[r], phi[r], modulus[r], e_t[r])
        emax = wp.max(emax, e)
        add_gauss_point(fe, ke, r, grad0, q, w0, p, am, want_tangent, wp.float64(0.0), wp.mat33d())
    if want_tangent != 0:
        mirror_lower_blocks(ke, r)  # the fibril energies are potentials: the tangent is symmetric
    strain[r] = emax


@wp.func
def _pair6(a: wp.vec3d, b: wp.vec2d):
    t = vec6d()
    for i in range(3):
        for j in range(2):
            t[2 * i + j] = a[i] * b[j]
    return t


@wp.kernel(enable_backward=False)
def quad_membranes(
    quads: wp.array2d(dtype=wp.int32),
    x_ref: wp.array(dtype=wp.vec3d),
    disp: wp.array(dtype=wp.vec3d),
    kind: wp.array(dtype=wp.int32),
    direction: wp.array(dtype=wp.vec3d),
    thickness: wp.array(dtype=wp.float64),
    modulus: wp.array(dtype=wp.float64),
    e_t: wp.array(dtype=wp.float64),
    want_tangent: int,
    fe: wp.array2d(dtype=wp.vec3d),
    ke: wp.array2d(dtype=wp.mat33d),
    strain: wp.array(dtype=wp.float64),
):
    """Fibril membrane on a 4-node quad: local force (N), tangent (N/mm), largest fibril strain."""
    m = wp.tid()
    for a in range(4):
        fe[m, a] = wp.vec3d()
    if want_tangent != 0:
        for ab in range(16):
            ke[m, ab] = wp.mat33d()
    th = thickness[m]
    emax = wp.float64(-1.0e30)
    for q in range(4):
        sq = GAUSS2 * quad_natural(q)
        xs = wp.vec3d()
        xe = wp.vec3d()
        for a in range(4):
            d = quad_dshape(a, sq)
            xs += d[0] * x_ref[quads[m, a]]
            xe += d[1] * x_ref[quads[m, a]]
        nrm = wp.cross(xs, xe)
        da = wp.length(nrm)
        e1 = wp.normalize(xs)
        e2 = wp.cross(nrm / da, e1)
        # (dxi, deta) -> in-plane coordinates (s1, s2): j2 = [[xs.e1, xe.e1], [xs.e2, xe.e2]]
        j2 = wp.mat22d(wp.dot(xs, e1), wp.dot(xe, e1), wp.dot(xs, e2), wp.dot(xe, e2))
        j2it = wp.transpose(wp.inverse(j2))
        fs = mat32d()
        for a in range(4):
            gsa = j2it * quad_dshape(a, sq)
            x = x_ref[quads[m, a]] + disp[quads[m, a]]
            for i in range(3):
                fs[i, 0] = fs[i, 0] + x[i] * gsa[0]
                fs[i, 1] = fs[i, 1] + x[i] * gsa[1]
        cs = wp.transpose(fs) * fs
        smat = wp.mat22d()
        am = mat66d()
        if kind[m] == FIBRIL_FIXED:
            dn = wp.normalize(wp.vec2d(wp.dot(direction[m], e1), wp.dot(direction[m], e2)))
            e = wp.float64(0.5) * (wp.dot(dn, cs * dn) - wp.float64(1.0))
            sig, dsig = fibril_stress(e, modulus[m], e_t[m])
            emax = wp.max(emax, e)
            smat = th * sig * wp.outer(dn, dn)
            t = _pair6(fs * dn, dn)
            am = th * dsig * wp.outer(t, t)
        else:
            # principal in-plane strains of the 2x2 surface Cauchy-Green tensor
            c11 = cs[0, 0]
            c12 = cs[0, 1]
            c22 = cs[1, 1]
            half = wp.float64(0.5)
            mean = half * (c11 + c22)
            rad = wp.sqrt(half * half * (c11 - c22) * (c11 - c22) + c12 * c12)
            ca = mean + rad
            cb = mean - rad
            ang = half * wp.atan2(wp.float64(2.0) * c12, c11 - c22)
            ma = wp.vec2d(wp.cos(ang), wp.sin(ang))
            mb = wp.vec2d(-wp.sin(ang), wp.cos(ang))
            ea = half * (ca - wp.float64(1.0))
            eb = half * (cb - wp.float64(1.0))
            sa, dsa = fibril_stress(ea, modulus[m], e_t[m])
            sb, dsb = fibril_stress(eb, modulus[m], e_t[m])
            emax = wp.max(emax, ea)
            tw = half * th
            smat = tw * sa * wp.outer(ma, ma) + tw * sb * wp.outer(mb, mb)
            taa = _pair6(fs * ma, ma)
            tbb = _pair6(fs * mb, mb)
            am = tw * dsa * wp.outer(taa, taa) + tw * dsb * wp.outer(tbb, tbb)
            g = wp.float64(0.0)
            if ca - cb > wp.float64(1.0e-8) * ca:
                g = tw * (sa - sb) / (ca - cb)
            else:
                g = half * half * tw * (dsa + dsb)
            tab = _pair6(fs * ma, mb) + _pair6(fs * mb, ma)
            am += g * wp.outer(tab, tab)
        for i in range(3):
            for jj in range(2):
                for ll in range(2):
                    am[2 * i + jj, 2 * i + ll] = am[2 * i + jj, 2 * i + ll] + smat[ll, jj]
        p = fs * smat
        for a in range(4):
            ba = j2it * quad_dshape(a, sq)
            fe[m, a] = fe[m, a] + (p * ba) * da
            if want_tangent != 0:
                for b in range(4):
                    bb = j2it * quad_dshape(b, sq)
                    blk = wp.mat33d()
                    for i in range(3):
                        for k in range(3):
                            v = wp.float64(0.0)
                            for jj in range(2):
                                for ll in range(2):
                                    v += ba[jj] * am[2 * i + jj, 2 * k + ll] * bb[ll]
                            blk[i, k] = v
                    ke[m, 4 * a + b] = ke[m, 4 * a + b] + blk * da
    strain[m] = emax
