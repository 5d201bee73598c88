"""Fibril networks: the law, point stresses against hand computations, tangents, blocks."""

import numpy as np
import pytest
import warp as wp
from closed_forms import uniaxial
from helpers import UNIT_CUBE
from warpknee.kernels import fibrils as kf

from warpknee.fe.builder import build_problem
from warpknee.fe.linear import make_linear_solver
from warpknee.fe.newton import NewtonOptions, NewtonSolver
from warpknee.fe.solid import reference_gradients
from warpknee.geometry.generators import box_mesh
from warpknee.model import NeoHookean
from warpknee.model.fibrils import TYPE_I, TYPE_II, HexFibrils, Membranes

EL, ET = 400.0, 0.03


@wp.kernel
def _point(
    fs: wp.array(dtype=wp.mat33d),
    kind: int,
    n: wp.vec3d,
    phi: wp.float64,
    out: wp.array(dtype=wp.mat33d),
    tang: wp.array3d(dtype=wp.float64),
):
    i = wp.tid()
    p, a, e = kf.fibril_point(kind, fs[i], n, phi, wp.float64(400.0), wp.float64(0.03))
    out[i] = p
    for r in range(9):
        for c in range(9):
            tang[i, r, c] = a[r, c]


def _p_and_a(fs, kind, n=(1.0, 0.0, 0.0), phi=0.15):
    fs = np.asarray(fs, dtype=float).reshape(-1, 3, 3)
    out = wp.zeros(len(fs), dtype=wp.mat33d)
    tang = wp.zeros((len(fs), 9, 9), dtype=wp.float64)
    wp.launch(_point, dim=len(fs), inputs=[wp.array(fs, dtype=wp.mat33d), kind, wp.vec3d(*n), phi, out, tang])
    return out.numpy(), tang.numpy()


def test_law_values_and_smoothness():
    e = np.array([-0.1, 0.0, 0.01, 0.03, 0.05])
    expected = np.array([0.0, 0.0, EL * 0.01**2 / 0.06, EL * 0.015, EL * 0.035])
    assert TYPE_I.stress(e) == pytest.approx(expected)
    assert TYPE_II.modulus == pytest.approx(0.7 * TYPE_I.modulus)


@pytest.mark.parametrize("angle", [0.0, 30.0, 75.0])
def test_fixed_family_off_axis_matches_hand_computation(angle, rng):
    n = np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle)), 0.0])
    f = np.diag([1.12, 0.96, 0.98]) + 0.02 * rng.standard_normal((3, 3))
    p, _ = _p_and_a(f, 0, n)
    e = 0.5 * (n @ f.T @ f @ n - 1)
    expected = f @ (0.15 * TYPE_I.stress(e) * np.outer(n, n))
    assert p[0] == pytest.approx(expected, rel=1e-12, abs=1e-14)


def test_fixed_family_carries_nothing_in_compression():
    p, a = _p_and_a(np.diag([0.9, 1.05, 1.05]), 0)
    assert np.all(p == 0.0) and np.all(a == 0.0)


@pytest.mark.parametrize("state", ["biaxial", "shear"])
def test_principal_network_matches_hand_computation(state):
    f = np.diag([1.08, 1.04, 0.9]) if state == "biaxial" else np.array([[1.0, 0.2, 0.0], [0.0, 1.0, 0.0], [0, 0, 1.0]])
    p, _ = _p_and_a(f, 1)
    c = f.T @ f
    lam, vec = np.linalg.eigh(c)
    s = sum(0.15 / 3 * TYPE_I.stress(0.5 * (lam[a] - 1)) * np.outer(vec[:, a], vec[:, a]) for a in range(3))
    assert p[0] == pytest.approx(f @ s, rel=1e-10, abs=1e-13)


