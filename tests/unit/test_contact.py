"""Contact: exact tangent, patch test on matching meshes, separation, bad surfaces."""

import numpy as np
import pytest
import warp as wp

from warpknee.fe.builder import build_problem
from warpknee.fe.contact import ContactOptions, ContactPair, ContactSet, ContactSurface, SurfaceError, check_surface
from warpknee.fe.contact_passes import MortarPass
from warpknee.fe.linear import make_linear_solver
from warpknee.fe.newton import NewtonOptions, NewtonSolver
from warpknee.fe.problem import StaticProblem
from warpknee.geometry.generators import box_mesh
from warpknee.geometry.mesh import HexMesh
from warpknee.model import NeoHookean


def _stacked(
    lower_div,
    upper_div,
    gap=0.0,
    two_pass=False,
    augmentations=10,
    formulation="mortar",
    smoothing=0.0,
    merge_boundary=False,
):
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
    opts = ContactOptions(
        modulus=10.0,
        two_pass=two_pass,
        max_augmentations=augmentations,
        formulation=formulation,
        smoothing=smoothing,
        merge_boundary=merge_boundary,
    )
    pair = ContactPair("blocks", sa, sb, opts)
    layout = build_problem(mesh, [(NeoHookean(E=10.0, nu=0.3), mesh.element_sets["all"])], "cpu", fixed_mesh=fixed)
    prob = StaticProblem(layout.problem.solid, fixed, None, None, None, True, [ContactSet([pair])])
    solver = NewtonSolver(prob, make_linear_solver("direct"), NewtonOptions(rtol=1e-10))
    solver.upper = np.arange(mesh.n_nodes) >= n_lo
    return solver, pair, top, p


@pytest.mark.parametrize(
    ("lower", "upper", "two_pass", "formulation", "tolerance", "smoothing", "merge"),
    [
        ((4, 4, 2), (4, 4, 2), False, "mortar", 1e-6, 0.0, False),
        ((4, 4, 2), (5, 5, 2), False, "mortar", 1e-6, 0.0, False),
        ((5, 5, 2), (7, 7, 2), False, "mortar", 1e-6, 0.0, False),
        ((5, 5, 2), (7, 7, 2), False, "mortar", 1e-6, 1e-3, False),
        ((5, 5, 2), (7, 7, 2), False, "mortar", 1e-6, 0.0, True),
        ((6, 6, 2), (4, 4, 2), True, "mortar", 1e-6, 0.0, False),
        ((4, 4, 2), (4, 4, 2), True, "node-to-surface", 1e-3, 0.0, False),
    ],
)
def test_contact_patch_test(lower, upper, two_pass, formulation, tolerance, smoothing, merge):
    """Stacked blocks, meshes matching or not, under uniform compression carry a uniform
    pressure. Mortar contact holds it to round-off on any pair of meshes; node-to-surface only
    on matching ones (non-matching: 2-4 % at the nodes, see docs/contact.md). A smoothed kink
    (pressure above its band everywhere here) and boundary nodes merged into their interior
    neighbours leave the answer as it is."""
    solver, pair, top, _ = _stacked(
        lower, upper, two_pass=two_pass, formulation=formulation, smoothing=smoothing, merge_boundary=merge
    )
    target = solver.problem.zero_loads()
    target.displacement[top, 2] = -0.1
    solver.run_step("press", target, increments=2)
    load = -solver.last.internal[top, 2].sum()
    rep = pair.report()
    assert rep["force_N"][2] == pytest.approx(-load, rel=1e-6)  # the force on the lower block pushes down
    assert rep["area_mm2"] == pytest.approx(4.0)
    for _, pressure in pair.nodal_pressure().values():
        assert np.all(np.abs(pressure / (load / 4.0) - 1.0) < tolerance)
    assert pair.penetration() < 1e-3  # augmented to the gap tolerance


