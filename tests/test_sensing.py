"""Depth cameras, noise, back-projection, voxels, resampling and normal estimation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from helpers_data import sphere_cloud, tiny_generate_params
from stablegrasp import sensing, shapes

GEN = tiny_generate_params()
CAM = GEN["cameras"]


def _box() -> trimesh.Trimesh:
    return shapes.build_mesh("rectangular_prism", {"lx": 0.04, "ly": 0.06, "lz": 0.08}, 0.4, 1, 8)


def _cameras(mesh: trimesh.Trimesh) -> list[sensing.Camera]:
    return sensing.ring_cameras(mesh.bounds.mean(axis=0), CAM["count"], CAM["width"],
                                CAM["height"], CAM["fov_deg"], CAM["distance"],
                                CAM["elevation_deg"], 0.3)


def test_cameras_look_at_the_target_from_the_ring():
    target = np.array([0.01, -0.02, 0.04])
    cameras = sensing.ring_cameras(target, 4, 240, 180, 35.0, 0.35, 35.0, 0.2)
    for camera in cameras:
        assert np.linalg.norm(camera.position - target) == pytest.approx(0.35)
        assert camera.position[2] - target[2] == pytest.approx(0.35 * np.sin(np.radians(35)))
        local = camera.extrinsic @ np.append(target, 1.0)
        assert local[:2] == pytest.approx([0.0, 0.0], abs=1e-12) and local[2] > 0
        assert sensing.Camera.from_json(camera.to_json()).to_json() == camera.to_json()
    azimuths = [np.arctan2(*(c.position - target)[1::-1]) for c in cameras]
    assert np.diff(np.unwrap(azimuths)) == pytest.approx([np.pi / 2] * 3)


def test_depth_is_along_the_optical_axis_and_back_projects_onto_the_surfaces():
    mesh = _box()
    scene = sensing.make_scene(mesh)
    for camera in _cameras(mesh)[:2]:
        depth = sensing.render_depth(scene, camera)
        assert depth.shape == (camera.height, camera.width) and depth.dtype == np.float32
        world = sensing.back_project(depth, camera)
        on_table = np.abs(world[:, 2]) < 1e-5
        on_mesh = sensing.surface_distance(mesh, world) < 1e-5
        assert np.all(on_table | on_mesh) and on_mesh.sum() > 1000


def test_noise_has_the_modelled_sigma_and_leaves_empty_pixels_empty():
    depth = np.full((200, 200), 0.35, dtype=np.float32)
    depth[:10] = 0.0
    base, quad = 0.0002, 0.002
    noisy = sensing.add_depth_noise(depth, base, quad, np.random.default_rng(0))
    assert noisy.dtype == np.float32 and np.all(noisy[:10] == 0)
    assert np.std(noisy[10:] - 0.35) == pytest.approx(base + quad * 0.35 ** 2, rel=0.05)


def test_voxel_downsample_averages_each_voxel():
    points = np.array([[0.0001, 0.0001, 0.0001], [0.0003, 0.0001, 0.0001], [0.0051, 0.0, 0.0]])
    views = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    centres, mean_views = sensing.voxel_downsample(points, views, 0.001)
    assert centres == pytest.approx(np.array([[0.0002, 0.0001, 0.0001], [0.0051, 0.0, 0.0]]))
    assert mean_views[0] == pytest.approx([np.sqrt(0.5), 0.0, np.sqrt(0.5)])


def test_resample_gives_exactly_count_points_deterministically():
    points, normals = sphere_cloud(300)
    few = sensing.resample(points, normals, 500, np.random.default_rng(1))
    assert few[0].shape == (500, 3) and len(np.unique(few[0], axis=0)) == 300
    many = sensing.resample(points, normals, 100, np.random.default_rng(1))
    again = sensing.resample(points, normals, 100, np.random.default_rng(1))
    assert len(np.unique(many[0], axis=0)) == 100 and np.array_equal(many[0], again[0])


@pytest.mark.parametrize("kind", ["rectangular_prism", "two_hemispheres", "cylinder"])
def test_estimated_normals_are_unit_and_outward(kind):
    sizes = shapes.draw_sizes(kind, GEN["sizes"], np.random.default_rng(2))
    mesh = shapes.build_mesh(kind, sizes, 0.5, 3, 64)
    points, faces = trimesh.sample.sample_surface_even(mesh, 1500, seed=4)
    normals = sensing.estimate_normals(points)
    assert normals.shape == points.shape
    assert np.linalg.norm(normals, axis=1) == pytest.approx(1.0)
    agree = np.einsum("ij,ij->i", normals, mesh.face_normals[faces])
    assert np.mean(agree > 0) > 0.97
    # Far from the origin (site coordinates) the same normals: Qhull sees the points centred.
    np.testing.assert_allclose(sensing.estimate_normals(points + [1e6, -2e6, 5e5]), normals,
                               atol=1e-6)


def test_stitched_cloud_of_a_box_lies_on_it_covers_it_and_points_outward():
    mesh = _box()
    cameras = _cameras(mesh)
    rng = np.random.default_rng(5)
    depths = sensing.render_views(mesh, cameras, GEN["noise"]["base"], GEN["noise"]["quadratic"],
                                  rng)
    cloud = sensing.stitch(depths, cameras, GEN["table_clearance"], GEN["voxel_size"],
                           GEN["normal_neighbours"], 2000, rng)
    assert cloud.points.shape == cloud.normals.shape == (2000, 3) and cloud.voxels >= 2000
    assert np.all(cloud.points[:, 2] >= GEN["table_clearance"])
    assert np.median(sensing.surface_distance(mesh, cloud.points)) < 0.0005
    outside = sensing.surface_distance(mesh, cloud.points + 0.003 * cloud.normals)
    assert np.mean(outside > 0.002) > 0.95


@pytest.mark.parametrize("clearance, voxel", [(0.5, None), (None, 0.5)])
def test_cameras_that_see_no_object_are_one_line_naming_the_params(clearance, voxel):
    """helper-34: a clearance of 2 m emptied the cloud (a traceback in resampling), a voxel or
    camera distance out of scale left a handful of voxels for 20-neighbour normals."""
    from stablegrasp.errors import InputError

    mesh = _box()
    cameras = _cameras(mesh)
    rng = np.random.default_rng(5)
    depths = sensing.render_views(mesh, cameras, 0.0, 0.0, rng)
    with pytest.raises(InputError, match=r"^params.yaml: the cameras see \d+ voxels of an object "
                                         r"above generate.table_clearance \([\d.]+ m\), fewer "
                                         r"than generate.normal_neighbours \(20\)"):
        sensing.stitch(depths, cameras, clearance or GEN["table_clearance"],
                       voxel or GEN["voxel_size"], 20, 2000, rng)