@pytest.mark.parametrize("kind", [0, 1])
def test_point_tangent_against_autodiff(kind, rng):
    fs = np.eye(3) + 0.06 * rng.standard_normal((12, 3, 3)) + np.diag([0.05, 0.02, -0.03])
    n = (0.6, 0.8, 0.0)
    _, a_hand = _p_and_a(fs, kind, n)
    f_arr = wp.array(fs, dtype=wp.mat33d, requires_grad=True)
    a_auto = np.zeros_like(a_hand)
    for r in range(9):
        f_arr.grad.zero_()
        out = wp.zeros(len(fs), dtype=wp.mat33d, requires_grad=True)
        tang = wp.zeros((len(fs), 9, 9), dtype=wp.float64)
        tape = wp.Tape()
        with tape:
            wp.launch(_point, dim=len(fs), inputs=[f_arr, kind, wp.vec3d(*n), 0.15, out, tang])
        seed = np.zeros((len(fs), 3, 3))
        seed[:, r // 3, r % 3] = 1.0
        tape.backward(grads={out: wp.array(seed, dtype=wp.mat33d)})
        a_auto[:, r, :] = f_arr.grad.numpy().reshape(len(fs), 9)
    assert np.abs(a_auto - a_hand).max() <= 1e-9 * np.abs(a_hand).max()


def _local(kernel, conn, x, u, kind, direction, scale, k):
    m = 1
    fe = wp.zeros((m, k), dtype=wp.vec3d)
    ke = wp.zeros((m, k * k), dtype=wp.mat33d)
    strain = wp.zeros(m, dtype=wp.float64)
    conn_dev, x_dev = wp.array(conn, dtype=wp.int32), wp.array(x, dtype=wp.vec3d)
    # hexahedra read their reference gradients; membranes (quads) their reference points
    reference = list(reference_gradients(conn_dev, x_dev)) if kernel is kf.hex_fibrils else [x_dev]
    inputs = [
        conn_dev,
        *reference,
        wp.array(u, dtype=wp.vec3d),
        wp.array([kind], dtype=wp.int32),
        wp.array([direction], dtype=wp.vec3d),
        wp.array([scale], dtype=wp.float64),
        wp.array([EL], dtype=wp.float64),
        wp.array([ET], dtype=wp.float64),
        1,
        fe,
        ke,
        strain,
    ]
    wp.launch(kernel, dim=1, inputs=inputs)
    kk = ke.numpy()[0].reshape(k, k, 3, 3).transpose(0, 2, 1, 3).reshape(3 * k, 3 * k)
    return fe.numpy()[0].reshape(3 * k), kk


def _fd(kernel, conn, x, u, kind, direction, scale, k, h=1e-7):
    k_fd = np.zeros((3 * k, 3 * k))
    for j in range(3 * k):
        up, um = u.reshape(-1).copy(), u.reshape(-1).copy()
        up[j] += h
        um[j] -= h
        fp, _ = _local(kernel, conn, x, up.reshape(k, 3), kind, direction, scale, k)
        fm, _ = _local(kernel, conn, x, um.reshape(k, 3), kind, direction, scale, k)
        k_fd[:, j] = (fp - fm) / (2 * h)
    return k_fd


@pytest.mark.parametrize("kind", [0, 1])
@pytest.mark.parametrize("state", ["random", "uniaxial"])
def test_hex_fibril_tangent_against_finite_differences(kind, state, rng):
    x = UNIT_CUBE + 0.05 * rng.standard_normal((8, 3))
    if state == "random":
        u = 0.06 * rng.standard_normal((8, 3)) + x @ np.diag([0.04, 0.03, -0.02])
    else:  # coincident principal strains (two equal lateral stretches)
        x = UNIT_CUBE
        u = x @ np.diag([0.08, 0.02, 0.02])
    conn = np.arange(8, dtype=np.int32).reshape(1, 8)
    _, k = _local(kf.hex_fibrils, conn, x, u, kind, (0.6, 0.8, 0.0), 0.15, 8)
    k_fd = _fd(kf.hex_fibrils, conn, x, u, kind, (0.6, 0.8, 0.0), 0.15, 8)
    assert np.abs(k - k_fd).max() <= 1e-6 * np.abs(k).max()
    assert np.abs(k - k.T).max() <= 1e-12 * np.abs(k).max()


QUAD = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])


@pytest.mark.parametrize("kind", [0, 1])
@pytest.mark.parametrize("state", ["random", "equibiaxial"])
def test_membrane_tangent_against_finite_differences(kind, state, rng):
    x = QUAD + 0.05 * rng.standard_normal((4, 3))
    if state == "random":
        u = 0.05 * rng.standard_normal((4, 3)) + x @ np.diag([0.05, 0.04, 0.0])
    else:  # equal principal in-plane strains: the divided difference takes its limit
        x = QUAD
        u = x @ np.diag([0.05, 0.05, 0.0])
    conn = np.arange(4, dtype=np.int32).reshape(1, 4)
    _, k = _local(kf.quad_membranes, conn, x, u, kind, (0.6, 0.8, 0.0), 0.3, 4)
    k_fd = _fd(kf.quad_membranes, conn, x, u, kind, (0.6, 0.8, 0.0), 0.3, 4)
    assert np.abs(k - k_fd).max() <= 1e-6 * np.abs(k).max()


def _block_solver(mesh, fibrils=None, membranes=None, confined_axes=()):
    p = mesh.points
    size = p.max(axis=0)
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    for ax in range(3):
        fixed[np.isclose(p[:, ax], 0.0), ax] = True
    for ax in confined_axes:
        fixed[np.isclose(p[:, ax], size[ax]), ax] = True
    right = np.isclose(p[:, 0], size[0])
    fixed[right, 0] = True
    mat = NeoHookean(E=10.0, nu=0.45)
    layout = build_problem(
        mesh, [(mat, mesh.element_sets["all"])], "cpu", fixed_mesh=fixed, fibrils=fibrils, membranes=membranes
    )
    solver = NewtonSolver(layout.problem, make_linear_solver("direct"), NewtonOptions(rtol=1e-11))
    return solver, right, mat