def test_separated_bodies_carry_exactly_zero():
    solver, pair, top, _ = _stacked((3, 3, 2), (4, 4, 2), gap=0.05)
    target = solver.problem.zero_loads()
    target.displacement[top, 2] = -0.02  # still 0.03 mm apart
    solver.run_step("approach", target)
    rep = pair.report()
    assert rep["force_N"] == [0.0, 0.0, 0.0] and rep["area_mm2"] == 0.0
    assert np.abs(solver.last.internal[top, 2]).max() < 1e-12  # round-off of the elastic blocks only


@pytest.mark.parametrize("smoothing", [0.0, 0.03])
def test_node_to_surface_tangent_against_finite_differences(smoothing):
    """With smoothing 0.03 mm the points' z = lambda - eps g lie inside the rounded band."""
    solver, pair, top, p = _stacked((3, 3, 2), (4, 4, 2), formulation="node-to-surface", smoothing=smoothing)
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
    if smoothing:
        pts = pair.passes[0]
        z = -pts.eps * pts.gap.numpy()
        assert np.any(np.abs(z) < 0.5 * pts.band), "no point inside the rounded band"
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


@pytest.mark.parametrize("formulation", ["mortar", "node-to-surface"])
def test_a_residual_without_the_tangent_has_the_same_forces(formulation):
    """Line searches and finite-difference Jacobian products evaluate the residual without the
    contact tangent: the forces must be those of the full evaluation, bit for bit."""
    solver, pair, top, p = _stacked((3, 3, 2), (4, 4, 2), formulation=formulation)
    prob = solver.problem
    u = np.zeros((prob.n, 3))
    u[:, 2] = -0.02 * p[:, 2]
    u[solver.upper, 2] -= 0.01
    u[solver.upper, 0] += 0.01 * p[solver.upper, 1]
    loads = prob.zero_loads()
    with_tangent = prob.evaluate(u.copy(), loads, True).residual.copy()
    without = prob.evaluate(u.copy(), loads, False).residual
    assert np.abs(with_tangent).max() > 1e-3  # the bodies press on each other
    assert np.array_equal(with_tangent, without)
    if formulation == "mortar":
        with pytest.raises(RuntimeError, match="without them"):
            pair.passes[0].cells(want_tangent=True)


def test_a_perturbed_residual_reuses_the_last_search():
    """A finite-difference product perturbs the state by a hair: integrating the segments of the
    search made at the base state gives the residual of a fresh search, and a state the last
    search was not made at is searched again. (The upper block is slid off the lower one's
    grid lines: where edges coincide, slivers of overlap come and go with any perturbation,
    and the fresh search's residual jumps by 5e-6 of the contact forces, which a finite
    difference would divide by its 1e-5 mm step.)"""
    solver, pair, top, p = _stacked((3, 3, 2), (4, 4, 2))
    prob = solver.problem
    u = np.zeros((prob.n, 3))
    u[:, 2] = -0.02 * p[:, 2]
    u[solver.upper, 2] -= 0.01
    u[solver.upper, :2] += [0.013, 0.021]
    loads = prob.zero_loads()
    prob.evaluate(u, loads, True)
    z = np.random.default_rng(3).standard_normal(u.shape) * 1e-6
    reused = prob.evaluate(u + z, loads, False, searched_at=u).residual.copy()
    fresh = prob.evaluate(u + z, loads, False).residual
    assert np.abs(fresh).max() > 1e-3
    assert np.array_equal(reused, fresh)
    # the last search was at u + z now: a product about u searches again
    n = pair.passes[0].n_segments
    far = u.copy()
    far[solver.upper, 0] += 0.8  # slid off part of the lower block
    prob.evaluate(far, loads, False, searched_at=u)
    assert pair.passes[0].n_segments != n


