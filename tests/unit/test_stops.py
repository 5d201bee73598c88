"""Rigid plane stops (the tibial spines' law) against closed forms and finite differences."""

import numpy as np
import pytest
import warp as wp

from warpknee.fe.builder import build_problem
from warpknee.fe.linear import make_linear_solver
from warpknee.fe.newton import NewtonOptions, NewtonSolver
from warpknee.fe.stops import StopSet
from warpknee.geometry.mesh import HexMesh
from warpknee.model.bodies import RigidBody
from warpknee.model.ligaments import BodyPoint, LigamentBundle
from warpknee.model.stops import PlaneStop

EMPTY = HexMesh(np.zeros((0, 3)), np.zeros((0, 8), dtype=np.int32))
K, D_T = 1000.0, 0.2  # N/mm, mm


def _stop(centre=(0.0, 2.5, 0.0), normal=(0.0, 1.0, 0.0), offset=0.0, radius=2.0, body="weight"):
    return PlaneStop("stop", BodyPoint(body, centre), radius, normal, offset, K, D_T)


def _solver(layout):
    return NewtonSolver(layout.problem, make_linear_solver("direct"), NewtonOptions(rtol=1e-12, max_iterations=40))


def test_body_pressed_onto_a_stop_matches_closed_form():
    """A body on a 1 N/mm grounded spring, 0.5 mm clear of a stop, pushed onto it by 300 N:
    u (1 N/mm) + k (d - d_t / 2) = 300 N with |u| = 0.5 + d in the linear range."""
    bodies = [RigidBody("ground", (0.0, 0.0, 0.0)), RigidBody("weight", (0.0, 2.5, 0.0))]
    layout = build_problem(
        EMPTY,
        [],
        "cpu",
        bodies=bodies,
        stops=[_stop()],
        body_fixed={"ground": ([0, 1, 2], [0, 1, 2]), "weight": ([0, 2], [0, 1, 2])},
        body_springs={"weight": (1.0, 0.0)},
    )
    solver = _solver(layout)
    target = layout.problem.zero_loads()
    target.force[layout.translation_node("weight"), 1] = -300.0
    stats = solver.run_step("press", target, increments=3)
    d = (300.0 - 0.5 + K * D_T / 2) / (1.0 + K)
    assert solver.u[layout.translation_node("weight"), 1] == pytest.approx(-(0.5 + d), rel=1e-10)
    rep = layout.stops.report()["stop"]
    assert rep["gap_mm"] == pytest.approx(-d, rel=1e-10)
    assert rep["force_N"] == pytest.approx(K * (d - D_T / 2), rel=1e-10)
    # quadratic convergence where the stop engages (the first increment; past it the law is linear)
    r = np.array(max(stats.increments, key=lambda inc: len(inc.residuals)).residuals)
    r = r / r[0]
    ratios = [r[k + 1] / r[k] ** 2 for k in range(len(r) - 1) if r[k] < 1e-1 and r[k + 1] > 1e-13]
    assert ratios and max(ratios) < 50.0, r


def test_toe_of_the_law_and_a_clear_stop():
    """10 N: the toe, d = sqrt(2 d_t F / k) (less the spring's share); pulled away: no force."""
    bodies = [RigidBody("ground", (0.0, 0.0, 0.0)), RigidBody("weight", (0.0, 2.0, 0.0))]
    layout = build_problem(
        EMPTY,
        [],
        "cpu",
        bodies=bodies,
        stops=[_stop(centre=(0.0, 2.0, 0.0))],
        body_fixed={"ground": ([0, 1, 2], [0, 1, 2]), "weight": ([0, 2], [0, 1, 2])},
        body_springs={"weight": (1.0, 0.0)},
    )
    solver = _solver(layout)
    target = layout.problem.zero_loads()
    target.force[layout.translation_node("weight"), 1] = -10.0
    solver.run_step("touch", target, increments=1)
    d = -solver.u[layout.translation_node("weight"), 1]
    assert d < D_T
    assert d + K * d**2 / (2 * D_T) == pytest.approx(10.0, rel=1e-10)
    target.force[layout.translation_node("weight"), 1] = 5.0
    solver.run_step("lift", target, increments=1)
    assert solver.u[layout.translation_node("weight"), 1] == pytest.approx(5.0, rel=1e-10)
    assert layout.stops.report()["stop"]["force_N"] == 0.0


