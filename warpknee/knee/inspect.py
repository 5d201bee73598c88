"""Writing, exporting and inspecting the parametric knee's meshes."""

from __future__ import annotations

import json
from pathlib import Path

import meshio
import numpy as np

from warpknee.fe.contact_passes import MortarPass
from warpknee.fe.contact_surface import ContactSurface
from warpknee.geometry.clearance import unpaired_clearance
from warpknee.geometry.quality import layer_thicknesses, open_edges, scaled_jacobians
from warpknee.knee.model import CARTILAGE_PARTS, MENISCI


def to_meshio(knee) -> meshio.Mesh:
    """The knee's hexahedra with its element sets as cell sets and node sets as point sets."""
    m = knee.mesh
    cell_sets = {name.replace(" ", "_"): [np.asarray(ids)] for name, ids in m.element_sets.items() if name != "all"}
    point_sets = {name.replace(" ", "_"): np.asarray(ids) for name, ids in m.node_sets.items() if name != "all"}
    part = np.full(m.n_elements, -1, dtype=np.int32)

    for i, name in enumerate(CARTILAGE_PARTS + MENISCI):
        part[m.element_sets[name]] = i
    return meshio.Mesh(
        m.points, [("hexahedron", m.hexes)], cell_data={"part": [part]}, point_sets=point_sets, cell_sets=cell_sets
    )


def write_mesh(knee, path: str | Path, file_format: str | None = None) -> Path:
    """Write the mesh (any meshio format by suffix, or ``file_format``) and, beside it, the
    parameters that made it (``<name>.json``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh = to_meshio(knee)
    if path.suffix == ".vtu" or file_format == "vtu":
        # VTU keeps no sets: store them as 0/1 fields named set:...
        mesh.point_data = {
            f"set:{k}": np.isin(np.arange(len(mesh.points)), v).astype(np.uint8) for k, v in mesh.point_sets.items()
        }
        for k, v in mesh.cell_sets.items():
            mask = np.zeros(knee.mesh.n_elements, dtype=np.uint8)
            mask[v[0]] = 1
            mesh.cell_data[f"set:{k}"] = [mask]
        mesh.point_sets, mesh.cell_sets = {}, {}
    tmp = path.with_name(path.name + ".part")
    meshio.write(tmp, mesh, file_format=file_format or meshio._helpers._filetypes_from_path(path)[0])
    tmp.replace(path)
    if knee.spec is not None:
        meta = {
            "resolution": knee.spec.resolution.to_dict(),
            "dimensions": knee.spec.dimensions.to_dict(),
            "elements": knee.mesh.n_elements,
            "nodes": knee.mesh.n_nodes,
        }
        path.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    return path


def inspect(knee, device: str = "cpu") -> dict:
    """Counts, smallest scaled Jacobian, open edges per part, depth zones, thickness (mean, min,
    max) and thinnest element layer (mm), the largest initial penetration of every contact pair
    (mm), and the clearance of the surfaces no contact pair keeps out of a part
    (``knee.unpaired()``, mm, negative inside)."""
    import warp as wp

    m = knee.mesh
    sj = scaled_jacobians(m)
    parts = {}
    for name in CARTILAGE_PARTS + MENISCI:
        e = m.element_sets[name]
        entry = {"elements": int(len(e)), "min_scaled_jacobian": float(sj[e].min()), "open_edges": open_edges(m, e)}
        layers = knee.layers.get(name) if getattr(knee, "layers", None) else None
        if layers is not None:
            h = layer_thicknesses(m, *layers)
            total = h.sum(axis=0)
            entry["thickness_mm"] = {"mean": float(total.mean()), "min": float(total.min()), "max": float(total.max())}
            # the thinnest element layer shows a part squeezed to a sheet, where elements
            # invert and Newton stalls under load
            entry["thinnest_layer_mm"] = float(h.min())
            entry["layer_fractions"] = [float(v) for v in (h / total).mean(axis=1)]
        parts[name] = entry
    pen = {}
    x = wp.array(m.points, dtype=wp.vec3d, device=device)
    zero = wp.zeros(m.n_nodes, dtype=wp.vec3d, device=device)
    for c in knee.contacts:
        surfaces = [ContactSurface(n, m.surfaces[n], m.points, device) for n in (c.slave, c.master)]
        worst = np.inf
        # each surface against the other: the weighted gap of every node whose tributary area
        # the other surface covers at least half of (mortar overlap, no plane extrapolation)
        for a, b in (surfaces, surfaces[::-1]):
            mp = MortarPass(a, b, 1.0, 1.0, 1.0)
            mp.evaluate(x, zero, 2.0 * max(a.edge_length, b.edge_length))
            covered = mp.nodal_sums()[:, 0] >= 0.5 * a.node_area
            if covered.any():
                worst = min(worst, float(mp.weighted_gap()[covered].min()))
        pen[c.name] = {
            "largest_penetration_mm": max(0.0, -worst) if np.isfinite(worst) else 0.0,
            "smallest_gap_mm": worst if np.isfinite(worst) else None,
        }

    return {
        "elements": m.n_elements,
        "nodes": m.n_nodes,
        "min_scaled_jacobian": float(sj.min()),
        "non_positive_jacobians": int(np.sum(sj <= 0)),
        "parts": parts,
        "contact": pen,
        "unpaired_clearance": unpaired_clearance(m, m.points, knee.unpaired(), device),
    }
