"""Static optimisation: KKT, SLSQP against cvxpy/Clarabel, bounds, infeasible demands."""

import numpy as np
import pytest

from warpknee.gait import load_cohort
from warpknee.msk.optimize import (
    InfeasibleDemandError,
    MomentProblem,
    OptimizationOptions,
    build_moment_problem,
    kkt_residuals,
    solve_cvxpy,
    solve_slsqp,
)


def _problem(cohort, pct, mode, **kw):
    ins = load_cohort(cohort).instant(pct)
    return build_moment_problem(ins.pose, ins.hip_moment, ins.knee_moment, ins.ankle_dorsiflexion_moment_Nm, mode, **kw)


def _rel(a, b):
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


CASES = [
    (c, p, m) for c in ("normal", "severe-oa") for p in (0.0, 5.0, 25.0, 50.0, 75.0, 100.0) for m in ("local", "global")
]


@pytest.mark.parametrize("cohort,pct,mode", CASES)
def test_slsqp_matches_cvxpy_on_every_instant(cohort, pct, mode):
    prob = _problem(cohort, pct, mode)
    s, v = solve_slsqp(prob), solve_cvxpy(prob)
    assert _rel(s.forces_N, v.forces_N) <= 1e-4
    assert s.max_residual_Nm < 1e-9
    assert np.all(s.forces_N >= prob.lower_N - 1e-12) and np.all(s.forces_N <= prob.upper_N + 1e-12)
    kkt = kkt_residuals(prob, s.forces_N)
    assert kkt["stationarity"] < 1e-8 and kkt["lower_sign"] < 1e-8 and kkt["upper_sign"] < 1e-8


def _random_problem(rng, n=12, m=4):
    pcsa = rng.uniform(300.0, 5000.0, n)
    arms = rng.normal(0.0, 0.04, (m, n))
    upper = 0.6 * pcsa
    f_true = rng.uniform(0.0, 0.7, n) * upper
    return MomentProblem(
        [f"m{i}" for i in range(n)], pcsa, np.zeros(n), upper, [f"eq{j}" for j in range(m)], arms, arms @ f_true
    )


def test_slsqp_matches_cvxpy_on_random_feasible_problems(rng):
    for _ in range(20):
        prob = _random_problem(rng)
        s, v = solve_slsqp(prob), solve_cvxpy(prob)
        assert _rel(s.forces_N, v.forces_N) <= 1e-4
        assert kkt_residuals(prob, s.forces_N)["stationarity"] < 1e-8


def test_upper_bounds_bind_when_demand_is_high():
    prob = _problem("normal", 75.0, "local")
    prob.demand_Nm[-1] *= 2.4  # a much larger plantarflexion demand
    s = solve_slsqp(prob)
    assert np.any(np.isclose(s.forces_N, prob.upper_N, rtol=1e-9))
    assert np.all(s.forces_N <= prob.upper_N + 1e-9)
    assert kkt_residuals(prob, s.forces_N)["upper_sign"] < 1e-8


def test_infeasible_demand_names_equation_and_shortfall():
    prob = _problem("normal", 25.0, "local")
    j = prob.labels.index("knee flexion")
    prob.demand_Nm[j] = -1000.0  # an extension moment no set of muscles can supply
    with pytest.raises(InfeasibleDemandError) as info:
        solve_slsqp(prob)
    err = info.value
    assert err.equation == "knee flexion" and err.shortfall < -100.0
    assert "knee flexion" in str(err) and "shortfall" in str(err)


def test_options_change_pcsa_and_ankle_lever_arm():
    base = _problem("normal", 75.0, "local")
    gm = base.muscles.index("GM")
    so = base.muscles.index("SO")
    opts = OptimizationOptions(pcsa_scale={"SO": 1.2}, ankle_lever_arm={"SO": "GM"})
    mod = _problem("normal", 75.0, "local", options=opts)
    assert mod.pcsa_mm2[so] == pytest.approx(1.2 * base.pcsa_mm2[so])
    assert mod.lever_arms_m[-1, so] == pytest.approx(base.lever_arms_m[-1, gm])
    with pytest.raises(ValueError, match="unknown muscle"):
        _problem("normal", 75.0, "local", options=OptimizationOptions(pcsa_scale={"XX": 2.0}))