def _segment_system(slave, master, overlap_tangent, multipliers, smoothing=0.0, reach=2.0):
    """Forces and tangent of one slave quad against one master quad as functions of the 24
    node coordinates (search ``reach`` mm)."""
    pts = np.vstack([slave, master])
    sl = ContactSurface("s", np.array([[0, 1, 2, 3]]), pts, "cpu")
    ms = ContactSurface("m", np.array([[4, 5, 6, 7]]), pts, "cpu")
    mp = MortarPass(sl, ms, 1.0, 10.0, 10.0, smoothing=smoothing, overlap_tangent=overlap_tangent)
    mp.multiplier.assign(np.asarray(multipliers, float))
    x_ref = wp.array(pts, dtype=wp.vec3d)

    def evaluate(u):
        d = wp.array(u.reshape(8, 3), dtype=wp.vec3d)
        sl.refit(x_ref, d)
        ms.refit(x_ref, d)
        mp.evaluate(x_ref, d, reach)
        conn, fe, ke = mp.cells()
        f, k = np.zeros(24), np.zeros((24, 24))
        dofs = (3 * conn[:, :, None] + np.arange(3)).reshape(len(conn), 24)
        blocks = ke.reshape(len(conn), 8, 8, 3, 3).transpose(0, 1, 3, 2, 4).reshape(len(conn), 24, 24)
        for q in range(len(conn)):
            np.add.at(f, dofs[q], fe[q].ravel())
            k[np.ix_(dofs[q], dofs[q])] += blocks[q]
        return f, k

    return evaluate, mp


@pytest.mark.parametrize("smoothing", [0.0, 0.03])
def test_mortar_segment_tangent_against_finite_differences(smoothing):
    """A tilted slave quad inside one master triangle (so the overlap polygons are the slave's
    own triangles and move with it): forces and the exact tangent of all its segments against
    central differences. Where overlaps move across master edges, the tangent leaves out the
    polygons' motion; Newton still converges fast (the tests below). With smoothing 0.03 mm
    (a band of 30 MPa) every point's z = lambda - eps g (about 10 MPa) is on the rounded part."""
    rng = np.random.default_rng(0)
    slave = np.array([[0.45, 0.1, 0], [0.55, 0.1, 0], [0.55, 0.2, 0], [0.45, 0.2, 0]], float)
    master = np.array([[0, 0, 0.01], [0, 1, 0.01], [1, 1, 0.01], [1, 0, 0.01]], float)  # outward: -z
    pts = np.vstack([slave, master]) + rng.normal(scale=0.002, size=(8, 3))
    evaluate, mp = _segment_system(pts[:4], pts[4:], False, [0.3, 0.1, 0.2, 0.25], smoothing=smoothing, reach=0.5)

    u = np.zeros(24)
    u[2:12:3] = 0.02  # the slave nodes 0.01 mm into the master
    _, k = evaluate(u)
    assert mp.n_segments == 4 and np.abs(k).max() > 1.0
    h = 1e-6
    fd = np.stack([(evaluate(u + h * e)[0] - evaluate(u - h * e)[0]) / (2 * h) for e in np.eye(24)], axis=1)
    assert np.abs(fd - k).max() < 1e-8 * np.abs(k).max()
    assert np.allclose(k, k.T, atol=1e-12)


def test_overlap_tangent_includes_the_overlaps_motion():
    """A slave quad across the four triangles of a warped master quad (its overlaps move over
    the master's edges as the nodes move): the analytic blocks miss that motion, the forward
    differences of each segment's forces (``overlap_tangent``) do not. Both are checked against
    central differences of the total forces."""
    rng = np.random.default_rng(4)
    slave = np.array([[0.2, 0.25, 0], [0.75, 0.2, 0], [0.8, 0.7, 0], [0.25, 0.8, 0]], float)
    master = np.array([[0, 0, 0.01], [0, 1, 0.03], [1, 1, -0.02], [1, 0, 0.015]], float)  # warped, outward -z
    slave = slave + rng.normal(scale=0.01, size=(4, 3))
    u = np.zeros(24)
    u[2:12:3] = 0.05  # the slave pressed into the master
    errors = {}
    for overlap in (False, True):
        evaluate, mp = _segment_system(slave, master, overlap, [0.3, 0.1, 0.2, 0.25])
        _, k = evaluate(u)
        assert mp.n_segments > 4  # the slave's triangles overlap several master triangles
        h = 1e-6
        fd = np.stack([(evaluate(u + h * e)[0] - evaluate(u - h * e)[0]) / (2 * h) for e in np.eye(24)], axis=1)
        errors[overlap] = np.abs(fd - k).max() / np.abs(fd).max()
    assert errors[True] < 1e-5, errors
    assert errors[False] > 100 * errors[True], errors  # the analytic blocks hold the overlaps fixed


