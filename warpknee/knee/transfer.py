"""An instant's final state, kept beside its record, and the start it gives the same instant on
another mesh of the same knee (``warpknee stance --start-from DIR``).

The refined knee follows the simplified knee's path to within a few per cent (25 % of stance:
the same muscle forces, contact forces and rotations to 1-4 %), but it walks that path at
20-40 s a Newton iteration: the prestrain, the rotation and the first muscle step take hours.
Started at the simplified knee's equilibrium instead (its bodies' poses copied, its
deformation and contact pressures interpolated onto the refined mesh, its muscle forces
applied), the refined knee has to find the nearby equilibrium of its own mesh, and the muscle
iteration goes on from a small imbalance: at 75 % of stance 0.707 N m after 1,436 s, against
0.499 N m after about 6,700 s along its own path (docs/stance.md, where the 25 % instant's
carried-over state is also shown not to settle). The equilibrium found is the knee's own (the
solve is the same, only its start differs); a knee with several equilibria under one load
could be led to another one than its own path reaches, which the instant's record lets one
check (its first step, ``start state``, names where it started).

The passive studies keep the same state after every level (``level_state_file``), and
``warpknee study --start-from DIR`` starts each level of a refined study from the simplified
study's state at that level (``studies.levels``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpknee.geometry.knee.dimensions import RESOLUTIONS
from warpknee.geometry.transfer import HexLocator, nearest_average
from warpknee.model.tissues import TissueProperties
from warpknee.store.checkpoint import read_checkpoint, write_checkpoint

# what an instant's start must share with the instant it starts (the meta of the stance study)
MATCHING = ("cohort", "mode", "tolerance_Nm", "adduction", "internal_rotation")
# what a passive study's level must share with the level it starts (the meta of the study);
# the knee's dimensions are compared in full (``StartState.check_knee``), not the study's record
# of those that differ from the defaults, which means another knee once a default changes
LEVEL_MATCHING = ("study", "preload_N", "quadriceps_tone_N", "axial_N")


def matching_meta(cohort_name: str, options) -> dict:
    """What a start must share with the instant it starts (``MATCHING``), from the cohort's name
    and the driver's options."""
    return {
        "cohort": cohort_name,
        "mode": options.mode,
        "tolerance_Nm": options.tolerance_Nm,
        "adduction": options.adduction,
        "internal_rotation": options.internal_rotation,
    }


def state_file(out: Path, pct: float) -> Path:
    """Where a finished instant keeps its final state (for ``--start-from``)."""
    return Path(out) / "instants" / f"stance_{pct:05.1f}.state.npz"


def level_state_file(out: Path, study: str, value: float) -> Path:
    """Where a passive study keeps the state of a finished level (``value`` on its axis: N or
    degrees), for ``--start-from``."""
    return Path(out) / "levels" / f"{study}_{value:07.1f}.state.npz"


def _passes(run) -> list:
    contact = run.layout.problem.contact
    return list(contact.passes) if contact is not None else []


def write_final_state(
    path: Path,
    run,
    muscles_N: dict[str, float],
    meta: dict,
    stance_pct: float,
    converged: bool,
    released: tuple[str, ...] = (),
) -> None:
    """Keep ``run``'s last state at ``path``: the displacements of every node (the bodies'
    translations and rotations included), the mesh they belong to, the contact multipliers with
    their slave nodes' reference positions, the muscle forces (N) that loaded it, whether the
    instant converged there (an instant that stopped keeps its last equilibrium too) and the
    knee rotations it had released ("adduction", "internal"), which an instant started from it
    leaves free from the start."""
    _write_state(
        path,
        run,
        {
            "stance_pct": float(stance_pct),
            "converged": bool(converged),
            "meta": {k: meta.get(k) for k in MATCHING},
            "muscles_N": {k: float(v) for k, v in muscles_N.items()},
            "released": list(released),
        },
    )


def write_level_state(path: Path, run, meta: dict, value: float) -> None:
    """Keep the state of a passive study's converged level (``value`` on its axis) at ``path``,
    as ``write_final_state`` keeps an instant's: no muscles load it."""
    _write_state(
        path,
        run,
        {"level": float(value), "converged": True, "meta": {k: meta.get(k) for k in LEVEL_MATCHING}, "muscles_N": {}},
    )


def _write_state(path: Path, run, info: dict) -> None:
    """Write ``run``'s state (``_state_arrays``) with ``info`` at ``path``."""
    write_checkpoint(path, *_state_arrays(run, info))


