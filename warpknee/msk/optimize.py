"""Static optimisation of muscle forces (METHOD section 5).

minimise sum_i (F_i / PCSA_i)^3  subject to  sum_i r_ij F_i = M_j  and
Fp_i <= F_i <= Fp_i + 0.6 MPa * PCSA_i, solved in the muscle stresses x_i = F_i / PCSA_i (MPa),
which scales the problem well. SLSQP (scipy) with analytic gradients and Jacobians is the
solver; cvxpy with Clarabel is the independent check. M_j is the internal moment the muscles
must supply: minus the external moment of the gait data (plus, in the coupled driver, the
knee's unbalanced moment).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog, minimize

from warpknee.msk.lever_arms import KneeLeverArms, RigidKnee, ankle_lever_arms, hip_lever_arms
from warpknee.msk.muscles import MAX_STRESS_MPA, muscle_table
from warpknee.msk.skeleton import Pose, Skeleton

KNEE_COMPONENTS = ("flexion", "adduction", "internal")
HIP_COMPONENTS = ("flexion", "adduction", "internal")


class InfeasibleDemandError(ValueError):
    """No muscle forces within their bounds meet a moment equation."""

    def __init__(self, equation: str, demand: float, shortfall: float) -> None:
        self.equation, self.demand, self.shortfall = equation, demand, shortfall
        reach = demand - shortfall
        super().__init__(
            f"{equation}: the muscles must supply {demand:.3f} N m, but within their force bounds and with "
            f"the other equations met the closest they come is {reach:.3f} N m (shortfall {shortfall:.3f} N m)"
        )


@dataclass
class OptimizationOptions:
    """Study options: per-muscle PCSA factors, ankle moment arms (m, or a muscle name to copy)
    and factors on them, muscles left out, passive forces Fp (N), and extra knee moments (N m,
    JCS) added to the demand."""

    pcsa_scale: dict[str, float] = field(default_factory=dict)  # muscle -> factor on its PCSA
    # muscle -> its ankle lever arm (m), or the name of the muscle whose arm it takes
    ankle_lever_arm: dict[str, float | str] = field(default_factory=dict)
    # muscle -> factor on its ankle lever arm (after ankle_lever_arm): Max-G's soleus at 0.8
    ankle_lever_arm_scale: dict[str, float] = field(default_factory=dict)
    # muscles left out of the problem: they carry no force (the gastrocnemius study without the soleus)
    removed: tuple[str, ...] = ()
    # solve the ankle equation first, with the muscles crossing the ankle alone, and hold their
    # forces there while the knee's and hip's equations are solved (the gastrocnemius study's variant)
    ankle_first: bool = False
    passive_N: dict[str, float] = field(default_factory=dict)  # muscle -> passive force Fp (N), its lower bound
    knee_extra_demand_Nm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # added to the knee's JCS moments


@dataclass
class MomentProblem:
    """The optimisation problem of one instant."""

    muscles: list[str]
    pcsa_mm2: np.ndarray
    lower_N: np.ndarray
    upper_N: np.ndarray
    labels: list[str]
    lever_arms_m: np.ndarray  # (equations, muscles)
    demand_Nm: np.ndarray  # (equations,)

    @property
    def scaled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Constraint matrix on stresses (N m / MPa) and stress bounds (MPa)."""
        return self.lever_arms_m * self.pcsa_mm2, self.lower_N / self.pcsa_mm2, self.upper_N / self.pcsa_mm2


@dataclass
class MuscleSolution:
    muscles: list[str]
    forces_N: np.ndarray
    method: str
    iterations: int
    seconds: float
    objective: float
    max_residual_Nm: float

    def as_dict(self) -> dict[str, float]:
        return dict(zip(self.muscles, self.forces_N.tolist(), strict=True))


def muscles_for(mode: str) -> list[str]:
    """local: the muscles crossing the knee or ankle; global: all of them."""
    table = muscle_table()
    if mode == "global":
        return list(table)
    if mode == "local":
        return [n for n, m in table.items() if m.crosses & {"knee", "ankle"}]
    raise ValueError(f"mode must be 'local' or 'global', got {mode!r}")