@pytest.mark.parametrize("stretch", [1.05, 1.15, 0.9])
def test_block_along_fixed_family_gives_matrix_plus_fibrils(stretch):
    mesh = box_mesh((2.0, 1.0, 1.0), (2, 2, 2), distortion=0.2, seed=4)
    fam = HexFibrils("x", mesh.element_sets["all"], "fixed", 0.14, TYPE_I, directions=(1.0, 0.0, 0.0))
    solver, right, mat = _block_solver(mesh, fibrils=[fam])
    target = solver.problem.zero_loads()
    target.displacement[right, 0] = 2.0 * (stretch - 1.0)
    solver.run_step("stretch", target, increments=3)
    force = solver.last.internal[right, 0].sum()
    lateral, s_axial = uniaxial(mat, stretch)
    e = 0.5 * (stretch**2 - 1.0)
    # nominal stress: matrix + phi * sigma_f * lambda (P = F S with S_f = phi sigma_f N N)
    expected = (s_axial * lateral**2 + 0.14 * float(TYPE_I.stress(e)) * stretch) * 1.0 * 1.0
    assert force == pytest.approx(expected, rel=1e-8)
    if stretch < 1:  # compressed along the fibrils: exactly the matrix alone
        assert force == pytest.approx(s_axial * lateral**2, rel=1e-10)


@pytest.mark.parametrize("kind", ["fixed", "uniform"])
@pytest.mark.parametrize("where", ["mid-plane", "faces"])
def test_membrane_in_block_matches_closed_form(kind, where):
    """Membranes on the mid-plane (or on both z faces, so nothing bends) of a block in uniaxial
    x-stretch add t W sigma lambda each."""
    from warpknee.deck.fibrils import faces_in_node_set

    mesh = box_mesh((2.0, 1.0, 1.0), (4, 2, 2))
    planes = [0.5] if where == "mid-plane" else [0.0, 1.0]
    quads = np.concatenate([faces_in_node_set(mesh, np.flatnonzero(np.isclose(mesh.points[:, 2], z))) for z in planes])
    t = 0.2
    mem = Membranes("mid", quads, kind, t, TYPE_I, directions=(1.0, 0.0, 0.0) if kind == "fixed" else None)
    solver, right, mat = _block_solver(mesh, membranes=[mem])
    stretch = 1.1
    target = solver.problem.zero_loads()
    target.displacement[right, 0] = 2.0 * (stretch - 1.0)
    solver.run_step("stretch", target, increments=2)
    force = solver.last.internal[right, 0].sum()
    lateral, s_axial = uniaxial(mat, stretch)
    share = 1.0 if kind == "fixed" else 0.5  # uniform: half the thickness along each principal direction
    fibrils = share * t * 1.0 * float(TYPE_I.stress(0.5 * (stretch**2 - 1))) * stretch
    expected = s_axial * lateral**2 + len(planes) * fibrils
    assert force == pytest.approx(expected, rel=1e-8)


def test_newton_stays_quadratic_as_fibrils_switch():
    """Shear plus compression: fibrils go slack and taut during the iterations."""
    mesh = box_mesh((1.0, 1.0, 1.0), (3, 3, 3), distortion=0.15, seed=2)
    p = mesh.points
    fams = [
        HexFibrils("net", mesh.element_sets["all"], "principal", 0.18, TYPE_II),
        HexFibrils("x", mesh.element_sets["all"], "fixed", 0.14, TYPE_I, directions=(1.0, 0.0, 0.0)),
    ]
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    bottom, top = np.isclose(p[:, 2], 0.0), np.isclose(p[:, 2], 1.0)
    fixed[bottom] = True
    fixed[top] = True
    layout = build_problem(
        mesh, [(NeoHookean(E=10.0, nu=0.45), mesh.element_sets["all"])], "cpu", fixed_mesh=fixed, fibrils=fams
    )
    solver = NewtonSolver(layout.problem, make_linear_solver("direct"), NewtonOptions(rtol=1e-12))
    target = layout.problem.zero_loads()
    target.displacement[top] = [0.2, 0.05, -0.1]
    stats = solver.run_step("shear", target)
    assert stats.cutbacks == 0
    r = np.array(stats.increments[-1].residuals)
    r = r / r[0]
    ratios = [r[k + 1] / r[k] ** 2 for k in range(len(r) - 1) if r[k] < 1e-1 and r[k + 1] > 1e-13]
    assert ratios and max(ratios) < 50.0, r
