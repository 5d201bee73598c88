"""A mesh reflected through the sagittal plane (HexMesh.mirrored)."""

import numpy as np

from warpknee.geometry.mesh import HEX_FACES, HexMesh
from warpknee.geometry.quality import scaled_jacobians


def _sheared_block() -> HexMesh:
    # two hexahedra of a sheared block, so the reflection is not a symmetry of the mesh
    x = np.array(
        [[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0], [0.3, 0.2, 1], [2.3, 0.2, 1], [2.3, 1.2, 1], [0.3, 1.2, 1]], float
    )
    points = np.vstack([x, x[4:] + [0.3, 0.1, 1.0]])
    hexes = np.array([[0, 1, 2, 3, 4, 5, 6, 7], [4, 5, 6, 7, 8, 9, 10, 11]])
    mesh = HexMesh(points, hexes, node_sets={"top": np.array([8, 9, 10, 11])})
    faces, _ = mesh.boundary_faces()
    mesh.surfaces["outside"] = faces
    return mesh


def _outward(mesh: HexMesh, quads: np.ndarray) -> bool:
    centre = mesh.points.mean(axis=0)
    p = mesh.points[quads]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 3] - p[:, 0])
    return bool(np.all(np.einsum("ij,ij->i", normal, p.mean(axis=1) - centre) > 0))


def test_a_mirrored_mesh_keeps_its_elements_positive_and_its_surfaces_outward():
    mesh = _sheared_block()
    left = mesh.mirrored()
    assert np.array_equal(left.points, mesh.points * [1, 1, -1])
    assert np.allclose(np.sort(scaled_jacobians(left)), np.sort(scaled_jacobians(mesh)))
    assert scaled_jacobians(left).min() > 0.0
    assert _outward(mesh, mesh.surfaces["outside"]) and _outward(left, left.surfaces["outside"])
    # the boundary it finds itself is the reflected surface, face for face
    faces, _ = left.boundary_faces()
    assert {tuple(sorted(f)) for f in faces} == {tuple(sorted(f)) for f in left.surfaces["outside"]}
    assert np.array_equal(left.node_sets["top"], mesh.node_sets["top"])
    assert np.array_equal(left.mirrored().hexes[:, HEX_FACES[0]], mesh.hexes[:, HEX_FACES[0]])
