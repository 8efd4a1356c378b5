"""The users' cloud loader: every accepted layout, and a one-line error for each malformed file."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import open3d as o3d
import pytest

from helpers_data import on_a_table, sphere_cloud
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
    (POINTS[:1], ("only 1 point;",)),
    (np.vstack([POINTS, [[np.nan, 0, 0]]]), ("non-finite",)),
    (POINTS * 1000, ("metres",)),
    (np.zeros((100, 3)), ("only 1 distinct point (100 in all)",)),
    (POINTS * 1e-6, ("is under 5 mm, too small an object for two fingers",)),
    # metres divided by 1000 twice: a 20 cm object was accepted as 0.2 mm with a mass of 0 kg
    (POINTS * (2e-4 / np.ptp(POINTS, axis=0).max()), ("extent 0.0002 m", "metres")),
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
    _rejects(np.hstack([POINTS, -NORMALS]), "the normals point inwards at 100% of the points",
             "(flip them, or orient them if their sides vary)")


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
    edges = _ascii_ply(tmp_path / "edges.ply", "xyz", POINTS,
                       extra_header="comment a long header\n" * 400,
                       extra_rows="0 1\n").read_text()
    edges = edges.replace("end_header", "element edge 1\nproperty int vertex1\n"
                                        "property int vertex2\nend_header")
    (tmp_path / "edges.ply").write_text(edges)
    assert len(edges.split("end_header")[0]) > 4096
    assert loader.load_cloud(tmp_path / "edges.ply").points == pytest.approx(POINTS, abs=1e-6)


def test_a_forged_count_with_a_list_property_is_refused(tmp_path):
    """A list property's length is unknown, but each vertex takes at least its length field."""
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 2000000000\nproperty float x\n"
            "property float y\nproperty float z\nproperty list uchar int idx\nend_header\n")
    rows = np.zeros(len(POINTS), dtype=[("p", "<f4", 3), ("n", "u1")])
    rows["p"] = POINTS
    path = tmp_path / "list.ply"
    path.write_bytes(head.encode() + rows.tobytes())
    _rejects(path, "list.ply", "truncated file", "points of at least 13 bytes")


def test_repeated_points_count_once_toward_the_minimum(tmp_path):
    """A cloud is a set (canonical_rows): 49 distinct points listed 41 times are 49 points."""
    for distinct in (49, 4):
        path = tmp_path / f"tiled{distinct}.npy"
        np.save(path, np.tile(POINTS[:distinct].T, 41))
        assert _rejects(path) == (f"{path}: only {distinct} distinct points ({41 * distinct} in "
                                  "all); at least 50 are needed")
    assert _rejects(POINTS[:49]) == "cloud.npy: only 49 points; at least 50 are needed"
    # 50 distinct points are enough, repeated or not, the repeats first or not; all are kept
    tiled = loader.load_cloud_array(np.tile(POINTS[:50].T, 41))
    assert len(tiled) == 2050 and tiled.points == pytest.approx(np.tile(POINTS[:50], (41, 1)))
    assert len(loader.load_cloud_array(np.vstack([np.repeat(POINTS[:1], 300, axis=0),
                                                  POINTS[:50]]))) == 350


def _pcd(path, fields, sizes, types, data, body, counts=None, count=len(POINTS)):
    counts = counts or [1] * len(fields)
    path.write_bytes(
        f"VERSION .7\nFIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\n"
        f"TYPE {' '.join(types)}\nCOUNT {' '.join(map(str, counts))}\nWIDTH {count}\nHEIGHT 1\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {count}\nDATA {data}\n".encode() + body)
    return path


def _ascii_rows(rows) -> bytes:
    return "".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in rows).encode()


