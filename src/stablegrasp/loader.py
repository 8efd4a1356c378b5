"""Reading users' point clouds, validated once at this boundary.

A cloud is read from ``.npy`` (3 x n, n x 3, 6 x n or n x 6: rows or columns x, y, z and
optionally nx, ny, nz; never unpickled), ``.ply`` or ``.pcd`` (through open3d, with or without
normals), or taken from an array already in memory. Whatever its origin it must be finite, have
at least :data:`MIN_POINTS` points, look like metres (an extent between :data:`MIN_EXTENT_M` and
:data:`MAX_EXTENT_M`), and carry unit normals where it has any (small deviations are
renormalised) that point outwards, away from the points' mean, at most points. Every failure is
an :class:`~stablegrasp.errors.InputError`: one line naming the file and the problem.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from stablegrasp.errors import InputError
from stablegrasp.storage import load_npy, regular_file

#: Fewest points a cloud may have (the keypoint stage keeps 50).
MIN_POINTS = 50
#: Largest extent (m) of a plausible object cloud; larger means millimetres or a whole scene.
MAX_EXTENT_M = 3.0
#: Smallest extent (m): below it the points are (nearly) all identical.
MIN_EXTENT_M = 1e-4
#: Normals whose length is within this of 1 are renormalised; others are rejected.
NORMAL_TOLERANCE = 0.05
#: How much of a ``.ply``/``.pcd`` file is read to check its header.
HEADER_BYTES = 4096
_WIDTHS = (3, 6)


@dataclass(frozen=True)
class Cloud:
    """A validated cloud: ``points`` ``(n, 3)`` float64 metres, ``normals`` ``(n, 3)`` float64
    unit vectors or ``None``, and where it came from."""

    points: np.ndarray
    normals: np.ndarray | None
    source: Path

    def __len__(self) -> int:
        return len(self.points)


def _orient(array: np.ndarray, source: str | Path) -> np.ndarray:
    """``array`` as ``(n, 3)`` or ``(n, 6)``, whichever way round it came."""
    if array.ndim != 2:
        raise InputError(source, f"expected a 2-D array (3xn, nx3, 6xn or nx6), got shape "
                                 f"{array.shape}")
    rows, cols = array.shape
    if rows in _WIDTHS and cols in _WIDTHS:
        raise InputError(source, f"ambiguous orientation: shape {array.shape} could be points "
                                 f"in rows or in columns; give at least {max(_WIDTHS) + 1} points")
    if rows in _WIDTHS:
        return array.T
    if cols in _WIDTHS:
        return array
    raise InputError(source, f"expected 3xn, nx3, 6xn or nx6 (xyz and optional normals), got "
                             f"shape {array.shape}")


def _validated(points: np.ndarray, normals: np.ndarray | None, source: str | Path) -> Cloud:
    points = np.array(points, dtype=np.float64)
    if not np.all(np.isfinite(points)):
        raise InputError(source, f"{np.count_nonzero(~np.isfinite(points).all(axis=1))} points "
                                 "have non-finite coordinates (NaN or inf)")
    if len(points) < MIN_POINTS:
        raise InputError(source, f"only {len(points)} points; at least {MIN_POINTS} are needed")
    with np.errstate(over="ignore"):  # 1e308 and -1e308 are inf apart: refused as too large
        extent = float(np.max(np.ptp(points, axis=0)))
    if extent > MAX_EXTENT_M:
        raise InputError(source, f"extent {extent:.3g} exceeds {MAX_EXTENT_M} m; coordinates "
                                 "must be metres (millimetres? divide by 1000)")
    if extent < MIN_EXTENT_M:
        raise InputError(source, f"the points are all (nearly) identical: extent {extent:.3g} m")
    if normals is not None:
        normals = np.array(normals, dtype=np.float64)
        if not np.all(np.isfinite(normals)):
            raise InputError(source, "some normals are not finite (NaN or inf)")
        norms = np.linalg.norm(normals, axis=1)
        bad = np.abs(norms - 1.0) > NORMAL_TOLERANCE
        if np.any(bad):
            raise InputError(source, f"{np.count_nonzero(bad)} normals are not unit vectors "
                                     f"(lengths {norms.min():.3g} to {norms.max():.3g})")
        normals = normals / norms[:, None]
        inward = np.mean(np.einsum("ij,ij->i", normals, points - points.mean(axis=0)) < 0.0)
        if inward > 0.5:
            raise InputError(source, f"the normals point inwards at {inward:.0%} of the points; "
                                     "S needs outward normals (flip them)")
    return Cloud(points, normals, Path(source))


def load_cloud_array(array: np.ndarray, source: str | Path = "<array>") -> Cloud:
    """A validated :class:`Cloud` from ``array`` shaped 3xn, nx3, 6xn or nx6 (xyz, then
    normals); ``source`` names it in error messages."""
    array = np.asarray(array)
    if array.dtype.kind not in "iuf":
        raise InputError(source, f"expected a numeric array, got dtype {array.dtype}")
    array = _orient(array, source)
    return _validated(array[:, :3], array[:, 3:] if array.shape[1] == 6 else None, source)


#: Bytes of each PLY property type.
_PLY_TYPE_BYTES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2,
                   "int16": 2, "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4,
                   "float": 4, "float32": 4, "double": 8, "float64": 8}
#: The names a point's normal has in each format.
_NORMAL_FIELDS = {".ply": ("nx", "ny", "nz"), ".pcd": ("normal_x", "normal_y", "normal_z")}


def _ply_layout(head: str) -> tuple[int | None, list[str], int | None, bool]:
    """The number of vertices a PLY header announces (None where it does not), the vertex
    properties it names, the bytes of one vertex (None with a list property), and whether the
    data are ASCII."""
    count = None
    fields: list[str] = []
    size: int | None = 0
    element = None
    for words in map(str.split, head.splitlines()):
        if words[:1] == ["end_header"]:
            break
        if words[:1] == ["element"]:
            element = words[1] if len(words) > 1 else None
            if element == "vertex" and count is None and len(words) > 2 and words[2].isdecimal():
                count = int(words[2])
        elif words[:1] == ["property"] and element == "vertex" and len(words) >= 3:
            fields.append(words[-1])
            bytes_ = _PLY_TYPE_BYTES.get(words[1]) if words[1] != "list" else None
            size = None if size is None or bytes_ is None else size + bytes_
    return count, fields, size, re.search(r"^format\s+ascii\b", head, flags=re.M) is not None


def _pcd_layout(head: str) -> tuple[int | None, list[str], int | None, bool]:
    """The number of points a PCD header announces (None where it does not), the fields it
    names, the bytes of one point (None where the header does not say, or the data are
    compressed), and whether the data are ASCII."""
    lines = {words[0]: words[1:] for words in map(str.split, head.splitlines()) if words}
    points = (lines.get("POINTS") or [""])[0]
    count = int(points) if points.isdecimal() else None
    fields = lines.get("FIELDS", [])
    data = (lines.get("DATA") or [""])[0]
    try:
        sizes = [int(v) for v in lines["SIZE"]]
        counts = [int(v) for v in lines.get("COUNT", ["1"] * len(sizes))]
        size = sum(a * b for a, b in zip(sizes, counts)) if data == "binary" else None
    except (KeyError, ValueError):
        size = None
    return count, fields, size, data == "ascii"


def _header_count(path: Path, file_size: int) -> int:
    """The number of points the ``.ply``/``.pcd`` header announces. Checks the magic; that the
    points have x, y and z and all three normal fields or none (open3d fills a missing field with
    whatever its memory held); and that the file is long enough for that many points: in an ASCII
    file that many data lines, in a binary one that many points' bytes (a forged count would
    otherwise have open3d allocate for it)."""
    with open(path, "rb") as fh:
        head = fh.read(HEADER_BYTES).decode("latin-1")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        if not head.startswith("ply"):
            raise InputError(path, "not a PLY file (it does not start with 'ply')")
        count, fields, point_bytes, ascii = _ply_layout(head)
    else:
        lines = [ln for ln in head.splitlines() if ln.strip() and not ln.startswith("#")]
        if not lines or lines[0].split()[0] not in ("VERSION", "FIELDS"):
            raise InputError(path, "not a PCD file (no VERSION or FIELDS header line)")
        count, fields, point_bytes, ascii = _pcd_layout(head)
    if count is None:
        raise InputError(path, "the header does not say how many points the file holds")
    missing = [axis for axis in "xyz" if axis not in fields]
    if missing:
        raise InputError(path, f"the points have no {', '.join(missing)} field (fields: "
                               f"{' '.join(fields) or 'none'})")
    normals = [name for name in _NORMAL_FIELDS[suffix] if name in fields]
    if normals and len(normals) < 3:
        raise InputError(path, f"the points have the normal fields {' '.join(normals)} but not "
                               f"all of {' '.join(_NORMAL_FIELDS[suffix])}")
    end = re.search(r"^(?:end_header|DATA\s+\S+)[^\n]*\n", head, flags=re.M)
    if end is None:
        raise InputError(path, f"the header does not end within its first {HEADER_BYTES} bytes")
    data_start = len(head[:end.end()].encode("latin-1"))
    if ascii:
        body = path.read_bytes()[data_start:]
        rows = sum(1 for line in body.splitlines() if line.strip())
        if rows < count:
            raise InputError(path, f"truncated file: {rows} data lines for the {count} points "
                                   "its header announces")
    elif point_bytes is not None and data_start + count * point_bytes > file_size:
        raise InputError(path, f"truncated file: {file_size - data_start} bytes of data "
                               f"for the {count} points of {point_bytes} bytes its header announces")
    return count


@contextlib.contextmanager
def _captured_stderr() -> Iterator[list[str]]:
    """Collect what C code (open3d's PLY reader) writes to file descriptor 2 into a list of
    lines, filled when the block ends, instead of letting it reach the user's terminal."""
    lines: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines.extend(sink.read().decode("utf-8", "replace").splitlines())


def _read_open3d(path: Path, file_size: int) -> Cloud:
    import open3d as o3d

    expected = _header_count(path, file_size)
    with _captured_stderr() as messages, \
            o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.io.read_point_cloud(str(path), format=path.suffix.lower()[1:],
                                        remove_nan_points=False, remove_infinite_points=False)
    points = np.asarray(cloud.points)
    complaint = next((ln for ln in messages if "error" in ln.lower()), None)
    if complaint is not None:
        raise InputError(path, f"broken or truncated file ({complaint.strip()})")
    if len(points) == 0 or len(points) != expected:
        raise InputError(path, f"broken or truncated file: read {len(points)} of the {expected} "
                               "points its header announces")
    normals = np.asarray(cloud.normals) if cloud.has_normals() else None
    return _validated(points, normals, path)


def load_cloud(path: str | Path) -> Cloud:
    """Read and validate the cloud at ``path`` (``.npy``, ``.ply`` or ``.pcd``)."""
    path = Path(path)
    file_size = regular_file(path)
    if file_size == 0:
        raise InputError(path, "the file is empty")
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".ply", ".pcd"):
        raise InputError(path, f"unsupported file type {path.suffix or '(none)'!r}; expected "
                               ".npy, .ply or .pcd")
    return load_cloud_array(load_npy(path), path) if suffix == ".npy" else _read_open3d(path, file_size)
