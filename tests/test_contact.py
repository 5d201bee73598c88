"""Contact: exact tangent, patch test on matching meshes, separation, bad surfaces."""

import numpy as np
import pytest

from warpknee.fe.builder import build_problem
from warpknee.fe.contact import ContactOptions, ContactPair, ContactSet, ContactSurface, SurfaceError, check_surface
from warpknee.fe.linear import make_linear_solver
from warpknee.fe.newton import NewtonOptions, NewtonSolver
from warpknee.fe.problem import StaticProblem
from warpknee.geometry.generators import box_mesh
from warpknee.geometry.mesh import HexMesh
from warpknee.model import NeoHookean


def _stacked(lower_div, upper_div, gap=0.0, two_pass=True, augmentations=10):
    lo = box_mesh((2.0, 2.0, 1.0), lower_div)
    up = box_mesh((2.0, 2.0, 1.0), upper_div, origin=(0.0, 0.0, 1.0 + gap))
    mesh = HexMesh(np.vstack([lo.points, up.points]), np.vstack([lo.hexes, up.hexes + lo.n_nodes]))
    p = mesh.points
    n_lo = lo.n_nodes
    top_lo = np.flatnonzero(np.isclose(p[:n_lo, 2], 1.0))
    bot_up = n_lo + np.flatnonzero(np.isclose(up.points[:, 2], 1.0 + gap))
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(p[:, 2], 0.0), 2] = True
    fixed[np.isclose(p[:, 0], 0.0), 0] = True
    fixed[np.isclose(p[:, 1], 0.0), 1] = True
    top = np.isclose(p[:, 2], 2.0 + gap)
    fixed[top, 2] = True
    sa = ContactSurface("lower top", mesh.surface_from_nodes(top_lo), p, "cpu")
    sb = ContactSurface("upper bottom", mesh.surface_from_nodes(bot_up), p, "cpu")
    pair = ContactPair("blocks", sa, sb, ContactOptions(modulus=10.0, two_pass=two_pass,
                                                        max_augmentations=augmentations))  # fmt: skip
    layout = build_problem(mesh, [(NeoHookean(E=10.0, nu=0.3), mesh.element_sets["all"])], "cpu", fixed_mesh=fixed)
    prob = StaticProblem(layout.problem.solid, fixed, None, None, None, True, [ContactSet([pair])])
    solver = NewtonSolver(prob, make_linear_solver("direct"), NewtonOptions(rtol=1e-10))
    solver.upper = np.arange(mesh.n_nodes) >= n_lo
    return solver, pair, top, p


@pytest.mark.parametrize("two_pass", [False, True])
def test_patch_test_matching_meshes(two_pass):
    solver, pair, top, _ = _stacked((4, 4, 2), (4, 4, 2), two_pass=two_pass)
    target = solver.problem.zero_loads()
    target.displacement[top, 2] = -0.1
    solver.run_step("press", target, increments=2)
    load = -solver.last.internal[top, 2].sum()
    rep = pair.report()
    assert rep["force_N"][2] == pytest.approx(-load, rel=1e-6)  # the force on the lower block pushes down
    assert rep["area_mm2"] == pytest.approx(4.0)
    for _, pressure in pair.nodal_pressure().values():
        assert np.all(np.abs(pressure / (load / 4.0) - 1.0) < 0.01)
    assert pair.penetration() < 1e-3  # augmented to the gap tolerance


def test_separated_bodies_carry_exactly_zero():
    solver, pair, top, _ = _stacked((3, 3, 2), (4, 4, 2), gap=0.05)
    target = solver.problem.zero_loads()
    target.displacement[top, 2] = -0.02  # still 0.03 mm apart
    solver.run_step("approach", target)
    rep = pair.report()
    assert rep["force_N"] == [0.0, 0.0, 0.0] and rep["area_mm2"] == 0.0
    assert np.abs(solver.last.internal[top, 2]).max() < 1e-12  # round-off of the elastic blocks only


def test_contact_tangent_against_finite_differences():
    solver, pair, top, p = _stacked((3, 3, 2), (4, 4, 2))
    prob = solver.problem
    u = np.zeros((prob.n, 3))
    upper = solver.upper
    u[:, 2] = -0.02 * p[:, 2]
    u[upper, 2] -= 0.01
    u[upper, 2] += 0.004 * p[upper, 0] - 0.003 * p[upper, 1]  # tilt the upper block
    u[upper, 0] += 0.01 * p[upper, 1] * (p[upper, 0] - 1.0)  # and let it slide a little, inside the master
    loads = prob.zero_loads()
    prob.evaluate(u.copy(), loads, True)
    k = prob.matrix.to_scipy().toarray()
    nodes = np.concatenate([pair.a.nodes[:4], pair.b.nodes[:4]])
    h = 1e-7
    for node in nodes:
        for c in range(3):
            up, um = u.copy(), u.copy()
            up[node, c] += h
            um[node, c] -= h
            col = (prob.evaluate(up, loads, False).residual - prob.evaluate(um, loads, False).residual).ravel() / (
                2 * h
            )
            assert np.abs(col - k[:, 3 * node + c]).max() < 1e-6 * max(np.abs(col).max(), 1.0)


def test_quadratic_convergence_with_settled_active_set():
    solver, pair, top, _ = _stacked((3, 3, 2), (4, 4, 2), augmentations=0)
    target = solver.problem.zero_loads()
    target.displacement[top, 2] = -0.1
    stats = solver.run_step("press", target, increments=2)
    r = np.array(stats.increments[-1].residuals)
    r = r / r[0]
    ratios = [r[k + 1] / r[k] ** 2 for k in range(len(r) - 1) if r[k] < 1e-2 and r[k + 1] > 1e-12]
    assert ratios and max(ratios) < 100.0, r


def test_bad_surfaces_are_rejected():
    mesh = box_mesh((1.0, 1.0, 1.0), (2, 2, 2))
    top = mesh.surface_from_nodes(np.flatnonzero(np.isclose(mesh.points[:, 2], 1.0)))
    flipped = top.copy()
    flipped[0] = flipped[0][::-1]
    with pytest.raises(SurfaceError, match="opposite orientations"):
        check_surface("flipped", flipped, mesh.points)
    with pytest.raises(SurfaceError, match="non-manifold"):
        check_surface("fin", np.vstack([top, top[:1]]), mesh.points)
    degenerate = top.copy()
    degenerate[1] = [degenerate[1][0]] * 4
    with pytest.raises(SurfaceError, match="zero area"):
        check_surface("degenerate", degenerate, mesh.points)
    # a surface crossing itself: the top face plus a vertical sheet cutting through it
    pts = np.vstack([mesh.points, [[0.5, -0.5, 0.5], [0.5, 1.5, 0.5], [0.5, 1.5, 1.5], [0.5, -0.5, 1.5]]])
    n0 = mesh.n_nodes
    crossing = np.vstack([top, [[n0, n0 + 1, n0 + 2, n0 + 3]]])
    with pytest.raises(SurfaceError, match="self-intersecting"):
        ContactSurface("crossing", crossing, pts, "cpu")