@pytest.mark.parametrize(("formulation", "smoothing"), [("mortar", 0.0), ("node-to-surface", 0.0), ("mortar", 0.01)])
def test_quadratic_convergence_with_settled_active_set(formulation, smoothing):
    solver, pair, top, _ = _stacked((3, 3, 2), (4, 4, 2), augmentations=0, formulation=formulation, smoothing=smoothing)
    target = solver.problem.zero_loads()
    target.displacement[top, 2] = -0.1
    stats = solver.run_step("press", target, increments=2)
    r = np.array(stats.increments[-1].residuals)
    r = r / r[0]
    # the ratios from where the residual is below 5 % of the first to before round-off: the
    # ordering of the direct solver moves the round-off, and a run can go 2.3e-2, 1.4e-6, 8.7e-13
    ratios = [r[k + 1] / r[k] ** 2 for k in range(len(r) - 1) if r[k] < 5e-2 and r[k + 1] > 1e-12]
    assert ratios and max(ratios) < 100.0, r


def test_boundary_merge_on_a_grid():
    """A 3 x 3 grid of quads (16 nodes, 4 interior): an edge node takes the mean of its two
    interior neighbours' multipliers, a corner node its one's; the gathered constraints hold all
    the nodes' sums (nothing is lost) and only the interior nodes are constraints."""
    from warpknee.fe.contact_passes import boundary_merge

    ids = np.arange(16).reshape(4, 4)
    quads = np.array([[ids[i, j], ids[i + 1, j], ids[i + 1, j + 1], ids[i, j + 1]] for i in range(3) for j in range(3)])
    gather, scatter = boundary_merge(quads, 16, True)
    interior = [5, 6, 9, 10]
    lam = np.zeros(16)
    lam[interior] = [1.0, 2.0, 3.0, 4.0]
    out = scatter @ lam
    assert out[0] == 1.0 and out[15] == 4.0 and out[1] == 1.5 and out[4] == 2.0  # corners, edges
    assert np.allclose(out[interior], lam[interior])
    sums = np.random.default_rng(1).random(16)
    assert (gather @ sums).sum() == pytest.approx(sums.sum())
    assert set(np.flatnonzero(np.asarray(gather.sum(axis=1)).ravel())) == set(interior)
    g0, s0 = boundary_merge(quads, 16, False)
    assert (g0 != sp_identity(16)).nnz == 0 and (s0 != sp_identity(16)).nnz == 0


def sp_identity(n):
    import scipy.sparse as sp

    return sp.identity(n, format="csr")