def test_ascii_pcd_rows_must_match_the_header(tmp_path):
    """open3d skips a short line of an ASCII PCD and pads the cloud's end with (0, 0, 0)."""
    good = tmp_path / "good.pcd"
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS))
    pc.normals = o3d.utility.Vector3dVector(NORMALS)
    assert o3d.io.write_point_cloud(str(good), pc, write_ascii=True)
    head, _, body = good.read_bytes().partition(b"DATA ascii\n")
    lines = body.splitlines(keepends=True)
    for name, line in (("short", b"0.1 0.2 0.3 0 0 \n"), ("long", b"0.1 0.2 0.3 0 0 1 0.5\n")):
        path = tmp_path / f"{name}.pcd"
        path.write_bytes(head + b"DATA ascii\n" + b"".join(lines[:5] + [line] + lines[6:]))
        numbers = len(line.split())
        assert _rejects(path) == (f"{path}: data line 6 holds {numbers} numbers for the 6 "
                                  "values of a point")
    # a field of COUNT 4 gives each point's line 4 of its values
    rows = np.hstack([POINTS, np.ones((len(POINTS), 4))])
    counted = _pcd(tmp_path / "counted.pcd", ["x", "y", "z", "h"], [4] * 4, "FFFF", "ascii",
                   _ascii_rows(rows), counts=[1, 1, 1, 4])
    assert loader.load_cloud(counted).points == pytest.approx(POINTS, abs=1e-6)
    _pcd(counted, ["x", "y", "z", "h"], [4] * 4, "FFFF", "ascii", _ascii_rows(rows[:, :5]),
         counts=[1, 1, 1, 4])
    assert _rejects(counted) == (f"{counted}: data line 1 holds 5 numbers for the 7 values of a "
                                 "point")


def _lzf_literal(raw: bytes) -> bytes:
    """``raw`` as an LZF stream of literal runs (up to 32 bytes, each after its length - 1)."""
    return b"".join(bytes([len(raw[k:k + 32]) - 1]) + raw[k:k + 32] for k in range(0, len(raw), 32))


def test_binary_pcd_fields_open3d_reads_as_zeros_are_refused(tmp_path):
    """open3d 0.20 reads binary PCD fields only as 4-byte floats or 1-, 2- or 4-byte integers:
    8-byte doubles come out as 0, the cloud as one point (or its normals as zero vectors)."""
    xyz = ["x", "y", "z"]
    double = _pcd(tmp_path / "double.pcd", xyz, [8] * 3, "FFF", "binary",
                  POINTS.astype("<f8").tobytes())
    assert _rejects(double) == (f"{double}: field x holds 8-byte floats in binary data, which "
                                "open3d reads as 0; save it as 4-byte floats (SIZE 4)")
    rows = np.zeros(len(POINTS), dtype=[("p", "<f4", 3), ("n", "<f8", 3)])
    rows["p"], rows["n"] = POINTS, NORMALS
    normals = _pcd(tmp_path / "normals.pcd", xyz + ["normal_x", "normal_y", "normal_z"],
                   [4, 4, 4, 8, 8, 8], "FFFFFF", "binary", rows.tobytes())
    assert _rejects(normals) == (f"{normals}: field normal_x holds 8-byte floats in binary "
                                 "data, which open3d reads as 0; save it as 4-byte floats (SIZE 4)")
    long_ints = _pcd(tmp_path / "long.pcd", xyz, [8] * 3, "iii", "binary",
                     (POINTS * 1000).astype("<i8").tobytes())
    assert _rejects(long_ints) == (f"{long_ints}: field x holds 8-byte integers in binary data, "
                                   "which open3d reads as 0; save it as 4-byte floats (SIZE 4)")
    raw = POINTS.T.astype("<f8").tobytes()  # compressed data go field by field
    packed = _lzf_literal(raw)
    compressed = _pcd(tmp_path / "compressed.pcd", xyz, [8] * 3, "FFF", "binary_compressed",
                      np.array([len(packed), len(raw)], dtype="<u4").tobytes() + packed)
    _rejects(compressed, "field x holds 8-byte floats in binary data")
    # read right: the same stream of 4-byte floats, ASCII doubles, and a double nobody reads
    raw = POINTS.T.astype("<f4").tobytes()
    packed = _lzf_literal(raw)
    _pcd(compressed, xyz, [4] * 3, "FFF", "binary_compressed",
         np.array([len(packed), len(raw)], dtype="<u4").tobytes() + packed)
    assert loader.load_cloud(compressed).points == pytest.approx(POINTS, abs=1e-6)
    ascii_doubles = _pcd(tmp_path / "ascii.pcd", xyz, [8] * 3, "FFF", "ascii", _ascii_rows(POINTS))
    assert loader.load_cloud(ascii_doubles).points == pytest.approx(POINTS, abs=1e-6)
    stamped = np.zeros(len(POINTS), dtype=[("p", "<f4", 3), ("t", "<f8")])
    stamped["p"], stamped["t"] = POINTS, 1.7e9
    stamped = _pcd(tmp_path / "stamped.pcd", xyz + ["t"], [4, 4, 4, 8], "FFFF", "binary",
                   stamped.tobytes())
    assert loader.load_cloud(stamped).points == pytest.approx(POINTS, abs=1e-6)