def build_moment_problem(
    pose: Pose,
    hip_moment_Nm,
    knee_moment_Nm,
    ankle_moment_Nm: float,
    mode: str = "global",
    knee: KneeLeverArms | None = None,
    skeleton: Skeleton | None = None,
    options: OptimizationOptions | None = None,
) -> MomentProblem:
    """Equations and bounds for one instant from its pose and external moments (N m)."""
    skeleton = skeleton or Skeleton()
    knee = knee or RigidKnee(skeleton=skeleton)
    options = options or OptimizationOptions()
    table = muscle_table()
    names = muscles_for(mode)
    named = (options.pcsa_scale, options.ankle_lever_arm, options.ankle_lever_arm_scale, options.passive_N)
    for opt_name in (*named, options.removed):
        unknown = set(opt_name) - set(table)
        if unknown:
            raise ValueError(f"unknown muscle(s) in options: {', '.join(sorted(unknown))}")
    pcsa = np.array([table[n].pcsa_mm2 * options.pcsa_scale.get(n, 1.0) for n in names])
    if np.any(pcsa <= 0):
        raise ValueError("PCSA scale factors must be positive")
    passive = np.array([options.passive_N.get(n, 0.0) for n in names])
    rows, labels, demand = [], [], []
    if mode == "global":
        crossing = [n for n in names if "hip" in table[n].crosses]
        r = np.zeros((len(names), 3))
        r[[names.index(n) for n in crossing]] = hip_lever_arms(crossing, pose, skeleton)
        for j, comp in enumerate(HIP_COMPONENTS):
            rows.append(r[:, j])
            labels.append(f"hip {comp}")
            demand.append(-hip_moment_Nm[j])
    rk = knee.lever_arms(names, pose)
    for comp in knee.equations:
        j = KNEE_COMPONENTS.index(comp)
        rows.append(rk[:, j])
        labels.append(f"knee {comp}")
        demand.append(-knee_moment_Nm[j] + options.knee_extra_demand_Nm[j])
    crossing = [n for n in names if "ankle" in table[n].crosses]
    ra = np.zeros(len(names))
    ra[[names.index(n) for n in crossing]] = ankle_lever_arms(crossing, pose, skeleton)
    for n, value in options.ankle_lever_arm.items():
        if n not in names or "ankle" not in table[n].crosses:
            raise ValueError(f"ankle_lever_arm: {n} does not cross the ankle in this mode")
        ra[names.index(n)] = ra[names.index(value)] if isinstance(value, str) else float(value)
    for n, factor in options.ankle_lever_arm_scale.items():
        if n not in names or "ankle" not in table[n].crosses:
            raise ValueError(f"ankle_lever_arm_scale: {n} does not cross the ankle in this mode")
        if not (np.isfinite(factor) and factor > 0):
            raise ValueError(f"ankle_lever_arm_scale: {n} = {factor!r}: expected a positive factor")
        ra[names.index(n)] *= float(factor)
    rows.append(ra)
    labels.append("ankle dorsiflexion")
    demand.append(-ankle_moment_Nm)
    upper = passive + MAX_STRESS_MPA * pcsa
    # a removed muscle stays in the problem with both bounds at zero, so every mode lists the same muscles
    out = [names.index(n) for n in options.removed if n in names]
    passive[out], upper[out] = 0.0, 0.0
    problem = MomentProblem(names, pcsa, passive, upper, labels, np.array(rows), np.array(demand, dtype=float))
    return ankle_held_first(problem) if options.ankle_first else problem


def ankle_problem(problem: MomentProblem) -> tuple[MomentProblem, list[int]]:
    """The ankle equation alone, with the muscles that cross the ankle (a nonzero ankle arm),
    and their indices in ``problem``."""
    row = problem.labels.index("ankle dorsiflexion")
    crossing = [i for i in range(len(problem.muscles)) if problem.lever_arms_m[row, i] != 0.0]
    sub = MomentProblem(
        [problem.muscles[i] for i in crossing],
        problem.pcsa_mm2[crossing],
        problem.lower_N[crossing],
        problem.upper_N[crossing],
        ["ankle dorsiflexion"],
        problem.lever_arms_m[[row]][:, crossing],
        problem.demand_Nm[[row]],
    )
    return sub, crossing


def ankle_held_first(problem: MomentProblem) -> MomentProblem:
    """``problem`` with the ankle muscles' forces held (both bounds) at the optimum of the ankle
    equation alone: the knee's and hip's equations are then met by the other muscles, the
    ankle's knee-crossing muscles (the gastrocnemius) adding their held moments."""
    sub, crossing = ankle_problem(problem)
    forces = solve_slsqp(sub).forces_N
    lower, upper = problem.lower_N.copy(), problem.upper_N.copy()
    lower[crossing], upper[crossing] = forces, forces
    return MomentProblem(
        problem.muscles, problem.pcsa_mm2, lower, upper, problem.labels, problem.lever_arms_m, problem.demand_Nm
    )


