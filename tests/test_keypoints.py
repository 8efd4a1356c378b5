"""Keypoints: indices into their cloud, all methods deterministic, features kept, the stage."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.distance import pdist

from helpers_data import TINY_SEED, sphere_cloud, tiny_dataset  # noqa: F401
from stablegrasp import keypoints, shapes
from stablegrasp.errors import InputError
from stablegrasp.plots.dataset import contact_sheet
from stablegrasp.storage import load_npy

PARAMS = {"count": 50, "method": "feature_fps", "normal_weight": 0.5}


def _box_cloud(n: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    mesh = shapes.build_mesh("rectangular_prism", {"lx": 0.03, "ly": 0.07, "lz": 0.1}, 0.0, 1, 8)
    points, faces = trimesh.sample.sample_surface(mesh, n, seed=3)
    return points, mesh.face_normals[faces]


def test_farthest_point_sampling_picks_the_extremes_first():
    line = np.linspace(0.0, 1.0, 11)[:, None]
    chosen = keypoints.farthest_point_sampling(line, 3, start=5)
    assert chosen.tolist()[0] == 5 and sorted(chosen.tolist()[1:]) == [0, 10]


@pytest.mark.parametrize("method", keypoints.METHODS)
def test_keypoints_are_distinct_indices_into_the_cloud_and_deterministic(method):
    points, normals = sphere_cloud(500)
    chosen = keypoints.select_keypoints(points, normals, 50, method, np.random.default_rng(1))
    assert chosen.shape == (50,) and chosen.dtype == np.int64
    assert len(np.unique(chosen)) == 50 and chosen.min() >= 0 and chosen.max() < 500
    again = keypoints.select_keypoints(points, normals, 50, method, np.random.default_rng(1))
    other = keypoints.select_keypoints(points, normals, 50, method, np.random.default_rng(2))
    assert np.array_equal(chosen, again) and not np.array_equal(chosen, other)


def test_feature_fps_represents_every_face_and_drops_redundant_points():
    points, normals = _box_cloud()
    chosen = keypoints.select_keypoints(points, normals, 50, "feature_fps",
                                        np.random.default_rng(0))
    faces_seen = {tuple(np.round(n).astype(int)) for n in normals[chosen]}
    assert len(faces_seen) == 6
    features = keypoints.feature_space(points, normals)
    spread = pdist(features[chosen]).min()
    random = keypoints.select_keypoints(points, normals, 50, "random", np.random.default_rng(0))
    assert spread > 2 * pdist(features[random]).min()


def test_feature_fps_takes_points_on_the_edges_of_a_stitched_like_cloud():
    points, normals = _box_cloud()
    # blend normals near the box's vertical edges, as estimated normals are there
    near_edge = (np.abs(np.abs(points[:, 0]) - 0.015) < 0.002) & (
        np.abs(np.abs(points[:, 1]) - 0.035) < 0.002)
    corner = np.sign(points[near_edge, :2])
    normals = normals.copy()
    normals[near_edge] = np.column_stack([corner, np.zeros(len(corner))]) / np.sqrt(2)
    def edge_picks(method):
        return np.mean([np.count_nonzero(near_edge[keypoints.select_keypoints(
            points, normals, 50, method, np.random.default_rng(seed))]) for seed in range(10)])

    assert edge_picks("feature_fps") > 1.5 * edge_picks("random")


@pytest.mark.parametrize("method", keypoints.METHODS)
def test_keypoints_avoid_flipped_normals(method):
    points, normals = sphere_cloud(2000)
    flipped = np.random.default_rng(3).random(len(points)) < 0.1
    normals = np.where(flipped[:, None], -normals, normals)
    assert keypoints.consistent_normals(points, normals)[flipped].mean() < 0.05
    chosen = keypoints.select_keypoints(points, normals, 50, method, np.random.default_rng(0))
    assert not flipped[chosen].any()


def test_bad_requests_are_refused():
    points, normals = sphere_cloud(40)
    with pytest.raises(ValueError, match="method"):
        keypoints.select_keypoints(points, normals, 10, "curvature", np.random.default_rng(0))
    with pytest.raises(ValueError, match="^count is 41, more than the 40 points$"):
        keypoints.select_keypoints(points, normals, 41, "fps", np.random.default_rng(0))


def test_stage_refuses_an_unknown_method_naming_its_key_before_writing(tmp_path):
    with pytest.raises(InputError, match="^params.yaml: keypoints.method must be one of feature_fps, "
                                         "fps, random, got 'curvature'$"):
        keypoints.keypoints_dataset(tmp_path / "objects", tmp_path / "keypoints",
                                    {**PARAMS, "method": "curvature"}, TINY_SEED)
    assert not (tmp_path / "keypoints").exists()


def test_stage_refuses_more_keypoints_than_a_cloud_has_points(tiny_dataset, tmp_path):
    objects_dir, _, _ = tiny_dataset
    with pytest.raises(InputError, match=r"^params.yaml: keypoints.count is 5000, more than the 2000 "
                                         r"points of .*sphere_000/sampled.npy$"):
        keypoints.keypoints_dataset(objects_dir, tmp_path / "keypoints", {**PARAMS, "count": 5000},
                                    TINY_SEED)
    assert not (tmp_path / "keypoints").exists()


def test_stage_writes_subsets_of_the_clouds_and_the_contact_sheet(tiny_dataset, tmp_path):
    objects_dir, _, _ = tiny_dataset
    out = tmp_path / "keypoints"
    metrics = keypoints.keypoints_dataset(objects_dir, out, PARAMS, TINY_SEED,
                                          metrics_path=tmp_path / "keypoints.json")
    assert metrics["objects"] == len(shapes.KINDS)
    for kind in shapes.KINDS:
        oid = f"{kind}_000"
        for source in shapes.SOURCES:
            keys = load_npy(out / oid / f"{source}.npy")
            index = load_npy(out / oid / f"{source}_index.npy")
            assert keys.shape == (6, 50) and keys.dtype == np.float32
            assert index.shape == (50,) and index.dtype == np.int64
            cloud = load_npy(objects_dir / oid / f"{source}.npy")
            normals = load_npy(objects_dir / oid / f"{source}_normals.npy")
            assert np.array_equal(keys[:3], cloud[:, index])
            assert np.array_equal(keys[3:], normals[:, index])
    again = tmp_path / "again"
    keypoints.keypoints_dataset(objects_dir, again, PARAMS, TINY_SEED)
    assert (out / "sphere_000" / "stitched_index.npy").read_bytes() == (
        again / "sphere_000" / "stitched_index.npy").read_bytes()
    sheet = contact_sheet(objects_dir, out, tmp_path / "sheet.png", per_kind=1)
    assert sheet.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