def test_a_ply_mesh_is_refused(tmp_path):
    """open3d reads a mesh's vertices as a cloud: too few, and on its corners, for normals."""
    box = o3d.geometry.TriangleMesh.create_box(0.05, 0.05, 0.05)
    after = tmp_path / "after.ply"
    assert o3d.io.write_triangle_mesh(str(after), box)
    message = ("holds a mesh (12 faces), not a point cloud: sample points from its surface (the "
               "mesh itself is critical-mass's input)")
    assert _rejects(after) == f"{after}: {message}"
    before = _ascii_ply(tmp_path / "before.ply", "xyz", POINTS, extra_header=(
        "element face 12\nproperty list uchar int vertex_indices\n"))
    assert _rejects(before) == f"{before}: {message}"
    strips = _ascii_ply(tmp_path / "strips.ply", "xyz", POINTS, extra_header=(
        "element tristrips 1\nproperty list int int vertex_indices\n"))
    assert _rejects(strips) == f"{strips}: {message.replace('12 faces', '1 triangle strip')}"
    # a face element of no faces holds no mesh
    empty = _ascii_ply(tmp_path / "empty.ply", "xyz", POINTS, extra_header=(
        "element face 0\nproperty list uchar int vertex_indices\n"))
    assert loader.load_cloud(empty).points == pytest.approx(POINTS, abs=1e-6)


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_a_header_announcing_no_points_says_so(tmp_path, suffix):
    path = tmp_path / f"none{suffix}"
    if suffix == ".ply":
        _ascii_ply(path, "xyz", POINTS[:0])
    else:
        _pcd(path, ["x", "y", "z"], [4] * 3, "FFF", "ascii", b"", count=0)
    assert _rejects(path) == f"{path}: the header announces no points"


def test_a_binary_ply_in_the_wrong_byte_order_says_so(tmp_path, capfd):
    """Read the other way round, float32 values cast to doubles (their low bytes 0) are all
    subnormal, other values of every magnitude: not identical points, nor millimetres."""
    head = ("ply\nformat binary_big_endian 1.0\nelement vertex 200\nproperty double x\n"
            "property double y\nproperty double z\nend_header\n")
    values = POINTS.astype(np.float32).astype("<f8")
    path = tmp_path / "swapped.ply"
    path.write_bytes(head.encode() + values.tobytes())
    first = abs(float(values.view(">f8")[0, 0]))
    assert 0 < first < 1e-300
    assert _rejects(path) == (f"{path}: the values are not plausible coordinates (such as "
                              f"{first:.3g}): check the file's byte order")
    floats = tmp_path / "floats.ply"
    floats.write_bytes(head.replace("double", "float").encode() + POINTS.astype("<f4").tobytes())
    _rejects(floats, "floats.ply", "check the file's byte order")
    # the right byte order is read, and a point of NaN is reported as one
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.vstack([POINTS, [[np.nan] * 3]])))
    nan = tmp_path / "nan.ply"
    assert o3d.io.write_point_cloud(str(nan), pc)
    assert _rejects(nan) == f"{nan}: 1 points have non-finite coordinates (NaN or inf)"
    # one subnormal coordinate in a file in the right order is no sign of the wrong one
    one_odd = POINTS.astype("<f8")
    one_odd[0, 0] = 1e-39
    odd = tmp_path / "one_odd.ply"
    odd.write_bytes(head.replace("big", "little").encode() + one_odd.tobytes())
    assert loader.load_cloud(odd).points[0, 0] == 1e-39
    capfd.readouterr()