def test_a_scaled_ankle_lever_arm_and_a_removed_muscle():
    """Max-G's soleus: its ankle arm times 0.8, the rest unchanged; without the soleus, it
    carries nothing and the other ankle muscles meet the ankle's demand alone."""
    base = _problem("normal", 75.0, "local")
    so = base.muscles.index("SO")
    scaled = _problem("normal", 75.0, "local", options=OptimizationOptions(ankle_lever_arm_scale={"SO": 0.8}))
    expected = base.lever_arms_m.copy()
    expected[-1, so] *= 0.8
    np.testing.assert_array_equal(scaled.lever_arms_m, expected)
    without = _problem("normal", 75.0, "local", options=OptimizationOptions(removed=("SO",)))
    assert without.upper_N[so] == 0.0 and without.lower_N[so] == 0.0
    solution = solve_slsqp(without)
    forces = solution.as_dict()
    assert forces["SO"] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(without.lever_arms_m @ solution.forces_N, without.demand_Nm, atol=1e-5)
    assert forces["GM"] + forces["GL"] > solve_slsqp(base).as_dict()["GM"] + solve_slsqp(base).as_dict()["GL"]
    with pytest.raises(ValueError, match="ankle_lever_arm_scale: VL does not cross the ankle"):
        _problem("normal", 75.0, "local", options=OptimizationOptions(ankle_lever_arm_scale={"VL": 0.8}))
    with pytest.raises(ValueError, match="unknown muscle"):
        _problem("normal", 75.0, "local", options=OptimizationOptions(removed=("SOL",)))


def test_muscle_roles_are_physiological():
    """Quadriceps carry the 25 % knee extension demand; plantarflexors the 75 % ankle demand."""
    s = solve_slsqp(_problem("normal", 25.0, "local")).as_dict()
    assert s["VL"] > 100 and s["VIM"] > 100 and s["BFSH"] < 1.0
    s = solve_slsqp(_problem("normal", 75.0, "local")).as_dict()
    assert s["SO"] > 500 and s["TA"] < 1.0


def test_a_problem_slsqp_cannot_finish_goes_to_cvxpy():
    """SLSQP allowed two iterations gives up on 25 % stance (global mode); ``solve_muscles``
    then returns cvxpy/Clarabel's answer to the same problem and says so, and takes SLSQP's
    own when it converges."""
    from warpknee.msk.optimize import solve_muscles

    prob = _problem("normal", 25.0, "global")
    with pytest.raises(RuntimeError, match="SLSQP did not converge"):
        solve_slsqp(prob, max_iterations=2)
    sol = solve_muscles(prob, max_iterations=2)
    assert sol.method == "cvxpy after slsqp"
    assert _rel(sol.forces_N, solve_cvxpy(prob).forces_N) <= 1e-9
    assert sol.max_residual_Nm < 1e-6
    assert solve_muscles(prob).method == "slsqp"
    with pytest.raises(ValueError, match="optimizer must be"):
        solve_muscles(prob, "ipopt")


def test_the_ankle_equation_solved_first_holds_its_muscles_at_their_own_optimum():
    """With ``ankle_first`` the ankle muscles carry what the ankle equation alone asks of them
    (solved here independently, with cvxpy), and the knee's and hip's equations are met by the
    others: the gastrocnemius's share differs from the joint problem's."""
    from warpknee.msk.optimize import ankle_problem

    joint = _problem("normal", 75.0, "global")
    first = _problem("normal", 75.0, "global", options=OptimizationOptions(ankle_first=True))
    sub, crossing = ankle_problem(joint)
    alone = solve_cvxpy(sub).forces_N
    solution = solve_slsqp(first)
    np.testing.assert_allclose(solution.forces_N[crossing], alone, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(first.lever_arms_m @ solution.forces_N, first.demand_Nm, atol=1e-4)
    together = solve_slsqp(joint).as_dict()
    assert {joint.muscles[i] for i in crossing} >= {"GM", "GL", "SO"}
    assert abs(solution.as_dict()["GM"] - together["GM"]) > 1.0