def _state_arrays(run, info: dict) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays and the mesh's description behind ``write_final_state``, with ``info``."""
    mesh, rigid = run.knee.mesh, run.layout.rigid
    parts = [n for n in mesh.element_sets if n != "all"]
    arrays = {"u": run.solver.u, "points": mesh.points, "hexes": mesh.hexes, "body_centres": rigid.centres}
    arrays.update({f"part_{i}": mesh.element_sets[name] for i, name in enumerate(parts)})
    for i, p in enumerate(_passes(run)):
        arrays[f"multiplier_{i}"] = p.multiplier.numpy()
        arrays[f"slave_points_{i}"] = mesh.points[p.slave.nodes]
    spec = run.knee.spec
    if spec is not None:  # every dimension, so that a start of another knee is told apart by name
        info = {
            "resolution": spec.resolution.to_dict(),
            "dimensions": spec.dimensions.to_dict(),
            "tissues": run.knee.tissues.to_dict(),
            **info,
        }
    info = {
        "model": run.knee.name,
        "knee_fingerprint": run.knee.fingerprint(),
        **info,
        "parts": parts,
        "bodies": [b.name for b in rigid.bodies],
        "t_base": int(rigid.t_base),
        "r_base": int(rigid.r_base),
        "passes": [[p.slave.name, p.master.name] for p in _passes(run)],
    }
    return arrays, info


def deepest_penetration(run) -> dict:
    """Where the state ``run`` was last evaluated at penetrates deepest: the largest weighted
    penetration (mm) among its contact passes' loaded constraints and the pass ("SLAVE on
    MASTER"). A state carried from a coarser mesh penetrates where the finer mesh's surfaces
    reach beyond the coarse ones' (docs/stance.md); the penalty then presses there at once."""
    passes = _passes(run)
    last = run.solver.last
    if last is not None and last.inverted:  # the evaluation stopped before its contact search
        return {"largest_penetration_mm": None, "deepest_pass": ""}
    if not passes:
        return {"largest_penetration_mm": 0.0, "deepest_pass": ""}
    depths = [p.penetration() for p in passes]
    k = int(np.argmax(depths))
    return {
        "largest_penetration_mm": float(depths[k]),
        "deepest_pass": f"{passes[k].slave.name} on {passes[k].master.name}",
    }