def test_smoothed_pressure_is_continuous_with_its_slope():
    """The rounded ramp: h and h' against the closed form, continuous at both ends of the band
    and the plain ramp outside it (and for width 0)."""
    from warpknee.kernels.contact import smoothed_pressure

    @wp.kernel
    def ramp(
        z: wp.array(dtype=wp.float64), width: wp.float64, h: wp.array(dtype=wp.float64), dh: wp.array(dtype=wp.float64)
    ):
        i = wp.tid()
        a, b = smoothed_pressure(z[i], width)
        h[i] = a
        dh[i] = b

    def run(zs, width):
        z = wp.array(zs, dtype=wp.float64)
        h, dh = wp.zeros(len(zs), dtype=wp.float64), wp.zeros(len(zs), dtype=wp.float64)
        wp.launch(ramp, dim=len(zs), inputs=[z, float(width), h, dh])
        return h.numpy(), dh.numpy()

    w = 2.0
    z = np.array([-3.0, -1.0 - 1e-12, -1.0 + 1e-12, -0.5, 0.0, 0.5, 1.0 - 1e-12, 1.0 + 1e-12, 4.0])
    h, dh = run(z, w)
    inside = np.abs(z) < 1.0
    expect = np.where(inside, (z + 1.0) ** 2 / (2 * w), np.maximum(z, 0.0))
    slope = np.where(inside, (z + 1.0) / w, (z > 0).astype(float))
    assert np.allclose(h, expect, atol=1e-11) and np.allclose(dh, slope, atol=1e-11)
    h0, dh0 = run(np.array([-1.0, 0.0, 2.0]), 0.0)
    assert np.array_equal(h0, [0.0, 0.0, 2.0]) and np.array_equal(dh0, [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="smoothing"):
        ContactOptions(smoothing=-0.1)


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
    pts = np.vstack([mesh.points, [[0.6, -0.5, 0.5], [0.6, 1.5, 0.5], [0.6, 1.5, 1.5], [0.6, -0.5, 1.5]]])
    n0 = mesh.n_nodes
    crossing = np.vstack([top, [[n0, n0 + 1, n0 + 2, n0 + 3]]])
    with pytest.raises(SurfaceError, match="self-intersecting"):
        ContactSurface("crossing", crossing, pts, "cpu")


def _sphere_on_block(mesh: HexMesh, size_z: float, radius: float, cap: float, m: int, e_mod: float, nu: float):
    """A rigid spherical cap (over [0, cap]^2, m x m quads) above the block's top z = size_z,
    on a rigid body; the block's base is clamped and x = 0, y = 0 are symmetry planes."""
    from warpknee.model.bodies import RigidBody
    from warpknee.model.ligaments import BodyPoint

    size = size_z
    g = np.linspace(0.0, 1.0, m + 1) ** 1.5 * cap
    gx, gy = np.meshgrid(g, g, indexing="ij")
    cap_pts = np.stack([gx.ravel(), gy.ravel(), (size + radius - np.sqrt(radius**2 - gx**2 - gy**2)).ravel()], axis=1)
    idx = np.arange((m + 1) ** 2).reshape(m + 1, m + 1)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 4)
    points = [BodyPoint("ball", tuple(c)) for c in cap_pts]
    p = mesh.points
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(p[:, 0], 0.0), 0] = True
    fixed[np.isclose(p[:, 1], 0.0), 1] = True
    fixed[np.isclose(p[:, 2], 0.0)] = True
    ball = RigidBody("ball", (0.0, 0.0, size + radius))
    probe = build_problem(mesh, [], "cpu", bodies=[ball], points=points)  # node numbering of the points
    cap_quads = np.array([[probe.point_nodes[points[i]] for i in qd] for qd in quads])
    x = probe.rigid.x_ref[cap_quads]
    if np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 1])[:, 2].mean() > 0:
        cap_quads = cap_quads[:, ::-1]  # outward of the ball is downwards
    top = mesh.surface_from_nodes(np.flatnonzero(np.isclose(p[:, 2], size)))
    opts = ContactOptions(modulus=e_mod)
    layout = build_problem(
        mesh,
        [(NeoHookean(E=e_mod, nu=nu), mesh.element_sets["all"])],
        "cpu",
        fixed_mesh=fixed,
        bodies=[ball],
        points=points,
        body_fixed={"ball": ([0, 1, 2], [0, 1, 2])},
        contact=[("indent", ("block top", top), ("ball", cap_quads), opts)],
    )
    pair = layout.problem.contact.pairs[0]
    solver = NewtonSolver(layout.problem, make_linear_solver("direct"), NewtonOptions(rtol=1e-9))
    return layout, pair, solver


