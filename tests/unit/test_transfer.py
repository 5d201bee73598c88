"""Fields carried from one hexahedral mesh onto another (geometry.transfer): trilinear
interpolation in the located source element reproduces linear fields exactly, inside the source
and a little outside its facetted boundary alike."""

import numpy as np
import pytest

from warpknee.geometry.generators import box_mesh
from warpknee.geometry.transfer import HexLocator, natural_coordinates, nearest_average, shape_functions


def _bent(mesh, amplitude=0.3):
    """The box bent along its length: curved faces, so a finer mesh's boundary nodes lie off the
    coarse one's facets."""
    p = mesh.points.copy()
    p[:, 2] += amplitude * np.sin(p[:, 0] / 10.0 * np.pi)
    mesh.points = p
    return mesh


def test_natural_coordinates_invert_the_trilinear_map():
    rng = np.random.default_rng(0)
    corners = box_mesh((2.0, 3.0, 1.5), (1, 1, 1), distortion=0.15, seed=3)
    x8 = corners.points[corners.hexes[0]]
    xi = rng.uniform(-1.3, 1.3, size=(50, 3))
    x = shape_functions(xi) @ x8
    found, miss = natural_coordinates(np.repeat(x8[None], 50, axis=0), x)
    np.testing.assert_allclose(found, xi, atol=1e-10)
    assert miss.max() < 1e-10
    np.testing.assert_allclose(shape_functions(xi).sum(axis=1), 1.0, atol=1e-14)


def test_a_linear_field_carries_over_exactly_onto_a_finer_bent_mesh():
    coarse = _bent(box_mesh((10.0, 6.0, 4.0), (3, 2, 2)))
    fine = _bent(box_mesh((10.0, 6.0, 4.0), (7, 5, 3)))
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    locator = HexLocator(coarse.points, coarse.hexes)
    at = locator.locate(fine.points)
    # the bend puts fine boundary nodes outside the coarse facets: extrapolated, still exact
    assert 0.0 < at.outside.max() < 0.1
    assert (at.outside == 0.0).mean() > 0.5
    carried = locator.interpolate(coarse.points @ a.T + b, at)
    np.testing.assert_allclose(carried, fine.points @ a.T + b, atol=1e-12)
    # a nonlinear field only approximately, to second order in the source's element size
    errors = []
    for divisions in (3, 6):
        source = _bent(box_mesh((10.0, 6.0, 4.0), (divisions, 2, 2)))
        loc = HexLocator(source.points, source.hexes)
        got = loc.interpolate(np.sin(source.points[:, 0] / 3.0), loc.locate(fine.points))
        errors.append(np.abs(got - np.sin(fine.points[:, 0] / 3.0)).max())
    assert errors[1] > 0.0 and 3.0 < errors[0] / errors[1] < 6.0, errors


def test_each_point_is_located_in_the_element_that_holds_it():
    mesh = box_mesh((4.0, 4.0, 4.0), (4, 4, 4))
    centroids = mesh.points[mesh.hexes].mean(axis=1)
    at = HexLocator(mesh.points, mesh.hexes).locate(centroids)
    np.testing.assert_array_equal(at.elements, np.arange(len(mesh.hexes)))
    np.testing.assert_allclose(at.xi, 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="needs hexahedra"):
        HexLocator(mesh.points, np.zeros((0, 8), dtype=int))


def test_surface_values_carry_over_by_their_nearest_points():
    rng = np.random.default_rng(2)
    source = rng.uniform(size=(40, 3))
    values = rng.uniform(size=40)
    # at the source points themselves: the values; a constant: the constant everywhere
    np.testing.assert_allclose(nearest_average(source, values, source), values, atol=1e-6)
    target = rng.uniform(size=(25, 3))
    np.testing.assert_allclose(nearest_average(source, np.full(40, 3.5), target), 3.5)
    assert nearest_average(np.zeros((0, 3)), np.zeros(0), target).shape == (25,)