def test_points_apart_from_the_rest_are_found_once_each():
    """A stray return, or a group of any size out of reach, lies apart; an evenly sampled surface,
    of any density, has none, nor has a row of points far apart that chains to it (a face a
    depth camera saw edge on); a repeated stray is one point."""
    for count in (50, 2000):
        points, _ = sphere_cloud(count)
        found = loader.stray_points(points)
        assert len(found.rows) == 0 and found.distinct == count
        stray = np.vstack([points, [[1.0, 0.0, 0.0]]])
        assert loader.stray_points(stray).rows.tolist() == [count]
        repeated = loader.stray_points(np.vstack([points, [[1.0, 0.0, 0.0]] * 3]))
        assert repeated.rows.tolist() == [count] and repeated.distinct == count + 1
    link = loader.stray_points(POINTS).link
    assert link > 0.0
    for size in (3, 30):
        group = np.random.default_rng(3).normal([0.5, 0.0, 0.0], 1e-3, (size, 3))
        assert sorted(loader.stray_points(np.vstack([POINTS, group])).rows) == list(
            range(200, 200 + size))
    # a row out to 0.2 m in steps of half a link: its points' 8th nearest are 4 steps away
    steps = np.arange(1, int(0.2 / (0.5 * link)) + 1)
    row = [0.03, 0.0, 0.03] + np.outer(steps, [0.5 * link, 0.0, 0.0])
    assert len(loader.stray_points(np.vstack([POINTS, row])).rows) == 0
    cut = np.vstack([POINTS, row + [link, 0.0, 0.0]])  # a step longer than a link: all apart
    assert len(loader.stray_points(cut).rows) == len(row)
    # tight groups of 30 (each its own neighbourhood) half a link off, or chained 0.6 links
    # apart, are joined; the largest group is kept, even where it is not the largest
    # neighbourhood: 5 chained groups of 60 against one of 100
    gen = np.random.default_rng(3)
    edge = POINTS.max(axis=0)
    near = gen.normal(edge + [0.5 * link, 0.0, 0.0], 1e-4, (30, 3))
    assert len(loader.stray_points(np.vstack([POINTS, near])).rows) == 0
    chain = [gen.normal(edge + [0.6 * link * i, 0.0, 0.0], 1e-4, (30, 3)) for i in (1, 2, 3)]
    assert len(loader.stray_points(np.vstack([POINTS, *chain])).rows) == 0
    tight = gen.normal(0.0, 1e-3, (100, 3))
    chained = np.vstack([gen.normal([1.0 + 0.02 * i, 0.0, 0.0], 1e-3, (60, 3)) for i in range(5)])
    found = loader.stray_points(np.vstack([tight, chained]))
    assert sorted(found.rows) == list(range(100))


def test_a_table_beside_the_object_is_found_and_no_face_is_one():
    """A table the scan took in, in any frame, in any order, noisy too, is the plane found, and
    only its points; a closed object's faces, a plate's, a low pyramid's and a table cropped
    close are not."""
    import trimesh
    from scipy.spatial.transform import Rotation

    for radius in (0.2, 0.6):  # about 6 and 19 times the box's half diagonal
        points, on_table = on_a_table(radius)
        found = loader.table_plane(points)
        assert set(found.rows) >= set(range(on_table - 3)) and len(found.rows) < on_table + 60
        assert abs(found.normal[2]) > 0.999 and abs(found.offset) < 1e-3
        assert found.reach > 2 * loader.TABLE_REACH and found.distinct == len(points)
        turn = Rotation.random(random_state=1).as_matrix()
        order = np.random.default_rng(2).permutation(len(points))
        moved = loader.table_plane(points[order] @ turn.T + [0.3, -1.0, 0.5])
        assert sorted(order[moved.rows]) == sorted(found.rows)
        assert moved.normal == pytest.approx(turn @ found.normal * np.sign(
            moved.normal @ turn @ found.normal), abs=1e-6)
    noisy, on_table = on_a_table(0.3, noise=2e-3)  # a consumer depth camera's 2 mm
    assert len(set(loader.table_plane(noisy).rows) & set(range(on_table))) > 0.97 * on_table
    close, _ = on_a_table(0.045)  # the table out to 1.4 times the box's half diagonal
    assert len(loader.table_plane(close).rows) == 0
    box, _ = on_a_table(0.0321)  # the table no wider than the box's foot
    assert len(loader.table_plane(box[np.abs(box[:, 2]) > 2e-3]).rows) == 0
    gen = np.random.default_rng(3)
    for size in ((0.05, 0.04, 0.07), (0.1, 0.08, 0.005), (0.2, 0.2, 0.01)):  # plates too
        half = np.asarray(size) / 2.0
        faces = gen.uniform(-half, half, (2000, 3))
        axis = gen.choice(3, size=2000, p=[size[1] * size[2], size[0] * size[2],
                                           size[0] * size[1]] / np.dot(size, np.roll(size, 1)))
        faces[np.arange(2000), axis] = gen.choice([-1.0, 1.0], 2000) * half[axis]
        assert len(loader.table_plane(faces).rows) == 0
    pyramid = trimesh.creation.cone(0.1, 0.01, sections=4)  # low: its slopes fill the band
    assert len(loader.table_plane(trimesh.sample.sample_surface(pyramid, 2000, seed=1)[0]).rows) == 0
    grid = np.stack(np.meshgrid(np.linspace(0, 0.2, 40), np.linspace(0, 0.2, 40)), -1).reshape(-1, 2)
    pole = np.vstack([np.column_stack([grid, np.zeros(1600)]),
                      [[0.1, 0.1, z] for z in np.linspace(0.01, 0.1, 20)]])
    found = loader.table_plane(pole)  # all off it in one spot: a finite reach
    assert len(found.rows) == 1600 and np.isfinite(found.reach)
    assert len(loader.table_plane(POINTS).rows) == 0  # a sphere
    assert len(loader.table_plane(POINTS[:8]).rows) == 0