def check_feasible(problem: MomentProblem, tol: float = 1e-7) -> np.ndarray:
    """A feasible vector of stresses (MPa), or InfeasibleDemandError for the worst equation."""
    a, lo, hi = problem.scaled
    m, n = a.shape
    c = np.concatenate([np.zeros(n), np.ones(2 * m)])
    a_eq = np.hstack([a, np.eye(m), -np.eye(m)])
    bounds = [(lo[i], hi[i]) for i in range(n)] + [(0, None)] * (2 * m)
    res = linprog(c, A_eq=a_eq, b_eq=problem.demand_Nm, bounds=bounds, method="highs")
    if res.status != 0:
        raise RuntimeError(f"feasibility check failed: {res.message}")
    slack = res.x[n : n + m] - res.x[n + m :]
    scale = np.maximum(1.0, np.abs(problem.demand_Nm))
    if np.max(np.abs(slack) / scale) > tol:
        j = int(np.argmax(np.abs(slack) / scale))
        raise InfeasibleDemandError(problem.labels[j], float(problem.demand_Nm[j]), float(slack[j]))
    return res.x[:n]


def solve_slsqp(problem: MomentProblem, ftol: float = 1e-13, max_iterations: int = 500) -> MuscleSolution:
    """SQP (scipy SLSQP) with analytic gradient and constraint Jacobian.

    The objective is scaled by its value at the feasible start point (from the feasibility LP),
    so ``ftol`` is relative. SLSQP's 'positive directional derivative in line search' exit at
    round-off level is accepted when the KKT conditions hold to 1e-6.
    """
    t0 = time.perf_counter()
    a, lo, hi = problem.scaled
    x0 = check_feasible(problem)
    scale = 1.0 / max(float(np.sum(x0**3)), 1e-30)

    def objective(x):
        return scale * float(np.sum(x**3))

    def gradient(x):
        return scale * 3.0 * x**2

    # equations scaled to O(1) as well
    w = 1.0 / np.maximum(1.0, np.abs(problem.demand_Nm))
    aw, bw = a * w[:, None], problem.demand_Nm * w
    cons = {"type": "eq", "fun": lambda x: aw @ x - bw, "jac": lambda x: aw}
    res = minimize(
        objective,
        x0,
        jac=gradient,
        method="SLSQP",
        bounds=list(zip(lo, hi, strict=True)),
        constraints=[cons],
        options={"ftol": ftol, "maxiter": max_iterations},
    )
    x = _polish(a, problem.demand_Nm, lo, hi, np.clip(res.x, lo, hi))
    if not res.success:
        kkt = kkt_residuals(problem, x * problem.pcsa_mm2, tol=1e-7)
        if not (res.status == 8 and max(kkt["stationarity"], kkt["lower_sign"], kkt["upper_sign"]) < 1e-6):
            raise RuntimeError(f"SLSQP did not converge: {res.message}")
    forces = x * problem.pcsa_mm2
    resid = float(np.max(np.abs(problem.lever_arms_m @ forces - problem.demand_Nm)))
    return MuscleSolution(
        problem.muscles, forces, "slsqp", int(res.nit), time.perf_counter() - t0, float(np.sum(x**3)), resid
    )


def solve_muscles(problem: MomentProblem, optimizer: str = "slsqp", max_iterations: int = 500) -> MuscleSolution:
    """The problem with ``optimizer`` ("slsqp" or "cvxpy"). Where SLSQP does not converge in
    ``max_iterations`` (seen at 100 % stance, a demand at the edge of the muscles' reach, once
    the knee's arms come from the FE state), the same convex problem goes to cvxpy/Clarabel,
    whose interior point does not depend on an active set; ``method`` of the solution says
    which solved it ("cvxpy after slsqp")."""
    if optimizer == "cvxpy":
        return solve_cvxpy(problem)
    if optimizer != "slsqp":
        raise ValueError(f"optimizer must be 'slsqp' or 'cvxpy', got {optimizer!r}")
    try:
        return solve_slsqp(problem, max_iterations=max_iterations)
    except RuntimeError as exc:
        if "SLSQP did not converge" not in str(exc):
            raise
    solution = solve_cvxpy(problem)
    solution.method = "cvxpy after slsqp"
    return solution


