"""A study's maps, case beside case at one instant, one colour scale across the cases of a
figure: the tibial plateaus' contact pressure (MPa) and the largest principal logarithmic strain
(%) of the tibial and the femoral cartilage's superficial and deepest element layers. Drawn from
each case's fields file (``fields/stance_PPP.vtu``) on its knee's reference geometry, the tibia
seen from above (X anterior up, Z across), the femoral condyles unrolled, so they need no solved
state."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.tri import Triangulation  # noqa: E402

from warpknee.report.figures import plateau_axis_label  # noqa: E402

SIDES = ("medial", "lateral")


def _plateau_triangles(mesh, side: str) -> tuple[np.ndarray, np.ndarray]:
    """The articular surface's nodes and its quads split in triangles (local node numbers)."""
    quads = mesh.surfaces[f"tibial cartilage {side} articular"]
    nodes = np.unique(quads)
    local = np.searchsorted(nodes, quads)
    return nodes, np.concatenate([local[:, [0, 1, 2]], local[:, [0, 2, 3]]])


def max_principal_pct(log_strain: np.ndarray) -> np.ndarray:
    """Largest principal value (%) of each element's logarithmic strain, (m, 9) row-major."""
    return 100.0 * np.linalg.eigvalsh(np.asarray(log_strain).reshape(-1, 3, 3))[:, -1]


def plateau_pressure_grid(panels: list[tuple[str, np.ndarray]], mesh, side_of_knee: str, path, title: str) -> Path:
    """One panel per case (name, nodal contact pressure (MPa) on ``mesh``), both plateaus each,
    one colour scale: the largest pressure of any case."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    vmax = max([float(np.max(p)) for _, p in panels] + [1e-9])
    n = len(panels)
    fig, axes = plt.subplots(n, 1, figsize=(7.0, 3.6 * n), squeeze=False)
    image = None
    for ax, (name, pressure) in zip(axes[:, 0], panels, strict=True):
        for side in SIDES:
            nodes, tri = _plateau_triangles(mesh, side)
            x = mesh.points[nodes]
            t = Triangulation(x[:, 2], x[:, 0], tri)
            image = ax.tripcolor(t, pressure[nodes], shading="gouraud", cmap="inferno", vmin=0.0, vmax=vmax)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=10)
        ax.set_ylabel("X, posterior - anterior (mm)")
    axes[-1, 0].set_xlabel(plateau_axis_label(side_of_knee))
    fig.colorbar(image, ax=axes[:, 0].tolist(), label="contact pressure (MPa)", shrink=0.8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _sagittal_centre(points: np.ndarray) -> np.ndarray:
    """Least-squares centre (X, Y, mm) of the circle through ``points`` seen from the side."""
    a = np.c_[2.0 * points[:, 0], 2.0 * points[:, 1], np.ones(len(points))]
    b = points[:, 0] ** 2 + points[:, 1] ** 2
    return np.linalg.lstsq(a, b, rcond=None)[0][:2]


def tibial_map_coordinates(mesh, layers: dict) -> dict[str, np.ndarray]:
    """Per plateau, its cartilage elements' centres seen from above: (Z across, X anterior), mm."""
    out = {}
    for side in SIDES:
        centres = mesh.points[mesh.hexes[layers[f"tibial cartilage {side}"][0]]].mean(axis=2)
        out[side] = centres[..., [2, 0]]
    return out


def femoral_map_coordinates(mesh, layers: dict) -> dict[str, np.ndarray]:
    """Per condyle, its cartilage elements' centres unrolled about the condyles' sagittal centre:
    (Z across, arc length from the most distal point, anterior positive), mm. The condyles wrap
    round from the posterior to the anterior femur, so no single view shows them flat."""
    centres = {side: mesh.points[mesh.hexes[layers[f"femoral cartilage {side}"][0]]].mean(axis=2) for side in SIDES}
    bone_side = np.concatenate([c[-1] for c in centres.values()])
    centre = _sagittal_centre(bone_side)
    radius = float(np.mean(np.hypot(bone_side[:, 0] - centre[0], bone_side[:, 1] - centre[1])))
    out = {}
    for side, c in centres.items():
        angle = np.arctan2(c[..., 0] - centre[0], -(c[..., 1] - centre[1]))
        out[side] = np.stack([c[..., 2], radius * angle], axis=-1)
    return out


CARTILAGE_MAPS = {
    "tibial": (tibial_map_coordinates, "X, posterior - anterior (mm)"),
    "femoral": (femoral_map_coordinates, "unrolled, posterior - anterior (mm)"),
}