def test_off_centre_stop_balances_a_free_body():
    """A body on six strands, tipped onto an off-centre stop: the strands' forces and the stop's
    push, at their current points, balance the applied force and moment."""
    bodies = [RigidBody("frame", (0.0, 0.0, 0.0)), RigidBody("plate", (0.0, -30.0, 0.0))]
    strands = []
    for i in range(6):
        a, b = np.radians(60 * i), np.radians(60 * i + (40 if i % 2 else -40))
        strands.append(
            (
                BodyPoint("frame", (40 * np.cos(a), 0.0, 40 * np.sin(a))),
                BodyPoint("plate", (25 * np.cos(b), -30.0, 25 * np.sin(b))),
            )
        )
    ligs = [LigamentBundle(f"s{i}", (s,), stiffness=3000.0, reference_strain=0.04) for i, s in enumerate(strands)]
    normal = np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0])
    centre = np.array([10.0, -35.0, 4.0])
    stop = PlaneStop(
        "wall", BodyPoint("plate", tuple(centre)), 2.0, tuple(normal), float(normal @ centre) - 2.3, K, D_T
    )
    layout = build_problem(
        EMPTY, [], "cpu", bodies=bodies, ligaments=ligs, stops=[stop], body_fixed={"frame": ([0, 1, 2], [0, 1, 2])}
    )
    prob = layout.problem
    solver = NewtonSolver(prob, make_linear_solver("direct"), NewtonOptions(rtol=1e-11, max_iterations=60))
    f_ext, m_ext = np.array([-150.0, -250.0, -400.0]), np.array([800.0, -500.0, 1200.0])
    target = prob.zero_loads()
    target.force[layout.translation_node("plate")] = f_ext
    target.force[layout.rotation_node("plate")] = m_ext
    solver.run_step("tip", target, increments=4)
    rep = layout.stops.report()["wall"]
    assert rep["force_N"] > 50.0 and rep["gap_mm"] < 0.0  # it is pressed
    x = layout.rigid.x_ref + solver.u
    c = x[layout.translation_node("plate")]
    total_f, total_m = f_ext.copy(), m_ext.copy()
    for lig, (a, b) in zip(ligs, prob.springs.ends, strict=True):
        d = x[a] - x[b]
        f = prob.springs.report()[lig.name]["force_N"] * d / np.linalg.norm(d)
        total_f += f
        total_m += np.cross(x[b] - c, f)
    push = rep["force_N"] * normal
    p = x[layout.point_nodes[stop.centre]]
    assert stop.gap_mm(p) == pytest.approx(rep["gap_mm"], abs=1e-12)
    total_f += push
    total_m += np.cross(p - c, push)
    assert np.abs(total_f).max() < 1e-8 * 400.0
    assert np.abs(total_m).max() < 1e-8 * 1200.0


@pytest.mark.parametrize("gap", [-0.5, -0.05, 0.3], ids=["pressed", "toe", "clear"])
def test_stop_tangent_against_finite_differences(gap, rng):
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    x0 = np.zeros((1, 3))
    stops = [PlaneStop("s", BodyPoint("b", (0.0, 0.0, 0.0)), 1.5, tuple(normal), -1.5 - gap, K, D_T)]
    fam = StopSet(stops, np.array([0]), "cpu")
    x_ref = wp.array(x0, dtype=wp.vec3d, device="cpu")

    def force(u: np.ndarray) -> np.ndarray:
        fam.evaluate(x_ref, wp.array(u.reshape(1, 3), dtype=wp.vec3d, device="cpu"))
        return fam.fe.numpy()[0, 0].copy()

    u = 1e-3 * rng.normal(size=3)
    force(u)
    ke = fam.ke.numpy()[0, 0].copy()
    assert fam.report()["s"]["gap_mm"] == pytest.approx(gap + normal @ u, abs=1e-12)
    h = 1e-6
    fd = np.stack([(force(u + h * e) - force(u - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
    assert np.allclose(ke, fd, rtol=1e-6, atol=1e-6 * K)
    if gap > 0:
        assert not ke.any() and not force(u).any()


def test_bad_stops_are_refused():
    with pytest.raises(ValueError, match="unit"):
        PlaneStop("s", BodyPoint("b", (0.0, 0.0, 0.0)), 1.0, (0.0, 2.0, 0.0), 0.0, K, D_T)
    with pytest.raises(ValueError, match="stiffness"):
        PlaneStop("s", BodyPoint("b", (0.0, 0.0, 0.0)), 1.0, (0.0, 1.0, 0.0), 0.0, -1.0, D_T)
    with pytest.raises(ValueError, match="transition"):
        PlaneStop("s", BodyPoint("b", (0.0, 0.0, 0.0)), 1.0, (0.0, 1.0, 0.0), 0.0, K, 0.0)
