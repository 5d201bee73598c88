"""3-D pictures of the knee's state with pyvista, rendered off screen to PNG (no display needed).

pyvista is the ``viz`` extra: without it these functions are unavailable and the studies draw
only their matplotlib figures."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from warpknee.report.frames import in_tibia_frame


def available() -> bool:
    """Whether pyvista is installed."""
    return importlib.util.find_spec("pyvista") is not None


def _surface(mesh, run, name: str):
    import pyvista as pv

    quads = mesh.surfaces[name]
    nodes = np.unique(quads)
    local = np.searchsorted(nodes, quads)
    x = in_tibia_frame(run, nodes)  # seen from above at any flexion
    faces = np.hstack([np.full((len(local), 1), 4), local]).ravel()
    return pv.PolyData(x, faces), nodes


def plateau_pressure_render(run, path: str | Path, title: str, window: tuple[int, int] = (900, 620)) -> Path:
    """Both tibial plateaus in their deformed shape, in the tibia's frame (its rigid motion taken
    back), seen from above (anterior up, lateral to the right for a right knee), coloured by
    contact pressure (MPa) from femur and menisci together, with the menisci drawn translucent
    over them."""
    import pyvista as pv

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh = run.knee.mesh
    plotter = pv.Plotter(off_screen=True, window_size=window)
    plotter.set_background("white")
    vmax = 1e-9
    plates = []
    for side in ("medial", "lateral"):
        surf, nodes = _surface(mesh, run, f"tibial cartilage {side} articular")
        p_nodes, pressure, _ = run.plateau_pressure(side)
        values = np.zeros(len(nodes))
        values[np.searchsorted(nodes, p_nodes)] = pressure
        surf.point_data["pressure (MPa)"] = values
        plates.append(surf)
        vmax = max(vmax, float(pressure.max(initial=0.0)))
    bar = {
        "title": "pressure (MPa)",
        "color": "black",
        "vertical": True,
        "position_x": 0.86,
        "position_y": 0.15,
        "height": 0.7,
    }
    for k, surf in enumerate(plates):
        plotter.add_mesh(
            surf,
            scalars="pressure (MPa)",
            cmap="inferno",
            clim=(0.0, vmax),
            show_edges=True,
            edge_color="grey",
            line_width=0.3,
            show_scalar_bar=k == 0,
            scalar_bar_args=bar,
        )
    for side in ("medial", "lateral"):
        name = f"meniscus {side} superior"
        if name in mesh.surfaces:
            surf, _ = _surface(mesh, run, name)
            plotter.add_mesh(surf, color="lightsteelblue", opacity=0.35)
    plotter.add_text(title, font_size=11, color="black")
    # from above: looking down the tibial axis (-Y), anterior (+X) up the picture
    centre = np.mean([s.center for s in plates], axis=0)
    plotter.camera_position = [tuple(centre + np.array([0.0, 200.0, 0.0])), tuple(centre), (1.0, 0.0, 0.0)]
    plotter.reset_camera()
    plotter.screenshot(str(path))
    plotter.close()
    return path
