"""The users' cloud loader: every accepted layout, and a one-line error for each malformed file."""

from __future__ import annotations

import pickle

import numpy as np
import open3d as o3d
import pytest

from helpers_data import sphere_cloud
from stablegrasp import loader
from stablegrasp.errors import InputError

POINTS, NORMALS = sphere_cloud(200)


def _rejects(path_or_array, *words: str) -> str:
    with pytest.raises(InputError) as err:
        if isinstance(path_or_array, np.ndarray):
            loader.load_cloud_array(path_or_array, "cloud.npy")
        else:
            loader.load_cloud(path_or_array)
    message = str(err.value)
    assert "\n" not in message
    for word in words:
        assert word in message, message
    return message


@pytest.mark.parametrize("layout", ["3xn", "nx3", "6xn", "nx6"])
def test_every_npy_orientation_is_read(tmp_path, layout):
    both = np.hstack([POINTS, NORMALS])
    array = {"3xn": POINTS.T, "nx3": POINTS, "6xn": both.T, "nx6": both}[layout]
    path = tmp_path / "cloud.npy"
    np.save(path, array.astype(np.float32))
    cloud = loader.load_cloud(path)
    assert cloud.points.shape == (200, 3) and cloud.points.dtype == np.float64
    assert cloud.points == pytest.approx(POINTS, abs=1e-6)
    assert cloud.source == path and len(cloud) == 200
    if layout.startswith("6") or layout.endswith("6"):
        assert cloud.normals == pytest.approx(NORMALS, abs=1e-6)
    else:
        assert cloud.normals is None


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
@pytest.mark.parametrize("with_normals", [False, True])
@pytest.mark.parametrize("ascii", [False, True])
def test_ply_and_pcd_are_read_with_or_without_normals(tmp_path, suffix, with_normals, ascii):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS))
    if with_normals:
        pc.normals = o3d.utility.Vector3dVector(NORMALS)
    path = tmp_path / f"cloud{suffix}"
    assert o3d.io.write_point_cloud(str(path), pc, write_ascii=ascii)
    cloud = loader.load_cloud(path)
    assert cloud.points == pytest.approx(POINTS, abs=1e-6)
    assert (cloud.normals is not None) == with_normals
    if with_normals:
        assert cloud.normals == pytest.approx(NORMALS, abs=1e-6)


def test_slightly_long_normals_are_renormalised():
    cloud = loader.load_cloud_array(np.hstack([POINTS, 1.01 * NORMALS]))
    assert np.linalg.norm(cloud.normals, axis=1) == pytest.approx(1.0)


@pytest.mark.parametrize("shape", [(3, 3), (6, 6), (3, 6), (6, 3)])
def test_ambiguous_orientation_is_refused(shape):
    _rejects(np.ones(shape), "cloud.npy", "ambiguous")


@pytest.mark.parametrize("array, words", [
    (np.ones((200, 4)), ("3xn, nx3, 6xn or nx6", "(200, 4)")),
    (np.ones(600), ("2-D",)),
    (np.ones((2, 3, 100)), ("2-D",)),
    (POINTS[:10], ("only 10 points",)),
    (np.vstack([POINTS, [[np.nan, 0, 0]]]), ("non-finite",)),
    (POINTS * 1000, ("metres",)),
    (np.zeros((100, 3)), ("identical",)),
    (np.hstack([POINTS, np.zeros_like(POINTS)]), ("not unit",)),
    (np.hstack([POINTS, 2 * NORMALS]), ("not unit",)),
    (np.hstack([POINTS, np.full_like(POINTS, np.nan)]), ("normals", "finite")),
    (np.array([["a", "b", "c"]] * 100), ("numeric",)),
])
def test_bad_arrays_are_refused(array, words):
    _rejects(array, "cloud.npy", *words)


def test_malformed_files_get_one_line_each(tmp_path):
    empty = tmp_path / "empty.npy"
    empty.touch()
    _rejects(empty, "empty.npy", "empty")
    text = tmp_path / "text.npy"
    text.write_text("0.1 0.2 0.3\n" * 100)
    _rejects(text, "text.npy", "not a NumPy")
    pickled = tmp_path / "pickled.npy"
    np.save(pickled, np.array([{"x": 1}] * 60, dtype=object), allow_pickle=True)
    _rejects(pickled, "pickled.npy", "pickle")
    raw_pickle = tmp_path / "raw.npy"
    raw_pickle.write_bytes(pickle.dumps(POINTS))
    _rejects(raw_pickle, "raw.npy", "not a NumPy")
    truncated = tmp_path / "truncated.npy"
    np.save(truncated, POINTS)
    truncated.write_bytes(truncated.read_bytes()[:500])
    _rejects(truncated, "truncated.npy")
    _rejects(tmp_path / "missing.npy", "missing.npy", "no such file")
    _rejects(tmp_path, "not a regular file")
    other = tmp_path / "cloud.xyz"
    other.write_text("0 0 0\n")
    _rejects(other, "cloud.xyz", "unsupported")


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_broken_ply_and_pcd_are_refused(tmp_path, suffix, capfd):
    garbage = tmp_path / f"garbage{suffix}"
    garbage.write_text("hello world\n")
    _rejects(garbage, f"garbage{suffix}", "not a")
    empty = tmp_path / f"empty{suffix}"
    empty.touch()
    _rejects(empty, "empty")
    good = tmp_path / f"good{suffix}"
    o3d.io.write_point_cloud(str(good), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS)))
    truncated = tmp_path / f"truncated{suffix}"
    truncated.write_bytes(good.read_bytes()[:-1000])
    _rejects(truncated, f"truncated{suffix}", "truncated")
    headless = tmp_path / f"headless{suffix}"
    header_end = good.read_bytes().index(b"end_header" if suffix == ".ply" else b"DATA")
    headless.write_bytes(good.read_bytes()[:header_end])
    _rejects(headless, f"headless{suffix}")
    capfd.readouterr()


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_truncated_ascii_files_are_refused(tmp_path, suffix):
    good = tmp_path / f"good{suffix}"
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS))
    o3d.io.write_point_cloud(str(good), pc, write_ascii=True)
    truncated = tmp_path / f"short{suffix}"
    truncated.write_bytes(good.read_bytes()[:-1000])
    _rejects(truncated, f"short{suffix}", "truncated", "for the 200 points")
