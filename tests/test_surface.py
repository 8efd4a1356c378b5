"""Contacts on a mesh: closest points, and the normal cone's rule at edges and vertices."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from stablegrasp.mechanics import StabilityConfig, pair_stability
from stablegrasp.shapes import canonical_mesh
from stablegrasp.surface import closest_points, cone_direction, snap_pair

HALF = 0.02


@pytest.fixture(scope="module")
def cube() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=[2 * HALF] * 3)




def test_closest_points_land_on_faces_with_outward_normals(cube):
    points = np.array([[0.03, 0.0, 0.01], [0.0, -0.019, 0.005], [0.005, 0.0, 0.05]])
    snapped, normals, faces = closest_points(cube, points)
    np.testing.assert_allclose(snapped, [[HALF, 0, 0.01], [0, -HALF, 0.005], [0.005, 0, HALF]],
                               atol=1e-12)
    np.testing.assert_allclose(normals, [[1, 0, 0], [0, -1, 0], [0, 0, 1]], atol=1e-12)
    assert faces.shape == (3,)


def test_cone_direction_inside_on_the_boundary_and_opposite():
    cone = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    inside = np.array([3.0, 1.0, 0.0]) / np.sqrt(10.0)
    np.testing.assert_allclose(cone_direction(cone, inside), inside, atol=1e-12)
    np.testing.assert_allclose(cone_direction(cone, [np.sqrt(0.5), -np.sqrt(0.5), 0.0]), [1, 0, 0],
                               atol=1e-12)
    tilted = np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0)
    np.testing.assert_allclose(cone_direction(cone, tilted), [np.sqrt(0.5), np.sqrt(0.5), 0],
                               atol=1e-12)
    np.testing.assert_allclose(cone_direction(cone, [-1.0, -1.0, 0.0]), [1, 0, 0], atol=1e-12)


def test_snap_pair_face_interior_keeps_the_face_normal(cube):
    points, normals = snap_pair(cube, [HALF, 0.005, 0.0], [-HALF, -0.004, 0.003], 0.001)
    np.testing.assert_allclose(normals, [[1, 0, 0], [-1, 0, 0]], atol=1e-12)


def test_snap_pair_on_an_edge_takes_the_grasp_axis_when_the_cone_holds_it(cube):
    edge, across = [HALF, HALF, 0.0], [-HALF, -HALF, 0.0]
    _, normals = snap_pair(cube, edge, across, 0.001)
    np.testing.assert_allclose(normals[0], [np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-9)
    _, sideways = snap_pair(cube, edge, [HALF / 2, -HALF, 0.0], 0.001)
    # The outward axis (x small, y positive) lies in the edge's cone: the normal follows it.
    axis = np.array([HALF / 2, 2 * HALF, 0.0]) / np.linalg.norm([HALF / 2, 2 * HALF, 0.0])
    np.testing.assert_allclose(sideways[0], axis, atol=1e-9)
    _, outside = snap_pair(cube, edge, [0.0, 3 * HALF, 0.0], 0.001)
    np.testing.assert_allclose(outside[0], [1, 0, 0], atol=1e-9)
    _, exact = snap_pair(cube, edge, across, 0.0)
    assert np.count_nonzero(np.isclose(np.abs(exact[0]), 1.0)) == 1


def test_snap_pair_near_an_edge_only_within_the_tolerance(cube):
    near = [HALF, HALF - 0.0005, 0.0]
    _, within = snap_pair(cube, near, [-HALF, -HALF, 0.0], 0.001)
    _, beyond = snap_pair(cube, near, [-HALF, -HALF, 0.0], 0.0002)
    assert within[0][1] > 0.5
    np.testing.assert_allclose(beyond[0], [1, 0, 0], atol=1e-12)


def test_face_to_edge_grasp_of_a_triangular_prism_holds_with_the_cone_rule():
    prism = canonical_mesh("triangular_prism", {"side": 0.05, "height": 0.06}, 1, 3)
    corner = prism.vertices[np.argmax(prism.vertices @ [1.0, 0.3, 0.0])]
    vertex_edge = np.array([corner[0], corner[1], 0.03])
    centre = np.array([0.0, 0.0, 0.03])
    face = centre - (vertex_edge - centre) / 2  # the opposite face's midline, 60 deg off each side
    config = StabilityConfig(n_directions=128)

    def s(tolerance):
        points, normals = snap_pair(prism, vertex_edge, face, tolerance)
        return pair_stability(points[0], normals[0], points[1], normals[1],
                              center=prism.center_mass, mass=prism.volume * 700.0, config=config)

    assert s(0.0) == 0.0  # a face normal 60 degrees off the axis: outside the friction cone
    assert s(0.001) > 0.0
