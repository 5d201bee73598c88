"""Run a deck: build the problem, solve its steps, write result.json and fields.vtu."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import warpknee
from warpknee.fe.device import resolve_device
from warpknee.fe.linear import make_linear_solver
from warpknee.fe.newton import NewtonOptions, NewtonSolver, StepStats
from warpknee.fe.problem import LoadState, StaticProblem
from warpknee.fe.solid import ElementFields, HexSolid, element_parameters
from warpknee.geometry.meshio_io import write_hex_fields
from warpknee.report.atomic import write_atomic, write_json_atomic
from warpknee.report.fields import part_statistics, von_mises

from .build import Deck, StepSpec, load_deck


def build_problem(deck: Deck) -> tuple[StaticProblem, np.ndarray, dict[str, slice]]:
    """The StaticProblem of a deck, plus the pressure faces' owner surfaces."""
    mesh = deck.mesh
    device = resolve_device(deck.solver.device)
    model, params = element_parameters(mesh.n_elements, list(deck.materials.values()))
    solid = HexSolid(mesh, model, params, device, mean_dilatation=deck.solver.mean_dilatation)
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    for nodes, axes in deck.fixed:
        fixed[np.ix_(mesh.node_sets[nodes], axes)] = True
    for step in deck.steps:
        for d in step.displacements:
            fixed[np.ix_(mesh.node_sets[d.nodes], list(d.values))] = True
    surfaces = sorted({p.surface for s in deck.steps for p in s.pressures})
    spans, faces, start = {}, [], 0
    for name in surfaces:
        f = mesh.surfaces[name]
        spans[name] = slice(start, start + len(f))
        faces.append(f)
        start += len(f)
    face_arr = np.concatenate(faces) if faces else None
    return StaticProblem(solid, fixed, face_arr), fixed, spans


def _targets(deck: Deck, step: StepSpec, prev: LoadState, spans: dict[str, slice]) -> LoadState:
    """End-of-step values: displacements persist unless restated; forces and pressures are per step."""
    mesh = deck.mesh
    t = LoadState(prev.displacement.copy(), np.zeros_like(prev.force), np.zeros_like(prev.pressure))
    for d in step.displacements:
        for axis, value in d.values.items():
            t.displacement[mesh.node_sets[d.nodes], axis] = value
    for f in step.forces:
        ids = mesh.node_sets[f.nodes]
        share = f.vector if f.per_node else f.vector / len(ids)
        np.add.at(t.force, ids, share)
    for p in step.pressures:
        t.pressure[spans[p.surface]] += p.value
    return t


def _step_record(s: StepStats) -> dict:
    return {
        "name": s.name,
        "increments": len(s.increments),
        "cutbacks": s.cutbacks,
        "newton_iterations": s.newton_iterations,
        "linear_iterations": s.linear_iterations,
        "seconds": s.seconds,
        "linear_seconds": s.linear_seconds,
        "residual_history_N": [r.residuals for r in s.increments],
    }


def _fields(solver: NewtonSolver) -> ElementFields:
    """Element stresses and strains of the solver's current (last converged) state."""
    prob = solver.problem
    prob.u.assign(solver.u)
    return prob.solid.fields(prob.u)


def _result(deck: Deck, solver: NewtonSolver, steps: list[StepStats], status: str, error: str | None, wall: float,
            flds: ElementFields | None = None):  # fmt: skip
    prob = solver.problem
    mesh = deck.mesh
    reactions = {}
    ev = solver.last
    if ev is not None:
        for name, ids in mesh.node_sets.items():
            if name == "all":
                continue
            reactions[name] = {"force_N": ev.residual[ids].sum(axis=0).tolist(), "nodes": int(len(ids))}
    parts = {}
    if ev is not None:
        flds = flds if flds is not None else _fields(solver)
        for name, (_, elems) in deck.materials.items():
            parts[name] = part_statistics(flds.cauchy, flds.log_strain, flds.jacobian, prob.solid.volumes, elems)
    return {
        "warpknee_version": warpknee.__version__,
        "deck": deck.file,
        "title": deck.title,
        "status": status,
        "error": error,
        "mesh": {"nodes": mesh.n_nodes, "elements": mesh.n_elements},
        "reactions": reactions,
        "rigid": {},
        "contact": {},
        "springs": {},
        "parts": parts,
        "max_displacement_mm": float(np.linalg.norm(solver.u, axis=1).max()),
        "solver": {
            "device": prob.device,
            "linear": deck.solver.linear,
            "preconditioner": deck.solver.preconditioner if deck.solver.linear == "pcg" else None,
            "formulation": "mean-dilatation" if deck.solver.mean_dilatation else "full",
            "steps": [_step_record(s) for s in steps],
            "newton_iterations": sum(s.newton_iterations for s in steps),
            "linear_iterations": sum(s.linear_iterations for s in steps),
            "time_s": wall,
        },
    }


def write_fields(path: Path, solver: NewtonSolver, f: ElementFields) -> None:
    prob = solver.problem
    m = prob.solid.mesh.n_elements
    point = {"displacement": solver.u}
    if solver.last is not None:
        point["reaction"] = np.where(prob.fixed, solver.last.residual, 0.0)
    cell = {
        "cauchy_stress": f.cauchy.reshape(m, 9),
        "log_strain": f.log_strain.reshape(m, 9),
        "J": f.jacobian,
        "von_mises": von_mises(f.cauchy),
    }
    write_atomic(path, lambda tmp: write_hex_fields(tmp, prob.solid.mesh, point, cell), suffix=".vtu")


def run_deck(path: str | Path, out: str | Path, device: str | None = None) -> dict:
    """Solve a deck; result.json and fields.vtu are rewritten after every completed step.

    A failing step leaves the last completed state on disk, with status "failed" and the error.
    """
    t0 = time.perf_counter()
    deck = load_deck(path, device)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    problem, _, spans = build_problem(deck)
    s = deck.solver
    options = {"preconditioner": s.preconditioner, "rtol": s.linear_rtol} if s.linear == "pcg" else {}
    linear = make_linear_solver(s.linear, **options)
    solver = NewtonSolver(
        problem,
        linear,
        NewtonOptions(rtol=s.rtol, atol=s.atol, max_iterations=s.max_iterations, line_search=s.line_search,
                      max_cutbacks=s.max_cutbacks),
    )  # fmt: skip
    stats: list[StepStats] = []
    loads = problem.zero_loads()
    for step in deck.steps:
        target = _targets(deck, step, loads, spans)
        try:
            stats.append(solver.run_step(step.name, target, step.increments))
        except Exception as exc:
            result = _result(deck, solver, stats, "failed", str(exc), time.perf_counter() - t0)
            write_json_atomic(out / "result.json", result)
            raise
        loads = target
        flds = _fields(solver)
        write_fields(out / "fields.vtu", solver, flds)
        write_json_atomic(
            out / "result.json", _result(deck, solver, stats, "running", None, time.perf_counter() - t0, flds)
        )
    result = _result(deck, solver, stats, "completed", None, time.perf_counter() - t0, flds)
    write_json_atomic(out / "result.json", result)
    return result