def test_a_crop_at_the_table_keeps_the_object_on_its_side():
    """The plane's normal points to the object, up or down, and the crop keeps what lies off
    the plane above it and the box's foot beside that: the table's points go, the box's stay."""
    points, on_table = on_a_table(0.3)
    for flip in (1.0, -1.0):  # the same scene upside down
        turned = points * [1.0, 1.0, flip]
        normals = turned - turned.mean(axis=0)  # outwards, only to be carried along
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        cloud = loader.load_cloud_array(np.hstack([turned, normals]))
        cropped, table, apart = loader.cropped_at_table(cloud)
        assert table.normal == pytest.approx([0.0, 0.0, flip], abs=1e-3) and apart == 0
        kept = table.kept(cloud.points)
        assert not kept[:on_table].any()
        height = points[on_table:, 2]  # the box's, above the table
        assert kept[on_table:][height > 4.0 * table.band].all()  # its foot may lose a rim
        assert kept[on_table:][height > 2.0 * table.band].mean() > 0.97
        assert not kept[on_table:][height < 0.5 * table.band].any()
        assert np.array_equal(cropped.points, cloud.points[kept])
        np.testing.assert_allclose(cropped.normals, cloud.normals[kept], rtol=0, atol=1e-15)
    sphere = loader.load_cloud_array(POINTS)
    assert table.kept(points[-1:]).tolist() == [False]  # one point off the table is no object
    same, none, _ = loader.cropped_at_table(sphere)  # no table: nothing to crop
    assert same is sphere and len(none.rows) == 0 and none.kept(POINTS).all()
    with pytest.raises(InputError, match=r"^cloud.npy: cropped at its table or floor \(28\d\d points "
                                         r"gone\): only \d\d points; at least 50 are needed$"):
        loader.cropped_at_table(loader.load_cloud_array(points[:on_table + 30], "cloud.npy"))


@pytest.mark.parametrize("noise, heavy", [(1e-3, False), (2e-3, False), (3e-4, True)])
def test_a_crop_leaves_none_of_a_noisy_tables_points_apart_from_the_object(noise, heavy):
    """The tail of the table's noise passes the crop's band (with the plane's tolerance for a
    band, at 20 000 points with 1 mm of noise, 30 to 40 of its points, out to its edge, made a
    hull of kilograms), and a heavy tail (Student's t of 3 degrees) twice the band too: none is
    kept but at the box's foot, and the box above twice the band is kept whole."""
    points, on_table = on_a_table(0.3, count=20_000, noise=0.0 if heavy else noise)
    if heavy:
        points += np.random.default_rng(3).standard_t(3, points.shape) * noise
    table = loader.table_plane(points)
    kept = table.kept(points)
    height = points @ table.normal - table.offset
    assert np.count_nonzero(height[:on_table] > table.band) > 10  # the tail the crop must take
    assert not heavy or np.count_nonzero(height[:on_table] > 2 * table.band) > 3
    foot = np.abs(points[:, :2]).max(axis=1)  # 0.025 and 0.02 m: the box's half sides
    strays = kept[:on_table] & (foot[:on_table] > 0.025 + 2 * table.spacing)
    assert not strays.any() and np.count_nonzero(kept[:on_table]) <= 3
    box = height[on_table:] > 2.0 * table.band
    assert np.count_nonzero(kept[on_table:][box]) >= 0.97 * np.count_nonzero(box)
    cropped, _, _ = loader.cropped_at_table(loader.load_cloud_array(points))
    assert np.all(np.ptp(cropped.points, axis=0) <= np.ptp(points[on_table:], axis=0))  # the box's


