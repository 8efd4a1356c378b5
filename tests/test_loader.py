"""The users' cloud loader: every accepted layout, and a one-line error for each malformed file."""

from __future__ import annotations

import pickle
import warnings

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


def test_the_canonical_rows_follow_the_points_not_the_file():
    """One row of each distinct point (its first), sorted by x, then y, then z; the same points
    in any order, any of them repeated, come out the same, tied coordinates included."""
    gen = np.random.default_rng(4)
    tied = POINTS[:40] + 0.001  # ties in x, and in x and y
    tied[:, 0] = np.round(tied[:, 0], 2)
    tied[:20, 1] = np.round(tied[:20, 1], 2)
    points = np.vstack([POINTS, tied])
    rows = loader.canonical_rows(points)
    assert sorted(rows.tolist()) == list(range(len(points)))
    ordered = points[rows]
    assert all(tuple(a) < tuple(b) for a, b in zip(ordered[:-1], ordered[1:]))
    for _ in range(3):
        shuffled = np.vstack([points, points[:7]])[gen.permutation(len(points) + 7)]
        again = loader.canonical_rows(shuffled)
        np.testing.assert_array_equal(shuffled[again], ordered)
        first = {tuple(p): k for k, p in reversed(list(enumerate(shuffled)))}
        assert again.tolist() == [first[tuple(p)] for p in ordered]
    assert loader.canonical_rows(np.array([[0.0, 1.0, 2.0], [-0.0, 1.0, 2.0]])).tolist() == [0]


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


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_a_forged_binary_point_count_is_refused_before_open3d_reads(tmp_path, suffix):
    """open3d would allocate for the count the header announces (24 GB for 10**9 points)."""
    good = tmp_path / f"good{suffix}"
    o3d.io.write_point_cloud(str(good), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS)))
    data = good.read_bytes()
    count = (b"element vertex 200", b"element vertex 1000000000") if suffix == ".ply" else \
        (b"POINTS 200", b"POINTS 1000000000")
    forged = tmp_path / f"forged{suffix}"
    forged.write_bytes(data.replace(*count, 1))
    header_end = data.index(b"\n", data.index(b"end_header" if suffix == ".ply" else b"DATA")) + 1
    body = len(data) - header_end  # open3d writes doubles to PLY, floats to PCD
    _rejects(forged, f"forged{suffix}", f"truncated file: {body} bytes of data for the 1000000000 "
                                        f"points of {body // len(POINTS)} bytes")


@pytest.mark.parametrize("fields, problem", [
    (("x", "y"), "the points have no z field (fields: x y)"),
    (("x", "y", "z", "nx", "ny"), "the normal fields nx ny but not all of nx ny nz"),
])
def test_ply_fields_open3d_would_fill_with_garbage_are_refused(tmp_path, fields, problem):
    head = "".join(f"property float {name}\n" for name in fields)
    path = tmp_path / "fields.ply"
    rows = np.hstack([POINTS, NORMALS])[:, :len(fields)]
    path.write_text(f"ply\nformat ascii 1.0\nelement vertex {len(rows)}\n{head}end_header\n"
                    + "".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in rows))
    _rejects(path, "fields.ply", problem)


def test_inward_normals_are_refused_and_outward_ones_taken():
    assert loader.load_cloud_array(np.hstack([POINTS, NORMALS])).normals is not None
    _rejects(np.hstack([POINTS, -NORMALS]), "the normals point inwards at 100% of the points")


def test_coordinates_inf_apart_are_one_line_without_a_warning():
    far = POINTS.copy()
    far[0, 1], far[1, 1] = 1e308, -1e308
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _rejects(far, "extent inf exceeds 3.0 m")


def _ascii_ply(path, fields, rows, extra_header="", extra_rows=""):
    head = "".join(f"property float {name}\n" for name in fields)
    path.write_text(f"ply\nformat ascii 1.0\n{extra_header}element vertex {len(rows)}\n{head}"
                    "end_header\n" + "".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in rows)
                    + extra_rows)
    return path


