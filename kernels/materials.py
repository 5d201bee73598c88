"""Hyperelastic laws as ``@wp.func``: energy, first Piola-Kirchhoff stress and tangent.

Each law is split as ``W(F) = W_a(F) + U(J)`` where ``U`` carries the bulk modulus. The element
decides where ``U`` is evaluated (at every Gauss point, or once per element with the mean
dilatation), which is what keeps nearly incompressible elements from locking.

Tangents are ``A[3*i + J, 3*k + L] = dP_iJ / dF_kL`` (9x9, row-major pairs). Units: stresses and
moduli in MPa, energies in MPa (= mJ/mm^3).
"""

import warp as wp

from .eig import eig_sym3
from .types import mat99d

MODEL_NEO_HOOKEAN = wp.constant(0)
MODEL_OGDEN = wp.constant(1)

vec9d = wp.types.vector(length=9, dtype=wp.float64)


@wp.func
def _pair9(a: wp.vec3d, b: wp.vec3d):
    """The 9-vector of the dyad a (x) b, index 3*i + J."""
    t = vec9d()
    for i in range(3):
        for j in range(3):
            t[3 * i + j] = a[i] * b[j]
    return t


@wp.func
def neo_hookean_dev(f: wp.mat33d, mu: wp.float64):
    """W_a = mu/2 (I1 - 3) - mu ln J: returns (W_a, P_a, A_a)."""
    j = wp.determinant(f)
    finv = wp.inverse(f)
    c = wp.transpose(f) * f
    w = wp.float64(0.5) * mu * (wp.trace(c) - wp.float64(3.0)) - mu * wp.log(j)
    p = mu * (f - wp.transpose(finv))
    a = mat99d()
    for i in range(3):
        for jj in range(3):
            for k in range(3):
                for ll in range(3):
                    v = mu * finv[jj, k] * finv[ll, i]
                    if i == k and jj == ll:
                        v += mu
                    a[3 * i + jj, 3 * k + ll] = v
    return w, p, a


@wp.func
def ogden_dev(f: wp.mat33d, mu: wp.float64, alpha: wp.float64):
    """One-term Ogden isochoric part W_a = 2 mu / alpha^2 (sum lambda_bar_i^alpha - 3).

    Principal-stretch formulation on the eigenpairs of C. Where two eigenvalues coincide the
    divided difference (S_a - S_b)/(c_a - c_b) is replaced by its limit, so the tangent stays
    exact at rest and under uniaxial or equibiaxial states.
    """
    j = wp.determinant(f)
    c = wp.transpose(f) * f
    cv, nv = eig_sym3(c)
    jfac = wp.pow(j, -alpha / wp.float64(3.0))
    m = wp.vec3d(
        jfac * wp.pow(cv[0], wp.float64(0.5) * alpha),
        jfac * wp.pow(cv[1], wp.float64(0.5) * alpha),
        jfac * wp.pow(cv[2], wp.float64(0.5) * alpha),
    )
    msum = m[0] + m[1] + m[2]
    w = wp.float64(2.0) * mu / (alpha * alpha) * (msum - wp.float64(3.0))
    third = wp.float64(1.0) / wp.float64(3.0)
    # principal Kirchhoff (tau) and second Piola-Kirchhoff (s) stresses
    tau = wp.vec3d()
    s = wp.vec3d()
    for a in range(3):
        tau[a] = wp.float64(2.0) * mu / alpha * (m[a] - third * msum)
        s[a] = tau[a] / cv[a]
    ds = wp.mat33d()  # ds[a, b] = dS_a / dc_b
    for a in range(3):
        for b in range(3):
            dab = wp.float64(0.0)
            if a == b:
                dab = wp.float64(1.0)
            dtau = mu / cv[b] * (m[a] * (dab - third) - third * (m[b] - third * msum))
            ds[a, b] = dtau / cv[a] - dab * tau[a] / (cv[a] * cv[a])
    p, am = principal_stress_tangent(f, cv, nv, s, ds)
    return w, p, am