def test_a_crop_with_as_much_beyond_the_plane_as_before_it_is_refused():
    """A pedestal seen below the table, as many points as the box above it: which side is the
    object's is a guess (the majority had been the pedestal's, and the box was cropped away)."""
    points, on_table = on_a_table(0.3)
    box = len(points) - on_table
    angle = np.random.default_rng(5).uniform(-np.pi / 2, np.pi / 2, box + 20)
    depth = np.random.default_rng(6).uniform(0.02, 0.4, box + 20)
    pedestal = np.column_stack([0.03 * np.cos(angle), 0.03 * np.sin(angle), -depth])
    scene = np.vstack([points, pedestal])
    assert loader.table_plane(scene).far > loader.TABLE_FAR_SHARE * loader.table_plane(scene).off
    with pytest.raises(InputError, match=r"^scene.npy: cannot crop at its table or floor: 1[0-9]{2} "
                                         r"of the [23][0-9]{2} points off the plane lie on its other "
                                         r"side, so which side is the object's is not clear; crop it "
                                         r"yourself at the plane n \. p = [+-]0\.0000 m, n = "
                                         r"\([^)]*\) \(n points to the side with more of them\), "
                                         r"keeping the object's side$"):
        loader.cropped_at_table(loader.load_cloud_array(scene, "scene.npy"))
    few = np.vstack([points, pedestal[:10]])  # a few points below: a stray return, cropped
    cropped, table, _ = loader.cropped_at_table(loader.load_cloud_array(few))
    assert table.normal[2] > 0.999 and cropped.points[:, 2].min() > 0.0