def test_compressed_pcd_is_read_and_a_forged_count_refused(tmp_path):
    """open3d trusts a binary_compressed file's POINTS: more than it holds crashed the process,
    fewer scrambled the points silently."""
    good = tmp_path / "good.pcd"
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS))
    pc.normals = o3d.utility.Vector3dVector(NORMALS)
    assert o3d.io.write_point_cloud(str(good), pc, compressed=True)
    assert b"DATA binary_compressed" in good.read_bytes()
    assert loader.load_cloud(good).points == pytest.approx(POINTS, abs=1e-6)
    for count in (150, 300, 10 ** 12):
        forged = tmp_path / f"forged{count}.pcd"
        forged.write_bytes(good.read_bytes().replace(b"WIDTH 200", b"WIDTH %d" % count)
                           .replace(b"POINTS 200", b"POINTS %d" % count))
        _rejects(forged, f"forged{count}.pcd", f"not the {count} points")
    short = tmp_path / "short.pcd"
    short.write_bytes(good.read_bytes()[:-100])
    _rejects(short, "short.pcd", "truncated file", "compressed data")


def test_binary_pcd_needs_data_in_lower_case(tmp_path):
    """open3d reads any DATA but binary and binary_compressed as ASCII: binary bytes as text."""
    good = tmp_path / "good.pcd"
    assert o3d.io.write_point_cloud(str(good), o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(POINTS)))
    shouted = tmp_path / "shouted.pcd"
    shouted.write_bytes(good.read_bytes().replace(b"DATA binary", b"DATA Binary"))
    _rejects(shouted, "shouted.pcd", "DATA Binary", "lower case")


@pytest.mark.parametrize("fields, late", [(("z", "y", "x"), "z y x"),
                                          (("x", "y", "z", "nz", "nx", "ny"), "nz nx ny")])
def test_ply_properties_open3d_would_shift_are_refused(tmp_path, fields, late):
    rows = np.hstack([POINTS, NORMALS])[:, [("x", "y", "z", "nx", "ny", "nz").index(f) for f in fields]]
    _rejects(_ascii_ply(tmp_path / "late.ply", fields, rows), "late.ply", f"the order {late}")
    # y before x is read right, and so taken
    swapped = _ascii_ply(tmp_path / "yxz.ply", ("y", "x", "z"), POINTS[:, [1, 0, 2]])
    assert loader.load_cloud(swapped).points == pytest.approx(POINTS, abs=1e-6)


def test_ascii_ply_rows_must_match_the_header(tmp_path):
    """open3d reads an ASCII PLY's numbers in a row, whatever the lines: a line of four numbers
    for three properties shifts every later point."""
    wide = np.hstack([POINTS, np.full((len(POINTS), 1), 0.01)])
    path = tmp_path / "wide.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 200\nproperty float x\n"
                    "property float y\nproperty float z\nend_header\n"
                    + "".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in wide))
    _rejects(path, "wide.ply", "data line 1 holds 4 numbers for the 3 properties")
    extra = _ascii_ply(tmp_path / "extra.ply", "xyz", POINTS, extra_rows="0 0 0\n")
    _rejects(extra, "extra.ply", "201 data lines for the 200 rows")
    # rows of another element after the points are its own, and a long header is read whole
    faces = _ascii_ply(tmp_path / "faces.ply", "xyz", POINTS,
                       extra_header="comment a long header\n" * 400,
                       extra_rows="3 0 1 2\n").read_text()
    faces = faces.replace("end_header", "element face 1\nproperty list uchar int vertex_indices\nend_header")
    (tmp_path / "faces.ply").write_text(faces)
    assert len(faces.split("end_header")[0]) > 4096
    assert loader.load_cloud(tmp_path / "faces.ply").points == pytest.approx(POINTS, abs=1e-6)


def test_a_forged_count_with_a_list_property_is_refused(tmp_path):
    """A list property's length is unknown, but each vertex takes at least its length field."""
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 2000000000\nproperty float x\n"
            "property float y\nproperty float z\nproperty list uchar int idx\nend_header\n")
    rows = np.zeros(len(POINTS), dtype=[("p", "<f4", 3), ("n", "u1")])
    rows["p"] = POINTS
    path = tmp_path / "list.ply"
    path.write_bytes(head.encode() + rows.tobytes())
    _rejects(path, "list.ply", "truncated file", "points of at least 13 bytes")
