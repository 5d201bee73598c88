"""Newton-Raphson with line search and automatic increment cutback."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpknee.fe.linear.base import LinearSolver
from warpknee.fe.problem import Evaluation, LoadState, StaticProblem
from warpknee.fe.solid import InvertedElementError


class ConvergenceError(RuntimeError):
    """A step could not be completed even after cutting its increment back."""


# what a step that cannot be completed raises: no convergence, or an element that inverts in
# even the smallest increment (a failure of the step, as a callback or a traverse sees it)
STEP_FAILURES = (ConvergenceError, InvertedElementError)


@dataclass
class NewtonOptions:
    """Tolerances: converged when ||R_free|| <= rtol * reference or <= atol (N)."""

    rtol: float = 1e-8
    atol: float = 1e-10
    max_iterations: int = 25
    line_search: bool = True
    line_search_tolerance: float = 0.5  # accept a step length once |du . R| falls to this share
    line_search_evaluations: int = 8
    # the line search's first trial (the full step) is evaluated with the tangent: when the full
    # step is taken, as it mostly is, that evaluation is the next iteration's and is not repeated
    line_search_full_step_tangent: bool = True
    max_cutbacks: int = 8
    min_increment: float = 1e-4
    # augmented-Lagrangian rounds after every increment, or (False) only after the step's last:
    # the increments before it are a path to the step's end, and for frictionless elastic
    # contact their gaps need not be closed to the tolerance (each round costs Newton iterations)
    augment_each_increment: bool = True
    # False: no augmented-Lagrangian rounds at all, the contact multipliers stay as they are (a
    # path of intermediate states, such as a traverse's passes, whose gaps are closed after it)
    augment: bool = True
    # Newton iterations an augmentation round may take before it is given up (the state and
    # multipliers before it kept); None: max_iterations
    augment_max_iterations: int | None = None
    # Newton-Krylov correction: when an iteration reduces the residual by less than
    # ``krylov_when_ratio``, the step solves the true linearisation (GMRES on finite-difference
    # Jacobian products, preconditioned by the assembled tangent) with up to ``krylov_vectors``
    # vectors. It repairs what the assembled tangent leaves out (mortar overlaps that move as
    # surfaces slide, the symmetrised moment terms), which otherwise stalls soft sliding modes.
    krylov_vectors: int = 0
    krylov_when_ratio: float = 0.3
    krylov_tolerance: float = 1e-3
    # an increment that has made no progress for ``stall_iterations`` iterations (none of them
    # brought the residual below ``stall_ratio`` times the smallest before them) fails at once
    # and is cut back, instead of running on to ``max_iterations``: a stalled increment
    # discards its state anyway; 0: off
    stall_iterations: int = 0
    stall_ratio: float = 0.9
    # the increments before a step's last converge to this tolerance instead of ``rtol`` (None:
    # ``rtol``): they are a path to the step's end, and for elastic, frictionless problems the
    # end does not depend on how closely the path was followed; the last increment and every
    # augmentation round converge to ``rtol``
    path_rtol: float | None = None
    # the factorisation reused: a Newton iteration first solves its tangent by GMRES with the last
    # factorisation as the preconditioner, up to ``factor_reuse_iterations`` iterations to a
    # relative residual of ``factor_reuse_tolerance``, and factorises afresh only where that
    # fails (a tangent that has moved too far from the factored one); 0: a factorisation every
    # iteration
    factor_reuse_iterations: int = 0
    factor_reuse_tolerance: float = 1e-8


def stalled(residuals: list[float], window: int, ratio: float) -> bool:
    """True when none of the last ``window`` residuals fell below ``ratio`` times the smallest
    of those before them (``window`` 0: never)."""
    if window <= 0 or len(residuals) <= window:
        return False
    return min(residuals[-window:]) > ratio * min(residuals[:-window])


def right_preconditioned_gmres(
    b: np.ndarray,
    product: Callable[[np.ndarray], np.ndarray],
    precondition: Callable[[int, np.ndarray], np.ndarray],
    max_vectors: int,
    tolerance: float,
) -> tuple[np.ndarray, int, bool]:
    """GMRES on A x = ``b`` (per-node arrays), right-preconditioned: ``precondition(j, v)`` is
    M^-1 v for the j-th basis vector, ``product(z)`` is A z. Stops once the residual is below
    ``tolerance`` times |b|, after ``max_vectors`` vectors, or on a breakdown. Returns x, the
    vectors used and whether the tolerance was met."""
    beta = float(np.linalg.norm(b))
    if beta == 0.0 or max_vectors <= 0:
        return np.zeros_like(b), 0, beta == 0.0
    basis, zs = [b / beta], []
    h = np.zeros((max_vectors + 1, max_vectors))
    y, met = np.zeros(0), False
    for j in range(max_vectors):
        z = precondition(j, basis[j])
        zs.append(z)
        w = product(z)
        for i in range(j + 1):  # modified Gram-Schmidt
            h[i, j] = float(np.sum(w * basis[i]))
            w = w - h[i, j] * basis[i]
        h[j + 1, j] = float(np.linalg.norm(w))
        e1 = np.zeros(j + 2)
        e1[0] = beta
        y, *_ = np.linalg.lstsq(h[: j + 2, : j + 1], e1, rcond=None)
        met = float(np.linalg.norm(e1 - h[: j + 2, : j + 1] @ y)) <= tolerance * beta
        if met or h[j + 1, j] <= 1e-14 * beta:
            break
        basis.append(w / h[j + 1, j])
    return sum(c * z for c, z in zip(y, zs, strict=False)), len(zs), met


@dataclass
class IncrementRecord:
    load_factor: float
    iterations: int
    residuals: list[float]
    linear_iterations: list[int]


@dataclass
class StepStats:
    name: str
    increments: list[IncrementRecord] = field(default_factory=list)
    cutbacks: int = 0
    augmentations: int = 0
    augmentation_failures: int = 0
    # Newton iterations of increments and augmentation rounds that failed (not in the records)
    failed_iterations: int = 0
    seconds: float = 0.0
    linear_seconds: float = 0.0  # in the linear solver's solves
    setup_seconds: float = 0.0  # in its set-ups: the factorisations (direct) or preconditioners (PCG)

    @property
    def newton_iterations(self) -> int:
        return sum(r.iterations for r in self.increments)

    @property
    def linear_iterations(self) -> int:
        return sum(sum(r.linear_iterations) for r in self.increments)


class _IncrementFailed(Exception):
    def __init__(self, reason: str, inverted: tuple[int, float] | None = None, iterations: int = 0) -> None:
        super().__init__(reason)
        self.inverted = inverted
        self.iterations = iterations


class NewtonSolver:
    """Solves a StaticProblem step by step, keeping the converged state between steps."""

    def __init__(self, problem: StaticProblem, linear: LinearSolver, options: NewtonOptions | None = None) -> None:
        self.problem = problem
        self.linear = linear
        self.options = options or NewtonOptions()
        self.u = np.zeros((problem.n, 3))
        self.loads = problem.zero_loads()
        self.last: Evaluation | None = None
        self.reached = 1.0  # share of the last step done (run_step)
        self.free = ~problem.fixed
        self._near_null = problem.near_null_space()
        self._rhs = wp.zeros(problem.n, dtype=wp.vec3d, device=problem.device)
        self._du = wp.zeros(problem.n, dtype=wp.vec3d, device=problem.device)
        self._kd = wp.zeros(problem.n, dtype=wp.vec3d, device=problem.device)
        self._setups = 0
        # running totals of the linear solver's work, for benchmarks: set-ups (factorisations),
        # their seconds, solves and their seconds
        self.totals = {"factorisations": 0, "factor_s": 0.0, "linear_solves": 0, "linear_solve_s": 0.0}
        # called after each residual: (load factor, iteration, relative residual, linear iterations)
        self.on_iteration = None
        # called after each increment of a step, converged or failed: (step name, load factor,
        # Newton iterations, seconds, None or why it failed); a long step's progress in a log
        self.on_increment = None
        # names a node in failure messages (a body, a part and place); default "node i"
        self.describe_node = None

    # -- one linear solve with the current matrix --------------------------------------------
    def _solve(self, rhs: np.ndarray, stats: StepStats) -> tuple[np.ndarray, int]:
        m = self.problem.matrix
        m.apply_dirichlet(self.problem.fixed_dev)
        if self.options.factor_reuse_iterations > 0 and self._setups > 0:
            reused = self._solve_with_old_factor(rhs, stats)
            if reused is not None:
                return reused
        t0 = time.perf_counter()
        self.linear.setup(m, self._near_null, reuse=self._setups > 0)
        setup_s = time.perf_counter() - t0
        stats.setup_seconds += setup_s
        self._setups += 1
        self.totals["factorisations"] += 1
        self.totals["factor_s"] += setup_s
        self._rhs.assign(np.where(self.free, rhs, 0.0))
        self._du.zero_()
        res = self.linear.solve(self._rhs, self._du)
        stats.linear_seconds += res.seconds
        self._count_solve(res.seconds)
        if not res.converged:
            raise _IncrementFailed(f"linear solver stopped at relative residual {res.relative_residual:.2e}")
        return self._du.numpy(), res.iterations

    def _precondition(self, rhs: np.ndarray, stats: StepStats) -> np.ndarray:
        """The assembled tangent's inverse applied to ``rhs`` (its factorisation reused)."""
        self._rhs.assign(np.where(self.free, rhs, 0.0))
        self._du.zero_()
        res = self.linear.solve(self._rhs, self._du)
        stats.linear_seconds += res.seconds
        self._count_solve(res.seconds)
        return np.where(self.free, self._du.numpy(), 0.0)

    def _solve_with_old_factor(self, rhs: np.ndarray, stats: StepStats) -> tuple[np.ndarray, int] | None:
        """The current (assembled, Dirichlet-applied) tangent solved by right-preconditioned
        GMRES, the last factorisation as the preconditioner; None where it does not reach
        ``factor_reuse_tolerance`` within ``factor_reuse_iterations`` iterations."""
        free = self.free
        du, vectors, met = right_preconditioned_gmres(
            np.where(free, rhs, 0.0),
            lambda z: np.where(free, self._tangent_product(z), 0.0),
            lambda _, v: self._precondition(v, stats),
            self.options.factor_reuse_iterations,
            self.options.factor_reuse_tolerance,
        )
        return (np.where(free, du, 0.0), vectors) if met else None

    def _tangent_product(self, z: np.ndarray) -> np.ndarray:
        """The assembled tangent (Dirichlet rows as identity) times ``z`` (per node)."""
        self._kd.assign(z)
        self.problem.matrix.mv(self._kd, self._rhs)
        return self._rhs.numpy()

    def _count_solve(self, seconds: float) -> None:
        self.totals["linear_solves"] += 1
        self.totals["linear_solve_s"] += seconds

    def _krylov_step(
        self, u: np.ndarray, ev: Evaluation, target: LoadState, rhs: np.ndarray, du0: np.ndarray, stats: StepStats
    ) -> tuple[np.ndarray, int]:
        """Right-preconditioned GMRES on J du = rhs with J v from finite differences of the
        residual. The assembled tangent is the preconditioner, so the Krylov space holds only the
        few directions it gets wrong; ``du0`` (the assembled tangent's answer) is the first
        vector."""
        free = self.free
        b = np.where(free, rhs, 0.0)
        beta = float(np.linalg.norm(b))
        if beta == 0.0 or self.options.krylov_vectors <= 0:
            return du0, 0
        step, vectors, _ = right_preconditioned_gmres(
            b,
            lambda z: np.where(free, self._jacobian_product(u, ev, target, z), 0.0),
            lambda j, v: du0 / beta if j == 0 else self._precondition(v, stats),
            self.options.krylov_vectors,
            self.options.krylov_tolerance,
        )
        return np.where(free, step, 0.0), vectors

    def _jacobian_product(self, u: np.ndarray, ev: Evaluation, target: LoadState, z: np.ndarray) -> np.ndarray:
        """J z (all rows) by a forward difference whose largest nodal move is 1e-5 mm."""
        eps = 1e-5 / max(float(np.abs(z).max()), 1e-300)
        trial = self.problem.evaluate(u + eps * z, target, want_tangent=False, searched_at=u)
        return (trial.residual - ev.residual) / eps

    def linear_response(self, target: LoadState, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The first-order response of the current equilibrium to an extra load ``force``
        (extended nodes, N): the free displacement du (mm, rad) and J du on every row, which on
        a prescribed row is the change of its reaction (where ``force`` puts nothing). Uses the
        tangent at the current state, refined by Newton-Krylov when enabled."""
        return self.linear_responses(target, [force])[0]

    def linear_responses(self, target: LoadState, forces: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """``linear_response`` for several extra loads at one state: the tangent is evaluated and
        factorised once and its factorisation serves every load (the muscle iteration asks for
        six at a time: three force components at the patella and three at the tibia)."""
        stats = StepStats("linear response")
        # the loads as the residual sees them: forces on body points folded into their bodies
        loaded_residuals = []
        for force in forces:
            loaded = target.copy()
            loaded.force = loaded.force + force
            loaded_residuals.append(self.problem.evaluate(self.u, loaded, want_tangent=False).residual)
        ev = self.problem.evaluate(self.u, target, want_tangent=True)
        out = []
        for k, loaded_residual in enumerate(loaded_residuals):
            rhs = ev.residual - loaded_residual
            du = self._solve(rhs, stats)[0] if k == 0 else self._precondition(rhs, stats)
            du = np.where(self.free, du, 0.0)
            if self.options.krylov_vectors > 0:
                du, _ = self._krylov_step(self.u, ev, target, rhs, du, stats)
            out.append((du, self._jacobian_product(self.u, ev, target, du)))
        return out

    def _norm_free(self, r: np.ndarray) -> float:
        return float(np.linalg.norm(r[self.free]))

    def _increment(
        self,
        target: LoadState,
        stats: StepStats,
        t: float,
        max_iterations: int | None = None,
        rtol: float | None = None,
    ) -> IncrementRecord:
        """One increment to ``target``; ``max_iterations`` caps its Newton iterations and ``rtol``
        is its tolerance (defaults the options'). A failure carries the iterations it spent."""
        try:
            return self._increment_iterations(
                target,
                stats,
                t,
                max_iterations or self.options.max_iterations,
                self.options.rtol if rtol is None else rtol,
            )
        except _IncrementFailed as exc:
            exc.iterations = self._spent
            raise

    def _increment_iterations(
        self, target: LoadState, stats: StepStats, t: float, max_iterations: int, rtol: float
    ) -> IncrementRecord:
        opt = self.options
        self._spent = 0
        prob = self.problem
        u = self.u.copy()
        # predictor: move constrained dofs to their targets, correct the free ones linearly
        d = np.where(prob.prescribed, target.displacement - u, 0.0)
        ev = prob.evaluate(u, target, want_tangent=True)
        if ev.inverted:
            raise _IncrementFailed("inverted element", ev.inverted)
        rhs = -ev.residual
        if np.any(d):
            self._kd.assign(d)
            prob.matrix.mv(self._kd, self._rhs)
            rhs = rhs - self._rhs.numpy()
        du, lits = self._solve(rhs, stats)
        du = np.where(self.free, du, 0.0)
        if not np.any(d) and opt.line_search:
            # a load step from an equilibrium: the predictor is a Newton step like the others,
            # and a contact closing within it must not throw the bodies deep into each other
            u, pending = self._line_search(u, du, ev, target)
        else:
            u, pending = u + d + du, None
        residuals: list[float] = []
        lin: list[int] = [lits]
        reference = max(np.linalg.norm(target.force), 1e-300)
        for it in range(1, max_iterations + 1):
            self._spent = it
            ev = pending if pending is not None else prob.evaluate(u, target, want_tangent=True)
            pending = None
            if ev.inverted:
                raise _IncrementFailed("inverted element", ev.inverted)
            rnorm = self._norm_free(ev.residual)
            residuals.append(rnorm)
            reaction = float(np.linalg.norm(ev.internal[prob.fixed])) if prob.fixed.any() else 0.0
            reference = max(reference, reaction, np.linalg.norm(ev.external), residuals[0])
            if self.on_iteration is not None:
                self.on_iteration(t, it, rnorm / reference, lin[-1])
            if rnorm <= rtol * reference or rnorm <= opt.atol:
                self.u, self.last = u, ev
                return IncrementRecord(t, it, residuals, lin)
            if it == max_iterations or not np.isfinite(rnorm) or rnorm > 1e8 * reference:
                break
            if stalled(residuals, opt.stall_iterations, opt.stall_ratio):
                r = np.where(self.free, ev.residual, 0.0)
                raise _IncrementFailed(
                    f"no progress in {opt.stall_iterations} iterations (residual {rnorm:.3e} N, {self._worst_node(r)})"
                )
            du, lits = self._solve(-ev.residual, stats)
            du = np.where(self.free, du, 0.0)
            if opt.krylov_vectors > 0 and it >= 2 and rnorm > opt.krylov_when_ratio * residuals[-2]:
                du, k = self._krylov_step(u, ev, target, -ev.residual, du, stats)
                lits += k
            lin.append(lits)
            u, pending = self._line_search(u, du, ev, target) if opt.line_search else (u + du, None)
        r = np.where(self.free, ev.residual, 0.0)
        raise _IncrementFailed(
            f"no convergence in {max_iterations} iterations (residual {residuals[-1]:.3e} N, {self._worst_node(r)})"
        )

    def _worst_node(self, r: np.ndarray) -> str:
        """Where the largest free residual ``r`` (per node) sits, in words."""
        worst = int(np.argmax(np.linalg.norm(r, axis=1)))
        where = self.describe_node(worst) if self.describe_node is not None else f"node {worst}"
        return f"largest {np.linalg.norm(r[worst]):.3e} N (N mm on a rotation) at {where}"

    def _line_search(
        self, u: np.ndarray, du: np.ndarray, ev: Evaluation, target: LoadState
    ) -> tuple[np.ndarray, Evaluation | None]:
        """Step length a in (0, 1] on the directional derivative s(a) = du . R(u + a du): the full
        step if |s(1)| <= line_search_tolerance |s(0)|, else regula falsi on the bracket
        [last a with s < 0, first a with s > 0]. A loose tolerance lets a step overshoot the
        minimum along a soft, stiffening mode (a tibia sliding on its plateaus) by nearly a
        factor of two, and the iterates then rock from side to side. A step length that inverts
        an element bounds the bracket from above; a search that runs out of evaluations there
        returns its last tested length that did not.

        Returns the new state and, when it is the full step evaluated with its tangent
        (``line_search_full_step_tangent``), that evaluation, for the next iteration to use."""
        s0 = float(np.sum(du * ev.residual))
        opt = self.options
        eta = opt.line_search_tolerance
        lo, s_lo = 0.0, s0
        hi, s_hi = None, None
        alpha = 1.0
        for k in range(opt.line_search_evaluations):
            x = u + alpha * du
            with_tangent = k == 0 and opt.line_search_full_step_tangent
            trial = self.problem.evaluate(x, target, want_tangent=with_tangent)
            kept = trial if with_tangent else None
            if trial.inverted:
                hi, s_hi = alpha, None
            elif s0 >= 0.0:  # not a descent direction for the energy: nothing to search along
                return x, kept
            else:
                s1 = float(np.sum(du * trial.residual))
                if abs(s1) <= eta * abs(s0):
                    return x, kept
                if s1 < 0.0:
                    if hi is None:  # still descending at the full step: take it
                        return x, kept
                    lo, s_lo = alpha, s1
                else:
                    hi, s_hi = alpha, s1
            if s_hi is None:
                alpha = 0.5 * (lo + hi)
            else:
                alpha = lo + (hi - lo) * s_lo / (s_lo - s_hi)
                alpha = float(np.clip(alpha, lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo)))
        if s_hi is None and lo > 0.0:
            # out of evaluations with the bracket's far end inverted: the next bisection point
            # is untested and may invert too (a crushed element ends the increment); the near
            # end is a tested state that lowers the energy
            return u + lo * du, None
        return u + alpha * du, None

    def _multipliers(self) -> list:
        contact = getattr(self.problem, "contact", None)
        return [p.multiplier.numpy().copy() for p in contact.passes] if contact is not None else []

    def _restore_multipliers(self, saved: list) -> None:
        contact = getattr(self.problem, "contact", None)
        for p, lam in zip(contact.passes if contact is not None else [], saved, strict=True):
            p.multiplier.assign(lam)

    def problem_augments(self, round_: int) -> bool:
        augment = getattr(self.problem, "augment", None)
        return bool(augment(round_)) if augment is not None else False

    def _told(self, name: str, t: float, iterations: int, began: float, failure: str | None) -> None:
        """``on_increment``, if set, of an increment that began at ``began`` (perf_counter, s)."""
        if self.on_increment is not None:
            self.on_increment(name, t, iterations, time.perf_counter() - began, failure)

    def run_step(self, name: str, target: LoadState, increments: int = 1) -> StepStats:
        """Ramp loads linearly from the current state to ``target`` in ``increments`` parts.
        ``reached`` is then the share of the step done: 1 after success; after a failure, the
        load factor of the converged state the solver was left at."""
        opt = self.options
        stats = StepStats(name)
        self.reached = 0.0
        t0 = time.perf_counter()
        start = self.loads.copy()
        done, dt = 0.0, 1.0 / max(1, int(increments))
        nominal = dt
        easy = 0
        # a step whose loads do not change along it (a state solved again: springs re-anchored
        # by a settle or traverse pass, gaps closed, a tighter tolerance) poses the whole problem in every increment,
        # so a cutback would only repeat the increment that failed
        nothing_ramped = start.same_as(target)
        while done < 1.0 - 1e-12:
            dt = min(dt, 1.0 - done)
            t = done + dt
            last = t >= 1.0 - 1e-12
            path = None if last or opt.path_rtol is None else max(opt.path_rtol, opt.rtol)
            began = time.perf_counter()
            try:
                rec = self._increment(start.blend(target, t), stats, t, rtol=path)
            except _IncrementFailed as exc:
                self._told(name, t, exc.iterations, began, str(exc))
                stats.failed_iterations += exc.iterations
                stats.cutbacks += 1
                if stats.cutbacks > opt.max_cutbacks or dt / 2 < opt.min_increment or nothing_ramped:
                    stats.seconds = time.perf_counter() - t0
                    where = "with loads that do not change along it" if nothing_ramped else f"at load factor {t:.4f}"
                    if exc.inverted is not None:
                        e, j = exc.inverted
                        raise InvertedElementError(
                            e, self.problem.solid.mesh.centroids()[e], j, f"in step {name!r} {where}"
                        ) from None
                    raise ConvergenceError(f"step {name!r} failed {where}: {exc}") from None
                dt /= 2
                easy = 0
                continue
            rounds = 0
            saved = self._multipliers()
            while opt.augment and (last or opt.augment_each_increment) and self.problem_augments(rounds):
                # augmented Lagrangian: same load, updated contact multipliers
                rounds += 1
                try:
                    more = self._increment(start.blend(target, t), stats, t, opt.augment_max_iterations)
                except _IncrementFailed as exc:
                    # keep the last converged state and its multipliers (gaps just above tolerance)
                    stats.failed_iterations += exc.iterations
                    stats.augmentation_failures += 1
                    self._restore_multipliers(saved)
                    self.last = self.problem.evaluate(self.u, start.blend(target, t), want_tangent=False)
                    break
                saved = self._multipliers()
                rec = IncrementRecord(
                    t,
                    rec.iterations + more.iterations,
                    rec.residuals + more.residuals,
                    rec.linear_iterations + more.linear_iterations,
                )
            stats.augmentations += rounds
            self._told(name, t, rec.iterations, began, None)
            stats.increments.append(rec)
            done = t
            self.loads = start.blend(target, t)
            self.reached = done
            easy = easy + 1 if rec.iterations <= 5 else 0
            if easy >= 2 and dt < nominal:
                dt, easy = min(2 * dt, nominal), 0
        stats.seconds = time.perf_counter() - t0
        return stats