def _polish(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Newton's method on the KKT equations of SLSQP's active set (SQP's local phase, run to
    round-off): the cubic objective is so flat near zero that SLSQP's own stopping test leaves
    small forces accurate to only ~1e-3 N. Returns x unchanged if the active set was wrong."""
    span = hi - lo
    at_lo = x - lo <= 1e-9 * span
    at_hi = hi - x <= 1e-9 * span
    free = ~(at_lo | at_hi)
    if not free.any():
        return x
    xf = x[free].copy()
    af = a[:, free]
    rhs = b - a[:, ~free] @ x[~free]
    lam = np.linalg.lstsq(af.T, 3 * xf**2, rcond=None)[0]
    m = len(b)
    for _ in range(30):
        r1 = 3 * xf**2 - af.T @ lam
        r2 = af @ xf - rhs
        if max(np.abs(r1).max(), np.abs(r2).max()) < 1e-15:
            break
        kkt = np.block([[np.diag(6 * xf), -af.T], [af, np.zeros((m, m))]])
        try:
            step = np.linalg.solve(kkt, -np.concatenate([r1, r2]))
        except np.linalg.LinAlgError:
            return x
        t = 1.0
        dx = step[: len(xf)]
        neg = dx < 0
        if np.any(neg):  # stay strictly inside the free variables' lower bounds
            t = min(1.0, 0.99 * float(np.min((xf[neg] - lo[free][neg]) / -dx[neg])))
        xf += t * dx
        lam += t * step[len(xf) :]
    out = x.copy()
    out[free] = xf
    mult = 3 * out**2 - a.T @ lam
    ok = np.all(out[free] >= lo[free]) and np.all(out[free] <= hi[free])
    ok = ok and np.all(mult[at_lo] >= -1e-10) and np.all(mult[at_hi] <= 1e-10)
    return out if ok and np.abs(af @ out[free] - rhs).max() < 1e-10 else x


def solve_cvxpy(problem: MomentProblem) -> MuscleSolution:
    """The same convex problem with cvxpy and the Clarabel interior-point solver."""
    import cvxpy as cp

    t0 = time.perf_counter()
    check_feasible(problem)
    a, lo, hi = problem.scaled
    # variables and objective scaled to O(1) (stresses of a few tenths of a MPa cube to ~1e-3,
    # which leaves Clarabel's default scaling little to work with)
    k = 1.0 / max(float(hi.max()), 1e-12)
    x = cp.Variable(len(lo))
    prob = cp.Problem(
        cp.Minimize(cp.sum(cp.power(x, 3))),
        [(a / k) @ x == problem.demand_Nm, x >= k * lo, x <= k * hi],
    )
    with warnings.catch_warnings():  # "optimal_inaccurate" is reported in the status instead
        warnings.simplefilter("ignore", UserWarning)
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, max_iter=400)
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"cvxpy/Clarabel: {prob.status}")
    xv = np.clip(np.asarray(x.value) / k, lo, hi)
    forces = xv * problem.pcsa_mm2
    resid = float(np.max(np.abs(problem.lever_arms_m @ forces - problem.demand_Nm)))
    iters = int(prob.solver_stats.num_iters or 0)
    return MuscleSolution(
        problem.muscles,
        forces,
        f"cvxpy-clarabel ({prob.status})",
        iters,
        time.perf_counter() - t0,
        float(np.sum(xv**3)),
        resid,
    )


def kkt_residuals(problem: MomentProblem, forces_N: np.ndarray, tol: float = 1e-9) -> dict[str, float]:
    """Stationarity and sign conditions of the Karush-Kuhn-Tucker system at a solution."""
    a, lo, hi = problem.scaled
    x = forces_N / problem.pcsa_mm2
    g = 3.0 * x**2
    span = np.maximum(hi - lo, 1e-300)
    at_lo = (x - lo) <= tol * span
    at_hi = (hi - x) <= tol * span
    free = ~(at_lo | at_hi)
    lam, *_ = np.linalg.lstsq(a[:, free].T, g[free], rcond=None)
    mult = g - a.T @ lam  # bound multipliers: >= 0 at lower bounds, <= 0 at upper bounds
    scale = max(float(np.abs(g).max()), 1e-300)
    return {
        "stationarity": float(np.abs(mult[free]).max(initial=0.0)) / scale,
        "lower_sign": float(np.maximum(-mult[at_lo], 0).max(initial=0.0)) / scale,
        "upper_sign": float(np.maximum(mult[at_hi], 0).max(initial=0.0)) / scale,
        "primal": float(np.abs(a @ x - problem.demand_Nm).max()),
    }