def test_single_linkage_is_scipys():
    """The grid's groups are exactly scipy's single-linkage clusters cut below the link, on
    clouds of every kind: blobs, clusters, a plane, a line of growing gaps."""
    from scipy.cluster.hierarchy import fcluster, linkage

    gen = np.random.default_rng(0)
    for trial in range(40):
        count, link = int(gen.integers(50, 400)), float(gen.uniform(0.002, 0.05))
        points = [gen.normal(size=(count, 3)) * gen.uniform(0.01, 0.1),
                  np.repeat(gen.uniform(0.0, 0.2, (count // 10 + 1, 3)), 10, axis=0)[:count]
                  + gen.normal(0.0, 0.002, (count, 3)),
                  np.c_[gen.uniform(0.0, 0.1, (count, 2)), np.zeros(count)],
                  np.c_[gen.exponential(0.01, count).cumsum(), np.zeros((count, 2))]][trial % 4]
        ours = loader._single_linkage(points, link)
        theirs = fcluster(linkage(points, method="single"), t=np.nextafter(link, 0.0),
                          criterion="distance")
        pairs = set(zip(ours.tolist(), theirs.tolist()))
        assert len(pairs) == len(set(ours.tolist())) == len(set(theirs.tolist()))


def test_normals_not_kept_are_not_checked_but_their_fields_are(tmp_path):
    """A caller that reads only the points (predict) takes a file whose normals' values are
    wrong, but not a header open3d would misread."""
    inward = tmp_path / "inward.npy"
    np.save(inward, np.hstack([POINTS, -NORMALS]))
    _rejects(inward, "point inwards")
    cloud = loader.load_cloud(inward, keep_normals=False)
    assert cloud.normals is None and cloud.points == pytest.approx(POINTS)
    # some normal fields but not all: refused all the same, for open3d crashes on such a PCD
    partial = (_ascii_ply(tmp_path / "partial.ply", ["x", "y", "z", "nx", "ny"],
                          np.hstack([POINTS, NORMALS[:, :2]])),
               _pcd(tmp_path / "partial.pcd", ["x", "y", "z", "normal_x", "normal_y"], [4] * 5,
                    "FFFFF", "binary", np.hstack([POINTS, NORMALS[:, :2]]).astype("<f4").tobytes()))
    for path in partial:
        with pytest.raises(InputError, match="normal fields .* but not all"):
            loader.load_cloud(path, keep_normals=False)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS))
    pc.normals = o3d.utility.Vector3dVector(-NORMALS)
    binary = tmp_path / "inward.pcd"
    assert o3d.io.write_point_cloud(str(binary), pc)
    _rejects(binary, "point inwards")
    assert loader.load_cloud(binary, keep_normals=False).normals is None


@pytest.mark.parametrize("noise", [0.0, 3e-4, 1e-3])
def test_the_crops_band_follows_the_tables_noise_not_the_points_spacing(noise):
    """At 2 000 points on a 30 cm table the points lie about 2 cm apart, and a band of the
    plane's tolerance (5 mm) took 8 % of the box with it; the crop's band is three standard
    deviations of the table's noise (a floor of the spacing's 2 % where there is none), so the
    box keeps its foot and the table still goes."""
    points, on_table = on_a_table(0.3, count=2000, noise=noise)
    table = loader.table_plane(points)
    assert table.tolerance > 4e-3 and table.spacing > 0.015
    if noise:
        assert 2.7 * noise < table.band < 3.3 * noise
    else:
        assert table.band == pytest.approx(loader.TABLE_CROP_FLOOR * table.spacing)
    kept = table.kept(points)
    assert not kept[:on_table].any() and kept[on_table:].mean() >= 0.96


def test_the_crops_band_reaches_as_far_as_a_heavy_tail_below_the_table():
    """Under noise with a heavy tail (Student's t of 3 degrees), three robust standard deviations
    fall short of the tail; the band is the depth the table's points reach below the plane (the
    99th percentile of those within its tolerance), a side that holds none of the object but
    its foot."""
    points, on_table = on_a_table(0.3, count=20_000, noise=0.0)
    points += np.random.default_rng(3).standard_t(3, points.shape) * 3e-4
    table = loader.table_plane(points)
    height = points[:on_table] @ table.normal - table.offset
    sigma = 1.4826 * np.median(np.abs(height - np.median(height)))
    held_below = -height[(height < 0.0) & (height > -table.tolerance)]
    assert table.band > 1.2 * 3.0 * sigma
    assert table.band == pytest.approx(np.percentile(held_below, 99.0), rel=0.05)


@pytest.mark.parametrize("count, radius, centre", [(2000, 0.05, 0.15), (2000, 0.04, 0.2),
                                                   (3000, 0.08, 0.18)])
def test_a_mat_on_the_table_apart_from_the_object_is_named(count, radius, centre):
    """A mat 3 mm thick on the table beside the box stands more than twice the band above it,
    as the box does, and is kept; the points kept lie in two groups apart along the table, and
    those outside the larger are named: the mat's, or the box's where the mat has more points."""
    points, on_table = on_a_table(0.3, count=count)
    mat = np.hypot(points[:on_table, 0] - centre, points[:on_table, 1]) < radius
    points[:on_table][mat, 2] += 3e-3
    table = loader.table_plane(points)
    assert 2.0 * table.band < 3e-3 < table.tolerance
    kept = table.kept(points)
    apart = table.apart(points, kept)
    box = kept[on_table:].mean()
    assert box > 0.95 and not (apart & ~kept).any()
    if np.count_nonzero(mat) < np.count_nonzero(kept[on_table:]):
        assert np.count_nonzero(apart[:on_table]) >= 0.9 * np.count_nonzero(mat)
        assert not apart[on_table:].any()
    else:
        assert np.array_equal(apart[on_table:], kept[on_table:]) and not apart[:on_table].any()
    cropped, _, named = loader.cropped_at_table(loader.load_cloud_array(points))
    assert named == np.count_nonzero(apart) and len(cropped) == np.count_nonzero(kept)


def test_nothing_is_named_apart_for_the_objects_foot_seen_apart_or_a_stray_above_it():
    """A box whose sides are unseen between 1.5 and 5 cm up (a view from above, an occlusion):
    its foot is a group apart, under the box along the table, kept and not named; a point 17 cm
    above the box (a stray return) is kept with it (the strays' warning's part), and the box is
    neither cropped away nor named apart."""
    points, on_table = on_a_table(0.3, count=20_000)
    height = points[:, 2]
    seen = (np.arange(len(points)) < on_table) | (height < 0.015) | (height > 0.05)
    points = points[seen]
    table = loader.table_plane(points)
    kept = table.kept(points)
    foot = (np.arange(len(points)) >= on_table) & (points[:, 2] < 0.015) & (points[:, 2] > 0.004)
    assert np.count_nonzero(foot) >= 10 and kept[foot].all()
    assert not table.apart(points, kept).any()
    stray = np.vstack([points, [[0.0, 0.0, 0.24]]])
    kept = table.kept(stray)
    assert kept[-1] and kept[on_table:-1].mean() > 0.95 and not table.apart(stray, kept).any()