def _hertz(n: int, depths):
    """A rigid sphere (R = 10 mm) pressed into an elastic block (quarter model, graded mesh)."""
    radius, size, e_mod, nu = 10.0, 8.0, 10.0, 0.3
    base = box_mesh((1.0, 1.0, 1.0), (n, n, n))
    q = base.points
    pts = np.stack([size * q[:, 0] ** 2.5, size * q[:, 1] ** 2.5, size * (1 - (1 - q[:, 2]) ** 2)], axis=1)
    mesh = HexMesh(pts, base.hexes)
    p = mesh.points
    layout, pair, solver = _sphere_on_block(mesh, size, radius, 1.5, 2 * n, e_mod, nu)
    e_star = e_mod / (1 - nu**2)
    out = []
    for d in depths:
        target = layout.problem.zero_loads()
        target.displacement[layout.translation_node("ball"), 2] = -d
        solver.run_step(f"indent {d}", target, increments=2)
        force = -4.0 * pair.report()["force_N"][2]  # quarter model
        nodes, pressure = pair.nodal_pressure()["block top"]
        # peak pressure from the Hertzian shape p^2 = p0^2 (1 - r^2/a^2) fitted to the central
        # nodes (a single lumped nodal value at the axis is the least accurate one)
        r2 = (p[nodes, :2] ** 2).sum(axis=1)
        on = pressure > 0.05 * pressure.max()  # mortar forces spread a little past the contact edge
        sel = on & (r2 < 0.7 * r2[on].max())
        slope, intercept = np.polyfit(r2[sel], pressure[sel] ** 2, 1)
        peak = float(np.sqrt(intercept))
        out.append((d, force, peak, 4.0 / 3.0 * e_star * np.sqrt(radius) * d**1.5, np.sqrt(radius * d)))
    return out


def test_hertz_rigid_sphere_on_elastic_block():
    """Force-approach and peak pressure against Hertz; the contact radius implied by the force and
    peak pressure (a = sqrt(3 F / (2 pi p0)), Hertz's own relation) against sqrt(R d).

    Measured (mortar, n = 12, E 10 MPa, nu 0.3, R 10 mm): F/F_Hertz = 1.008 and 1.048 at 0.01
    and 0.02 mm, contact radius 1.002 and 1.009 of Hertz's; with n = 16, 0.973 and 1.040. The
    block is 8 mm deep on a clamped base, which stiffens it by a few per cent against the
    half-space of the theory.
    """
    for d, force, peak, f_hertz, a_hertz in _hertz(12, (0.01, 0.02)):
        assert force == pytest.approx(f_hertz, rel=0.05), d
        p_hertz = 3 * f_hertz / (2 * np.pi * a_hertz**2)
        assert peak == pytest.approx(p_hertz, rel=0.07), d
        assert np.sqrt(3 * force / (2 * np.pi * peak)) == pytest.approx(a_hertz, rel=0.05), d


@pytest.mark.parametrize(("two_pass", "tolerance"), [(True, 1e-4), (False, 2e-3)])
def test_two_deformable_cylinders_give_a_symmetric_answer(two_pass, tolerance):
    """Two identical half-cylinders (R = 5 mm) pressed together: a mirror-symmetric state, to
    within ``tolerance`` of the 0.1 mm approach. Two passes are symmetric but for how the
    overlap polygons are fanned into triangles (their rule is exact for polynomials, not at the
    kink of the pressure at the contact edge)."""
    radius, half_width, height, n = 5.0, 2.0, 2.0, 6
    base = box_mesh((2 * half_width, 1.0, height), (2 * n, 1, n), origin=(-half_width, 0.0, 0.0))
    q = base.points.copy()
    # curve the top: z_top(x) = height - (R - sqrt(R^2 - x^2)), scaled through the depth
    drop = radius - np.sqrt(radius**2 - q[:, 0] ** 2)
    q[:, 2] = q[:, 2] * (height - drop) / height
    mirrored = q * [1.0, 1.0, -1.0] + [0.0, 0.0, 2 * height]
    # mirroring turns elements inside out: swap the bottom and top node quadruples
    upper_hexes = base.hexes[:, [4, 5, 6, 7, 0, 1, 2, 3]] + len(q)
    mesh = HexMesh(np.vstack([q, mirrored]), np.vstack([base.hexes, upper_hexes]))
    p = mesh.points
    n_lo = len(q)
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[:, 1] = True  # plane strain
    bottom, top = np.isclose(p[:, 2], 0.0), np.isclose(p[:, 2], 2 * height)
    fixed[bottom] = True
    fixed[top] = True
    lo_top = np.flatnonzero(np.isclose(q[:, 2], height - drop))
    up_bottom = n_lo + lo_top
    fa = mesh.surface_from_nodes(lo_top)
    fb = mesh.surface_from_nodes(up_bottom)
    layout = build_problem(
        mesh,
        [(NeoHookean(E=10.0, nu=0.3), mesh.element_sets["all"])],
        "cpu",
        fixed_mesh=fixed,
        contact=[("cyl", ("lower", fa), ("upper", fb), ContactOptions(modulus=10.0, two_pass=two_pass))],
    )
    solver = NewtonSolver(layout.problem, make_linear_solver("direct"), NewtonOptions(rtol=1e-10))
    target = layout.problem.zero_loads()
    target.displacement[top, 2] = -0.1
    target.displacement[bottom, 2] = 0.1
    solver.run_step("press", target, increments=3)
    u = solver.u
    assert u[n_lo:, 0] == pytest.approx(u[:n_lo, 0], abs=0.1 * tolerance)  # mirror image
    assert u[n_lo:, 2] == pytest.approx(-u[:n_lo, 2], abs=0.1 * tolerance)
    pair = layout.problem.contact.pairs[0]
    (_, p_lo), (_, p_up) = pair.nodal_pressure().values()
    assert p_lo == pytest.approx(p_up, rel=100 * tolerance, abs=tolerance * p_lo.max())
    assert pair.report()["area_mm2"] > 0


