"""Write examples/decks/stacked_blocks.inp (or the path given): two 2 x 2 x 1 mm blocks with non-matching meshes
(4 x 4 x 2 below, 5 x 5 x 2 above) that touch at z = 1, with point sets for their contact faces."""

import sys
from pathlib import Path

import meshio
import numpy as np

from warpknee.geometry.generators import box_mesh

lower = box_mesh((2.0, 2.0, 1.0), (4, 4, 2))
upper = box_mesh((2.0, 2.0, 1.0), (5, 5, 2), origin=(0.0, 0.0, 1.0))
points = np.vstack([lower.points, upper.points])
cells = np.vstack([lower.hexes, upper.hexes + lower.n_nodes])
lower_top = np.flatnonzero(np.isclose(lower.points[:, 2], 1.0))
upper_bottom = lower.n_nodes + np.flatnonzero(np.isclose(upper.points[:, 2], 1.0))
out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent / "decks" / "stacked_blocks.inp"
meshio.Mesh(points, [("hexahedron", cells)], point_sets={"lower_top": lower_top, "upper_bottom": upper_bottom}).write(
    out
)
print(f"wrote {out}")