def cartilage_strain_grid(
    panels: list[tuple[str, np.ndarray]],
    mesh,
    layers: dict,
    side_of_knee: str,
    path,
    title: str,
    tissue: str = "tibial",
) -> Path:
    """Per case (name, each element's largest principal strain, %), the ``tissue`` ("tibial" or
    "femoral") cartilage's superficial (left) and deepest (right) element layers of both
    compartments, one colour scale: the largest strain of any case in these layers."""
    coordinates, vertical_label = CARTILAGE_MAPS[tissue]
    where = coordinates(mesh, layers)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    depth = {"superficial": 0, "deepest": -1}
    values = []
    for _, strain in panels:
        for side in SIDES:
            k_c = layers[f"{tissue} cartilage {side}"][0]
            values += [float(np.max(strain[k_c[d]])) for d in depth.values()]
    vmax = max(values + [1e-9])
    n = len(panels)
    fig, axes = plt.subplots(n, 2, figsize=(11.0, 3.4 * n), squeeze=False)
    image = None
    for row, (name, strain) in enumerate(panels):
        for col, (label, d) in enumerate(depth.items()):
            ax = axes[row, col]
            for side in SIDES:
                elements = layers[f"{tissue} cartilage {side}"][0][d]
                xy = where[side][d]
                t = Triangulation(xy[:, 0], xy[:, 1])
                image = ax.tripcolor(t, strain[elements], shading="gouraud", cmap="viridis", vmin=0.0, vmax=vmax)
            ax.set_aspect("equal")
            ax.set_title(f"{name}: {label} layer", fontsize=10)
        axes[row, 0].set_ylabel(vertical_label)
    for ax in axes[-1]:
        ax.set_xlabel(plateau_axis_label(side_of_knee))
    fig.colorbar(image, ax=axes.ravel().tolist(), label="largest principal log strain (%)", shrink=0.8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_KNEES: dict[str, object] = {}


def knee_of(summary: dict):
    """The built-in knee a stance run's ``summary`` ran on: its model, the dimensions it changed
    and its side (the tissues do not change the mesh), built once per process."""
    import json

    from warpknee.geometry.knee.dimensions import KneeDimensions
    from warpknee.knee.model import Knee

    meta = summary["meta"]
    key = json.dumps([meta["model"], meta.get("dimensions") or {}, meta.get("side", "right")], sort_keys=True)
    if key not in _KNEES:
        knee = Knee.parametric(meta["model"], KneeDimensions(**(meta.get("dimensions") or {})))
        _KNEES[key] = knee.for_side(meta.get("side", "right"))
    return _KNEES[key]


def study_maps(folder: Path, summaries: dict[str, dict], knee_of=knee_of) -> dict[str, str]:
    """The maps of every instant that at least one case solved: ``figures/plateau_pressure_PPP.png``,
    ``figures/tibial_strain_PPP.png`` and ``figures/femoral_strain_PPP.png``. ``summaries``: each
    case's summary.json by name;
    ``knee_of(summary)``: the knee a case ran on (its mesh and layers). Cases are drawn together
    only where their knees share a mesh (the first case's, with its side)."""
    import meshio

    written: dict[str, str] = {}
    by_instant: dict[float, list[tuple[str, Path]]] = {}
    knees = {}
    for name, summary in summaries.items():
        for inst in summary["instants"]:
            fields = inst.get("fields")
            if inst["converged"] and fields:
                vtu = Path(folder) / "cases" / Path(fields).parent.parent.name / "fields" / Path(fields).name
                if vtu.is_file():
                    by_instant.setdefault(inst["stance_pct"], []).append((name, vtu))
                    knees.setdefault(name, summary)
    for pct, cases in sorted(by_instant.items()):
        first = knee_of(knees[cases[0][0]])
        same = [(n, v) for n, v in cases if knee_of(knees[n]).mesh.n_nodes == first.mesh.n_nodes]
        pressure, strain = [], []
        for name, vtu in same:
            data = meshio.read(vtu)
            pressure.append((name, np.asarray(data.point_data["contact_pressure"])))
            strain.append((name, max_principal_pct(data.cell_data["log_strain"][0])))
        tag = f"{pct:05.1f}"
        written[f"plateau_pressure_{tag}"] = str(
            plateau_pressure_grid(
                pressure,
                first.mesh,
                first.side,
                Path(folder) / "figures" / f"plateau_pressure_{tag}.png",
                f"Tibial plateau pressure at {pct:g} % of stance",
            )
        )
        for tissue in CARTILAGE_MAPS:
            written[f"{tissue}_strain_{tag}"] = str(
                cartilage_strain_grid(
                    strain,
                    first.mesh,
                    first.layers,
                    first.side,
                    Path(folder) / "figures" / f"{tissue}_strain_{tag}.png",
                    f"{tissue.capitalize()} cartilage strain at {pct:g} % of stance",
                    tissue,
                )
            )
    return written