@dataclass
class StartState:
    """A finished instant's state (``write_final_state``), read to start an instant from."""

    path: Path
    arrays: dict[str, np.ndarray]
    info: dict

    @classmethod
    def read(
        cls,
        path: str | Path,
        meta: dict,
        at: float,
        at_key: str = "stance_pct",
        matching: tuple[str, ...] = MATCHING,
        knee=None,
        other_dimensions: bool = False,
    ) -> StartState:
        """The state at ``path``; an error names the file and what differs where it was solved
        for another computation than ``meta`` says (its ``matching`` keys: for an instant the
        cohort, mode, tolerance and angle options), or at another instant or level (``at``, kept
        as ``at_key``: ``stance_pct`` or ``level``), or on a knee of other dimensions than
        ``knee`` (``check_knee``), unless ``other_dimensions`` lets it start a knee of other
        dimensions (it is only where the solves start: they go on to this knee's equilibrium)."""
        path = Path(path)
        if not path.exists():
            what = "instant" if at_key == "stance_pct" else "level"
            raise FileNotFoundError(
                f"{path}: no final state to start from (a run of this version keeps one per "
                f"finished {what}; solve the {what} there first)"
            )
        arrays, info = read_checkpoint(path)
        kept = info.get("meta", {})
        differ = [f"{k} {kept.get(k)!r} (here {meta.get(k)!r})" for k in matching if kept.get(k) != meta.get(k)]
        if abs(float(info.get(at_key, -1.0)) - float(at)) > 1e-9:
            differ.append(f"{at_key} {info.get(at_key)!r} (here {at!r})")
        if differ:
            raise ValueError(f"{path}: a state of another computation: {', '.join(differ)}")
        start = cls(path, arrays, info)
        if knee is not None and not other_dimensions:
            start.check_knee(knee)
        return start

    def check_knee(self, knee) -> None:
        """Refuse a state solved on a knee of other dimensions or tissue properties than
        ``knee``'s, on whatever mesh: the error names each that differs (mm, degrees; the tissues'
        scales and Poisson's ratios). A state written before
        states kept their dimensions is checked by its fingerprint, recomputed from ``knee``'s
        dimensions at the state's resolution. A knee read from a mesh file (no dimensions) is
        checked by its parts and bodies when the state is carried over (``state_on``)."""
        differ = self.dimension_differences(knee)
        if differ and self.info.get("dimensions") is not None:
            raise ValueError(f"{self.path}: a state of a knee of other dimensions or tissues: {differ}")
        if differ:
            raise ValueError(f"{self.path}: a state of a knee of other dimensions or tissues ({differ})")

    def dimension_differences(self, knee) -> str:
        """How the knee this state was solved on differs from ``knee`` ("" where it does not,
        or where ``knee`` was read from a mesh file): "NAME THEIRS (here MINE), ..." for each
        dimension and tissue property, or, for a state that does not keep its dimensions, how the
        fingerprints differ."""
        if knee.spec is None:
            return ""
        mine = knee.spec.dimensions.to_dict()
        theirs = self.info.get("dimensions")
        if theirs is not None:
            # a state kept before knees had tissue properties is of the intact knee
            tissues = self.info.get("tissues") or TissueProperties().to_dict()
            differ = [f"{k} {theirs.get(k)!r} (here {v!r})" for k, v in mine.items() if theirs.get(k) != v]
            differ += [
                f"{k} {tissues.get(k)!r} (here {v!r})" for k, v in knee.tissues.to_dict().items() if tissues.get(k) != v
            ]
            return ", ".join(differ)
        known = RESOLUTIONS.get(self.model)
        if known is None:
            raise ValueError(f"{self.path}: a state of a {self.model!r} knee that does not say its dimensions")
        here = knee.fingerprint(known.to_dict())
        if here != self.info["knee_fingerprint"]:
            return (
                f"its fingerprint {self.info['knee_fingerprint']}; this knee's dimensions at the "
                f"{self.model} resolution give {here}"
            )
        return ""

    @classmethod
    def of_run(cls, run, muscles_N: dict[str, float], label: str) -> StartState:
        """``run``'s current state, kept in memory as ``write_final_state`` keeps it on disk
        (``label`` names it where a ``path`` would): to go on from it with other options."""
        arrays, info = _state_arrays(run, {"muscles_N": {k: float(v) for k, v in muscles_N.items()}})
        # copies: the run goes on changing its own arrays
        return cls(Path(label), {k: np.array(v, copy=True) for k, v in arrays.items()}, info)

    @property
    def model(self) -> str:
        return str(self.info["model"])

    @property
    def released(self) -> tuple[str, ...]:
        """The knee rotations the instant of this state had released (an older state: none)."""
        return tuple(self.info.get("released", ()))

    @property
    def muscles_N(self) -> dict[str, float]:
        return dict(self.info["muscles_N"])

    def state_on(self, run, loads) -> tuple[dict, dict]:
        """The solver state (``KneeRun.set_state``'s) this start gives ``run``'s knee under
        ``loads``, and what the transfer did (``record``): the bodies' translations and
        rotations copied, every part's nodes interpolated from the same part of the source mesh
        (slave nodes then follow their bodies), each contact pass's multipliers carried over
        from the same pass by their slave nodes' positions. The record keeps how far outside
        its source hexahedron a node lay at most (natural units) and how many nodes no nearby
        source hexahedron held (``nodes_not_located``: on a knee of other dimensions)."""
        a, info = self.arrays, self.info
        mesh, rigid = run.knee.mesh, run.layout.rigid
        names = [b.name for b in rigid.bodies]
        if names != info["bodies"] or not np.allclose(rigid.centres, a["body_centres"], atol=1e-6):
            raise ValueError(
                f"{self.path}: its bodies ({', '.join(info['bodies'])}) or their reference points "
                f"differ from this knee's ({', '.join(names)}): not the same knee"
            )
        src_u = a["u"]
        u = np.zeros_like(run.solver.u)
        nb = len(names)
        u[rigid.t_base : rigid.t_base + nb] = src_u[info["t_base"] : info["t_base"] + nb]
        u[rigid.r_base : rigid.r_base + nb] = src_u[info["r_base"] : info["r_base"] + nb]
        src_parts = {name: a[f"part_{i}"] for i, name in enumerate(info["parts"])}
        n_src_mesh = len(a["points"])
        # the state of this very mesh (an instant going on with other options): copied
        same_mesh = a["points"].shape == mesh.points.shape and np.array_equal(a["points"], mesh.points)
        same_mesh = same_mesh and np.array_equal(a["hexes"], mesh.hexes)
        done = np.zeros(mesh.n_nodes, dtype=bool)
        if same_mesh:
            u[: mesh.n_nodes] = src_u[: mesh.n_nodes]
            done[:] = True
        outside, not_located = 0.0, 0
        for name, elements in mesh.element_sets.items():
            if name == "all" or same_mesh:
                continue
            if name not in src_parts:
                raise ValueError(
                    f"{self.path}: the part {name!r} is not in the mesh it was solved on "
                    f"(its parts: {', '.join(info['parts'])})"
                )
            nodes = np.unique(mesh.hexes[elements])
            nodes = nodes[~done[nodes]]
            if not nodes.size:  # all on parts done before (a shared boundary)
                continue
            locator = HexLocator(a["points"], a["hexes"][src_parts[name]])
            at = locator.locate(mesh.points[nodes])
            u[nodes] = locator.interpolate(src_u[:n_src_mesh], at)
            done[nodes] = True
            # a node no nearby source hexahedron holds within 3 natural units (a knee of other
            # dimensions: a part moved) takes the value at its nearest hexahedron's centre
            located = np.isfinite(at.outside)
            outside = max(outside, float(at.outside[located].max(initial=0.0)))
            not_located += int((~located).sum())
        rigid.kinematics(u)  # slave nodes and muscle points from their bodies
        multipliers = []
        passes = [tuple(p) for p in info["passes"]]
        for p in _passes(run):
            key = (p.slave.name, p.master.name)
            if key not in passes:
                raise ValueError(f"{self.path}: no contact of {key[0]!r} on {key[1]!r} in the state it holds")
            k = passes.index(key)
            if np.array_equal(a[f"slave_points_{k}"], mesh.points[p.slave.nodes]):
                multipliers.append(np.maximum(a[f"multiplier_{k}"], 0.0))
                continue
            lam = nearest_average(a[f"slave_points_{k}"], a[f"multiplier_{k}"], mesh.points[p.slave.nodes])
            multipliers.append(np.maximum(lam, 0.0))
        record = {
            "from": str(self.path),
            "model": self.model,
            "source_converged": self.info.get("converged"),
            "largest_outside_natural": outside,
            "nodes_not_located": not_located,
        }
        return {"u": u, "loads": loads.copy(), "multipliers": multipliers}, record

    def change_on(self, run, since: StartState, loads) -> tuple[dict, dict]:
        """``run``'s current state plus this state's change since ``since`` (the same study's
        state at the level before), both carried onto ``run``'s mesh (``state_on``), under
        ``loads``: the finer mesh keeps its own solution of the level before, its contact where
        it lies, and takes the coarse mesh's step from there. The slave nodes follow the
        bodies' summed poses; a multiplier that the change would make negative is 0."""
        here, record = self.state_on(run, loads)
        before, _ = since.state_on(run, loads)
        u = run.solver.u + (here["u"] - before["u"])
        run.layout.rigid.kinematics(u)
        current = [p.multiplier.numpy() for p in _passes(run)]
        steps = zip(current, here["multipliers"], before["multipliers"], strict=True)
        multipliers = [np.maximum(now + (then - first), 0.0) for now, then, first in steps]
        record["change_since"] = str(since.path)
        return {"u": u, "loads": loads.copy(), "multipliers": multipliers}, record

    def impose_on(
        self, run, target, step: str, release_increments: int, since: StartState | None = None
    ) -> tuple | None:
        """Put this state onto ``run`` (a ``KneeRun``) under ``target`` (``state_on``; with
        ``since``, ``run``'s state plus the change from it, ``change_on``) and log the transfer
        as the solve ``step`` (no Newton iterations; its record, with the tissues' imbalance on
        this mesh and where the state penetrates deepest, ``deepest_penetration``). Returns the
        ``balanced`` fallback of ``KneeRun.traverse``: the loads that balance the carried-over
        tissues, to shed over ``release_increments`` increments (None for 0: never)."""
        t0 = time.perf_counter()
        state, record = self.state_on(run, target) if since is None else self.change_on(run, since, target)
        run.set_state(state)
        record.update(deepest_penetration(run))
        balanced = None
        if release_increments > 0:
            loads, record["imbalance_N"] = run.balancing_loads(target)
            balanced = (loads, release_increments)
        run.log.append({"step": step, **record, "newton_iterations": 0, "seconds": time.perf_counter() - t0})
        if run.on_solve is not None:  # a long run's progress names where it started
            run.on_solve(run.log[-1])
        return balanced