@wp.func
def principal_stress_tangent(f: wp.mat33d, cv: wp.vec3d, nv: wp.mat33d, s: wp.vec3d, ds: wp.mat33d):
    """P and A of an isotropic function S(C) = sum_a s_a N_a (x) N_a.

    cv, nv: eigenvalues and eigenvectors (columns) of C; s: principal 2nd Piola-Kirchhoff
    stresses; ds[a, b] = ds_a / dc_b. Where two eigenvalues coincide the divided difference
    (s_a - s_b)/(c_a - c_b) is replaced by its limit.
    """
    n0 = wp.vec3d(nv[0, 0], nv[1, 0], nv[2, 0])
    n1 = wp.vec3d(nv[0, 1], nv[1, 1], nv[2, 1])
    n2 = wp.vec3d(nv[0, 2], nv[1, 2], nv[2, 2])
    fn0 = f * n0
    fn1 = f * n1
    fn2 = f * n2
    p = s[0] * wp.outer(fn0, n0) + s[1] * wp.outer(fn1, n1) + s[2] * wp.outer(fn2, n2)
    sm = s[0] * wp.outer(n0, n0) + s[1] * wp.outer(n1, n1) + s[2] * wp.outer(n2, n2)
    t00 = _pair9(fn0, n0)
    t11 = _pair9(fn1, n1)
    t22 = _pair9(fn2, n2)
    am = mat99d()
    am += wp.float64(2.0) * ds[0, 0] * wp.outer(t00, t00)
    am += wp.float64(2.0) * ds[0, 1] * wp.outer(t00, t11)
    am += wp.float64(2.0) * ds[0, 2] * wp.outer(t00, t22)
    am += wp.float64(2.0) * ds[1, 0] * wp.outer(t11, t00)
    am += wp.float64(2.0) * ds[1, 1] * wp.outer(t11, t11)
    am += wp.float64(2.0) * ds[1, 2] * wp.outer(t11, t22)
    am += wp.float64(2.0) * ds[2, 0] * wp.outer(t22, t00)
    am += wp.float64(2.0) * ds[2, 1] * wp.outer(t22, t11)
    am += wp.float64(2.0) * ds[2, 2] * wp.outer(t22, t22)
    am += _shear_term(cv, s, ds, 0, 1, fn0, n0, fn1, n1)
    am += _shear_term(cv, s, ds, 0, 2, fn0, n0, fn2, n2)
    am += _shear_term(cv, s, ds, 1, 2, fn1, n1, fn2, n2)
    for i in range(3):
        for jj in range(3):
            for ll in range(3):
                am[3 * i + jj, 3 * i + ll] = am[3 * i + jj, 3 * i + ll] + sm[ll, jj]
    return p, am


@wp.func
def _shear_term(
    cv: wp.vec3d,
    s: wp.vec3d,
    ds: wp.mat33d,
    ia: int,
    ib: int,
    fna: wp.vec3d,
    na: wp.vec3d,
    fnb: wp.vec3d,
    nb: wp.vec3d,
):
    """G_ab (T_ab + T_ba) (x) (T_ab + T_ba) with G_ab the (limit of the) divided difference."""
    gap = cv[ia] - cv[ib]
    scale = wp.max(wp.abs(cv[ia]), wp.abs(cv[ib]))
    g = wp.float64(0.0)
    if wp.abs(gap) > wp.float64(1.0e-8) * scale:
        g = (s[ia] - s[ib]) / gap
    else:
        g = wp.float64(0.5) * (ds[ia, ia] - ds[ia, ib] + ds[ib, ib] - ds[ib, ia])
    t = _pair9(fna, nb) + _pair9(fnb, na)
    return g * wp.outer(t, t)


@wp.func
def dev_law(model: int, f: wp.mat33d, mu: wp.float64, alpha: wp.float64):
    """Dispatch to the isochoric / shear part of a material model: (W_a, P_a, A_a)."""
    if model == MODEL_OGDEN:
        return ogden_dev(f, mu, alpha)
    return neo_hookean_dev(f, mu)


@wp.func
def vol_law(model: int, j: wp.float64, kvol: wp.float64):
    """Volumetric potential U(J) and its first two derivatives.

    neo-Hookean: U = lambda/2 (ln J)^2 (kvol = Lame lambda); Ogden (Abaqus):
    U = (J - 1)^2 / D1 = K/2 (J - 1)^2 (kvol = K).
    """
    if model == MODEL_OGDEN:
        d = j - wp.float64(1.0)
        return wp.float64(0.5) * kvol * d * d, kvol * d, kvol
    lj = wp.log(j)
    return (
        wp.float64(0.5) * kvol * lj * lj,
        kvol * lj / j,
        kvol * (wp.float64(1.0) - lj) / (j * j),
    )


@wp.func
def vol_point_stress_tangent(f: wp.mat33d, u1: wp.float64, u2: wp.float64):
    """P and A of U(J) evaluated at a Gauss point (plain, fully integrated element)."""
    j = wp.determinant(f)
    finv = wp.inverse(f)
    p = u1 * j * wp.transpose(finv)
    a = mat99d()
    for i in range(3):
        for jj in range(3):
            for k in range(3):
                for ll in range(3):
                    a[3 * i + jj, 3 * k + ll] = (u2 * j * j + u1 * j) * finv[jj, i] * finv[ll, k] - u1 * j * finv[
                        jj, k
                    ] * finv[ll, i]
    return p, a
