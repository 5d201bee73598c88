"""Scalar measures of element tensors and per-part statistics."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from warpknee.fe.newton import NewtonSolver
from warpknee.fe.solid import ElementFields
from warpknee.geometry.meshio_io import write_hex_fields
from warpknee.store.atomic import write_atomic


def von_mises(sig: np.ndarray) -> np.ndarray:
    """Von Mises stress of (m, 3, 3) Cauchy stresses (MPa)."""
    dev = sig - np.trace(sig, axis1=1, axis2=2)[:, None, None] / 3.0 * np.eye(3)
    return np.sqrt(1.5 * np.einsum("mij,mij->m", dev, dev))


def part_statistics(
    sig: np.ndarray, log_strain: np.ndarray, jac: np.ndarray, volumes: np.ndarray, elems: np.ndarray
) -> dict:
    """Volume-weighted statistics of one part: stresses in MPa, strains in %."""
    v = volumes[elems]
    s = sig[elems]
    vm = von_mises(s)
    p = -np.trace(s, axis1=1, axis2=2) / 3.0
    eps_max = np.linalg.eigvalsh(log_strain[elems])[:, -1] * 100.0
    w = v / v.sum()
    return {
        "elements": int(len(elems)),
        "volume_mm3": float(v.sum()),
        "deformed_volume_mm3": float((v * jac[elems]).sum()),
        "von_mises_MPa": {"mean": float(w @ vm), "max": float(vm.max())},
        "pressure_MPa": {"mean": float(w @ p), "min": float(p.min()), "max": float(p.max())},
        "max_principal_log_strain_pct": {"mean": float(w @ eps_max), "max": float(eps_max.max())},
    }


def write_fields(path: Path, solver: NewtonSolver, f: ElementFields) -> None:
    prob = solver.problem
    m = prob.solid.mesh.n_elements
    n = prob.solid.mesh.n_nodes
    point = {"displacement": solver.u[:n]}
    if solver.last is not None:
        point["reaction"] = np.where(prob.prescribed, solver.last.residual, 0.0)[:n]
    if prob.contact is not None:
        pressure = np.zeros(n)
        for pair in prob.contact.pairs:
            for nodes, pr in pair.nodal_pressure().values():
                inside = nodes < n
                pressure[nodes[inside]] = np.maximum(pressure[nodes[inside]], pr[inside])
        point["contact_pressure"] = pressure
    cell = {
        "cauchy_stress": f.cauchy.reshape(m, 9),
        "log_strain": f.log_strain.reshape(m, 9),
        "J": f.jacobian,
        "von_mises": von_mises(f.cauchy),
    }
    write_atomic(path, lambda tmp: write_hex_fields(tmp, prob.solid.mesh, point, cell), suffix=".vtu")