def test_sphere_on_thin_bonded_layer():
    """A rigid sphere (R = 50 mm) on a bonded 0.5 mm layer (nu = 0.3).

    As the contact radius a = sqrt(2 R d) grows past the thickness, the force approaches the
    thin-layer (Winkler) limit of the asymptotic layer solutions (Jaffar 1989),
    F = pi R E_oed d^2 / h with the confined modulus E_oed = E (1 - nu) / ((1 + nu)(1 - 2 nu)),
    and stays above the half-space (Hertz) force. Measured F / F_thin: 0.886, 0.902, 0.985,
    0.970, 1.005 at d = 0.005 ... 0.04 mm (a / h = 1.4 ... 4). Because F approaches the thin-layer
    limit from below, the log-log slope (2.06 over 0.01-0.04 mm) slightly exceeds that limit's 2.
    """
    radius, h, e_mod, nu, side = 50.0, 0.5, 10.0, 0.3, 5.0
    base = box_mesh((side, side, h), (20, 20, 3))
    layout, pair, solver = _sphere_on_block(base, h, radius, 3.5, 24, e_mod, nu)
    e_oed = e_mod * (1 - nu) / ((1 + nu) * (1 - 2 * nu))
    e_star = e_mod / (1 - nu**2)
    depths, forces = [0.01, 0.02, 0.04], []
    for d in depths:
        target = layout.problem.zero_loads()
        target.displacement[layout.translation_node("ball"), 2] = -d
        solver.run_step(f"indent {d}", target, increments=2)
        forces.append(-4.0 * pair.report()["force_N"][2])
    for d, f in zip(depths, forces, strict=True):
        assert f > 4.0 / 3.0 * e_star * np.sqrt(radius) * d**1.5  # stiffer than the half-space
        if np.sqrt(2 * radius * d) / h >= 2.8:
            assert f == pytest.approx(np.pi * radius * e_oed * d**2 / h, rel=0.10)
    slope = np.log(forces[-1] / forces[0]) / np.log(depths[-1] / depths[0])
    assert 1.5 < slope < 2.2


def test_augmenting_only_at_the_step_end_reaches_the_same_state():
    """Augmented-Lagrangian rounds after the last increment only: the same force to within what
    the gap tolerance allows, the tolerance met, with fewer Newton iterations."""
    out = {}
    for each in (True, False):
        solver, pair, top, _ = _stacked((4, 4, 2), (5, 5, 2))
        solver.options.augment_each_increment = each
        target = solver.problem.zero_loads()
        target.displacement[top, 2] = -0.1
        stats = solver.run_step("press", target, increments=4)
        out[each] = (solver.last.internal[top, 2].sum(), stats.newton_iterations, pair.penetration())
    # both states meet the gap tolerance (1e-3 mm of a 0.1 mm squeeze); they differ by as much
    assert out[False][0] == pytest.approx(out[True][0], rel=1e-3)
    assert out[False][2] < 1e-3 and out[False][1] < out[True][1], out
