"""The generate stage on a tiny dataset: files, formats, physics, clouds on and around the mesh."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from helpers_data import TINY_SEED, tiny_dataset, tiny_generate_params  # noqa: F401
from stablegrasp import dataset, sensing, shapes
from stablegrasp.errors import InputError
from stablegrasp.storage import load_json, load_npy, load_npz

#: A stitched point within this many mean point spacings of a surface point covers it.
COVER_SPACINGS = 2.0


def _ids(objects_dir):
    return [(e["id"], e["kind"]) for e in load_json(objects_dir / "index.json")["objects"]]


def _mesh(objects_dir, oid):
    return trimesh.load(objects_dir / oid / "mesh.obj", force="mesh", process=False)


def test_index_lists_every_object_in_kind_order(tiny_dataset):
    objects_dir, gen, metrics = tiny_dataset
    assert _ids(objects_dir) == [(f"{k}_000", k) for k in shapes.KINDS]
    assert metrics["objects"] == len(shapes.KINDS)
    assert set(metrics["by_kind"]) == set(shapes.KINDS)


def test_files_have_the_contract_shapes_and_dtypes(tiny_dataset):
    objects_dir, gen, _ = tiny_dataset
    cam = gen["cameras"]
    for oid, kind in _ids(objects_dir):
        for source in shapes.SOURCES:
            for name in (source, f"{source}_normals"):
                array = load_npy(objects_dir / oid / f"{name}.npy")
                assert array.shape == (3, gen["points"]) and array.dtype == np.float32
            normals = load_npy(objects_dir / oid / f"{source}_normals.npy")
            assert np.linalg.norm(normals, axis=0) == pytest.approx(1.0, abs=1e-5)
        depth = load_npz(objects_dir / oid / "depth.npz")["depth"]
        assert depth.shape == (cam["count"], cam["height"], cam["width"])
        assert depth.dtype == np.float32


def test_meta_holds_sizes_in_range_and_the_mesh_physics(tiny_dataset):
    objects_dir, gen, _ = tiny_dataset
    for oid, kind in _ids(objects_dir):
        meta = load_json(objects_dir / oid / "meta.json")
        assert meta["id"] == oid and meta["kind"] == kind
        for name, (low, high) in gen["sizes"][kind].items():
            assert low <= meta["sizes"][name] <= high
        mesh = _mesh(objects_dir, oid)
        assert mesh.is_watertight and mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-8)
        assert meta["mass"] == pytest.approx(gen["density"] * mesh.volume, rel=1e-5)
        assert meta["center_of_mass"] == pytest.approx(mesh.center_mass.tolist(), abs=1e-7)
        assert meta["extent"] == pytest.approx(mesh.extents.tolist(), abs=1e-7)
        assert np.array(meta["inertia"]).shape == (3, 3)
        assert len(meta["cameras"]) == gen["cameras"]["count"]


@pytest.mark.parametrize("source", shapes.SOURCES)
def test_normals_point_outward(tiny_dataset, source):
    objects_dir, _, _ = tiny_dataset
    for oid, kind in _ids(objects_dir):
        mesh = _mesh(objects_dir, oid)
        points = load_npy(objects_dir / oid / f"{source}.npy").T.astype(np.float64)
        normals = load_npy(objects_dir / oid / f"{source}_normals.npy").T.astype(np.float64)
        step = 0.002
        outside = ~mesh.contains(points[::10] + step * normals[::10])
        inside = mesh.contains(points[::10] - step * normals[::10])
        assert np.mean(outside) > 0.97, (oid, source)
        if source == "sampled":
            assert np.mean(inside) > 0.9, oid


def test_sampled_points_lie_on_the_mesh(tiny_dataset):
    objects_dir, _, _ = tiny_dataset
    for oid, _ in _ids(objects_dir):
        points = load_npy(objects_dir / oid / "sampled.npy").T
        assert np.max(sensing.surface_distance(_mesh(objects_dir, oid), points)) < 1e-6


def test_stitched_points_lie_on_the_mesh_within_the_noise(tiny_dataset):
    objects_dir, gen, metrics = tiny_dataset
    sigma = gen["noise"]["base"] + gen["noise"]["quadratic"] * gen["cameras"]["distance"] ** 2
    for oid, kind in _ids(objects_dir):
        points = load_npy(objects_dir / oid / "stitched.npy").T
        distance = sensing.surface_distance(_mesh(objects_dir, oid), points)
        assert np.median(distance) < sigma and np.percentile(distance, 95) < 3 * sigma, oid
        assert metrics["by_kind"][kind]["stitched_to_mesh_m"]["median"] < sigma


def test_stitched_cloud_covers_the_visible_surface_but_not_the_underside(tiny_dataset):
    objects_dir, gen, _ = tiny_dataset
    for oid, kind in _ids(objects_dir):
        meta = load_json(objects_dir / oid / "meta.json")
        mesh = _mesh(objects_dir, oid)
        cameras = [sensing.Camera.from_json(c) for c in meta["cameras"]]
        scene = sensing.make_scene(mesh)
        visible = np.vstack([sensing.back_project(sensing.render_depth(scene, c), c)
                             for c in cameras])
        visible = visible[visible[:, 2] > gen["table_clearance"]]
        stitched = load_npy(objects_dir / oid / "stitched.npy").T
        cover = COVER_SPACINGS * np.sqrt(mesh.area / gen["points"])
        gap, _ = cKDTree(stitched).query(visible)
        assert np.mean(gap < cover) > 0.98, oid
        normals = load_npy(objects_dir / oid / "stitched_normals.npy")
        assert np.mean(normals[2] < -0.9) < 0.01, oid
        if kind in ("cylinder", "rectangular_prism", "triangular_prism", "octagonal_prism"):
            # every face but the one on the table is seen: most of that area is covered
            area, faces = trimesh.sample.sample_surface_even(mesh, 3000, seed=1)
            up = mesh.face_normals[faces][:, 2] > -0.5
            gap, _ = cKDTree(stitched).query(area[up])
            assert np.mean(gap < cover) > 0.95, oid
            gap, _ = cKDTree(stitched).query(area[~up])
            assert np.mean(gap < cover) < 0.7, oid


def test_stitching_reruns_from_the_saved_depth_images(tiny_dataset):
    objects_dir, gen, _ = tiny_dataset
    oid = "two_hemispheres_000"
    again = dataset.restitch(objects_dir / oid, gen, TINY_SEED)
    assert np.array_equal(again.points.T.astype(np.float32),
                          load_npy(objects_dir / oid / "stitched.npy"))
    assert np.array_equal(again.normals.T.astype(np.float32),
                          load_npy(objects_dir / oid / "stitched_normals.npy"))


@pytest.mark.slow
def test_same_seed_gives_identical_bytes_whatever_the_workers(tmp_path):
    gen = tiny_generate_params()
    first = dataset.generate_dataset(tmp_path / "a", gen, 7, n_jobs=1)
    dataset.generate_dataset(tmp_path / "b", gen, 7, n_jobs=2)
    other = dataset.generate_dataset(tmp_path / "c", gen, 8, n_jobs=1)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*")
                   if p.is_file())
    assert len(files) == 1 + 7 * len(shapes.KINDS)
    for rel in files:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    assert (tmp_path / "a" / "sphere_000" / "sampled.npy").read_bytes() != (
        tmp_path / "c" / "sphere_000" / "sampled.npy").read_bytes()
    assert json.dumps(first["by_kind"]) != json.dumps(other["by_kind"])


@pytest.mark.parametrize("kind, sizes, missing", [
    ("cylinder", {"radius": [0.015, 0.038]}, "cylinder.height is missing (the pipeline reads it: "
                                             "cylinder draws radius, height)"),
    ("sphere", {}, "sphere.radius is missing"),
    ("rectangular_prism", None, "rectangular_prism is missing (the pipeline reads it: "
                                "rectangular_prism draws lx, ly, lz)"),
    ("sphere", 5, "sphere must be a group of keys (such as generate.sizes.sphere.radius), got 5"),
    ("two_hemispheres", "null", "two_hemispheres must be a group of keys (such as "
                                "generate.sizes.two_hemispheres.radius_large), got null"),
    ("cylinder", [0.01, 0.02], "cylinder must be a group of keys (such as "
                               "generate.sizes.cylinder.radius), got [0.01, 0.02]"),
])
def test_a_size_a_kind_needs_is_named_before_anything_is_written(tmp_path, kind, sizes, missing):
    gen = tiny_generate_params()
    if sizes is None:
        del gen["sizes"][kind]
    else:
        gen["sizes"][kind] = None if sizes == "null" else sizes
    with pytest.raises(InputError, match=f"^params.yaml: generate.sizes.{re.escape(missing)}"):
        dataset.generate_dataset(tmp_path / "objects", gen, 7, n_jobs=1)
    assert not (tmp_path / "objects").exists()


@pytest.mark.parametrize("kind, sizes, across", [
    ("sphere", {"radius": [0.015, 0.05]}, "100.0"),
    ("rectangular_prism", {"lx": [0.02, 0.1], "ly": [0.09, 0.095], "lz": [0.03, 0.12]}, "95.0"),
    ("octagonal_prism", {"radius": [0.015, 0.045], "height": [0.04, 0.12]}, "83.1"),
])
def test_objects_too_wide_for_the_hand_are_refused_before_anything_is_written(tmp_path, kind,
                                                                              sizes, across):
    gen = tiny_generate_params()
    gen["sizes"][kind] = sizes
    with pytest.raises(InputError, match=f"^params.yaml: generate.sizes.{kind} makes objects up to "
                                         f"{across} mm across at their narrowest, more than the "
                                         f"hand's 80 mm opening$"):
        dataset.generate_dataset(tmp_path / "objects", gen, 7, n_jobs=1)
    assert not (tmp_path / "objects").exists()
