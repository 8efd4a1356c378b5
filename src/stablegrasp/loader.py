"""Reading users' point clouds, validated once at this boundary.

A cloud is read from ``.npy`` (3 x n, n x 3, 6 x n or n x 6: rows or columns x, y, z and
optionally nx, ny, nz; never unpickled), ``.ply`` or ``.pcd`` (through open3d, with or without
normals), or taken from an array already in memory. Whatever its origin it must be finite, have
at least :data:`MIN_POINTS` distinct points, look like metres (an extent between
:data:`MIN_EXTENT_M` and :data:`MAX_EXTENT_M`), and carry unit normals where it has any (small
deviations are renormalised) that point outwards, away from the points' mean, at most points
(unless the caller reads only the points: ``keep_normals=False``). Every failure is an
:class:`~stablegrasp.errors.InputError`: one line naming the file and the problem. Points that
lie apart from the rest (:func:`stray_points`) are not refused: the commands say so.
"""

from __future__ import annotations

import contextlib
import itertools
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
#: Smallest extent (m) of a plausible object cloud: a quarter of the Panda's finger pad (about
#: 2 cm wide). Smaller means metres divided by 1000 once too often (a 20 cm box becomes 0.2 mm
#: across and would be labelled with a mass of 0.000 kg) or points that are all (nearly) one.
MIN_EXTENT_M = 5e-3
#: Normals whose length is within this of 1 are renormalised; others are rejected.
NORMAL_TOLERANCE = 0.05
#: How much of a ``.ply``/``.pcd`` file is read to find its header's end (and check it).
HEADER_BYTES = 65536
#: Magnitudes (m) outside which no coordinate of a binary file lies unless its bytes were read
#: in the wrong order: below float32's smallest normal number, or above 1e30.
PLAUSIBLE_M = (float(np.finfo(np.float32).tiny), 1e30)
#: The share of a binary file's non-zero coordinates outside ``PLAUSIBLE_M`` past which its
#: bytes are taken to have been read in the wrong order.
ODD_SHARE = 0.01
#: Points lie apart from the rest (:func:`stray_points`) where no chain of steps each shorter than
#: ``STRAY_FACTOR`` times the points' usual spacing joins them to the largest group of the cloud;
#: the spacing is the median distance of a point to its ``STRAY_NEIGHBOURS``-th nearest. Measured
#: (the factor each cloud needs to stay one group): at most 3.1 on the pipeline's 2 400 clouds and
#: keypoint sets, 8.5 on its 2 400 raw depth views (113 and 166 where table points pass the cut).
STRAY_NEIGHBOURS = 8
STRAY_FACTOR = 15.0
_WIDTHS = (3, 6)
#: A plane of the cloud is taken for a table or floor (:func:`table_plane`) where it holds at least
#: ``TABLE_SHARE`` of the points, reaches ``TABLE_REACH`` times as far, within it, as the points off
#: it (the ``TABLE_PERCENTILE``-th percentile of their distances from the latter's median), at
#: least ``TABLE_FEWEST_OFF`` points are off it, and the band between holds at most
#: ``TABLE_BETWEEN`` times the points on it or off it, whichever are fewer. Measured on the
#: pipeline's stitched clouds with their table kept (``dataset.restitch``), the reach is about the
#: crop's radius over the object's (12 scans of 300 to 2 000 points: all named at three and four
#: times the object's radius, 34 of 36 uncropped, none at twice); at most 1.12 on the pipeline's
#: 1 200 dense clouds, 1.04 on its keypoint sets.
TABLE_SHARE = 0.1
TABLE_REACH = 3.0
TABLE_PERCENTILE = 95.0
TABLE_FEWEST_OFF = 10
TABLE_BETWEEN = 0.25
#: Planes are tried through ``TABLE_CANDIDATES`` of ``TABLE_PROBES`` points spread over the cloud
#: (of at most ``TABLE_SAMPLE`` points), each fitted to its ``TABLE_NEIGHBOURS`` nearest, then up
#: to ``TABLE_REFITS`` times to the points within its tolerance: at least ``TABLE_SPACING`` of the
#: probes' median distance to their ``TABLE_NEIGHBOURS - 1``-th nearest, three times the scatter
#: about the plane, at most ``TABLE_WIDEST`` times the probes' own.
TABLE_CANDIDATES = 64
TABLE_PROBES = 2000
TABLE_SAMPLE = 100_000
TABLE_NEIGHBOURS = 10
TABLE_SPACING = 0.25
TABLE_REFITS = 10
TABLE_WIDEST = 2.0
#: A candidate on a plane fitted already, its patch within 30 degrees of the plane's, is skipped.
TABLE_SAME_PLANE = float(np.cos(np.radians(30.0)))
#: A crop at the plane (:func:`cropped_at_table`) takes the object's side to be the one that holds
#: most of the points off it, and refuses to guess where the other side holds more than
#: ``TABLE_FAR_SHARE`` of them (a pedestal or a table's leg seen below it, as many as the object).
TABLE_FAR_SHARE = 0.1
#: The crop's band (:meth:`TablePlane.kept`) is what the table's own points' scatter about the
#: plane reaches: ``TABLE_CROP_SIGMAS`` times their median absolute deviation from their median
#: height (as a Gaussian's standard deviation), or the ``TABLE_CROP_TAIL``-th percentile of the
#: depths of those on the side away from the object (a heavy tail's reach; the object's side
#: holds its foot), whichever is larger; at least ``TABLE_CROP_FLOOR`` of the points' spacing and
#: at most the plane's tolerance, which follows the spacing as well as the noise (5 mm at 2 000
#: points on a 30 cm table, 13 mm at 300) and as the band had taken 7 to 30 % of a low object.
TABLE_CROP_SIGMAS = 3.0
TABLE_CROP_TAIL = 99.0
TABLE_CROP_FLOOR = 0.02
#: The points a crop keeps, joined into groups where they lie within the points' spacing: those
#: in groups of ``TABLE_FEWEST_OFF`` points or more that stand, along the table, more than the
#: spacing from the largest group lie apart from it (:meth:`TablePlane.apart`): a mat or a
#: second object on the table, kept as the object's, or the object in pieces. They are named,
#: not cropped: a rule that cropped the lower groups took a stray point high above the object
#: for the object, and the head of a tool whose neck lies within the band for a mat.


@dataclass(frozen=True)
class Cloud:
    """A validated cloud: ``points`` ``(n, 3)`` float64 metres, ``normals`` ``(n, 3)`` float64
    unit vectors or ``None``, and where it came from."""

    points: np.ndarray
    normals: np.ndarray | None
    source: Path

    def __len__(self) -> int:
        return len(self.points)


def canonical_rows(points: np.ndarray) -> np.ndarray:
    """``(k,)`` int64: one row of each distinct point of ``points`` ``(n, 3)`` (its first), the
    points ordered by x, then y, then z.

    A cloud is a set: neither the order a file lists its points in nor a point listed twice
    means anything, yet a seeded sample's indices, the network's evenly strided subset, ties
    broken by the lower index and a neighbourhood's fit (which a repeated point fills with
    itself) all follow them. Taken as these rows, the same points in any order, any of them
    repeated, give the same answer.
    """
    points = np.asarray(points)
    order = np.lexsort(points[:, ::-1].T)  # stable: a repeated point's first row comes first
    ordered = points[order]
    new = np.ones(len(order), dtype=bool)
    new[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    return order[new].astype(np.int64)


@dataclass(frozen=True)
class Strays:
    """What :func:`stray_points` found: ``rows`` ``(k,)`` int64, a row (the first) of each point
    apart from the rest; ``distinct``, how many distinct points the cloud has; ``link`` (m): steps
    shorter than this join points into one group."""

    rows: np.ndarray
    distinct: int
    link: float


def stray_points(points: np.ndarray) -> Strays:
    """The points of ``points`` ``(n, 3)`` that lie apart from the rest, such as a sensor's
    stray returns or a second object: those outside the largest group of points that chains of
    steps shorter than ``link`` join (single linkage; ``link`` is ``STRAY_FACTOR`` times the
    median distance of a point to its ``STRAY_NEIGHBOURS``-th nearest distinct one). So a face a
    depth camera saw edge on, a few points far apart in a row, stays joined, and a cluster of
    any size out of reach is apart. The object's hull takes such points in, and with it the
    mass and the grasps. A tie between largest groups goes to the one with the first grid cell
    (:func:`_single_linkage`)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    rows = canonical_rows(points)
    distinct = points[rows]
    k = min(STRAY_NEIGHBOURS, len(distinct) - 1)
    if k < 1:
        return Strays(np.zeros(0, dtype=np.int64), len(distinct), 0.0)
    link = STRAY_FACTOR * float(np.median(cKDTree(distinct).query(distinct, k=k + 1)[0][:, -1]))
    groups = _single_linkage(distinct, link)
    return Strays(rows[groups != np.argmax(np.bincount(groups))], len(distinct), link)


#: Single linkage looks for neighbours this many grid cells away (cells of half a link).
_REACH = 2
#: Grid cells are at least this share of the cloud's extent (their indices fit int64).
_FINEST_CELL = 2.0 ** -20


def _single_linkage(points: np.ndarray, link: float) -> np.ndarray:
    """``(n,)`` int64: the group of each point of ``points`` ``(n, 3)``: points that a chain of
    steps shorter than ``link`` joins share one. The groups are numbered in the order of their
    first cell of a grid of side ``link / 2`` (by x, then y, then z), on which it is exact:
    the points of one cell are closer than ``link`` to each other, and two points closer than
    ``link`` lie at most ``_REACH`` cells apart. Two such cells are joined outright where their
    boxes' furthest corners are closer than ``link``, after a look at their points where only
    the boxes' nearest sides are, and not at all otherwise. (The side is at least
    ``_FINEST_CELL`` of the extent: below that, the points of one cell count as joined.)"""
    from scipy.spatial import cKDTree

    origin = points.min(axis=0)
    side = max(link / 2.0, _FINEST_CELL * float(np.max(np.ptp(points, axis=0))))
    cells, cell_of = np.unique(np.floor((points - origin) / side).astype(np.int64) + _REACH,
                               axis=0, return_inverse=True)
    cell_of = cell_of.ravel()
    order = np.argsort(cell_of, kind="stable")
    counts = np.bincount(cell_of, minlength=len(cells))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    members = points[order]
    low = np.minimum.reduceat(members, starts, axis=0)
    high = np.maximum.reduceat(members, starts, axis=0)
    dims = cells.max(axis=0) + _REACH + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]  # sorted, as cells are
    near, far = [], []
    for offset in itertools.product(range(-_REACH, _REACH + 1), repeat=3):
        if offset <= (0, 0, 0):  # each pair once
            continue
        wanted = keys + (offset[0] * dims[1] + offset[1]) * dims[2] + offset[2]
        at = np.minimum(np.searchsorted(keys, wanted), len(keys) - 1)
        a = np.flatnonzero(keys[at] == wanted)
        b = at[a]
        gap = np.linalg.norm(np.maximum(0.0, np.maximum(low[a] - high[b], low[b] - high[a])),
                             axis=1)
        span = np.linalg.norm(np.maximum(high[a] - low[b], high[b] - low[a]), axis=1)
        close = gap < link
        near.append(np.stack([a, b])[:, close & (span < link)])
        far.append(np.stack([a, b])[:, close & (span >= link)])
    near, far = np.hstack(near), np.hstack(far)
    root = _components(near, len(cells))
    parent = np.arange(root.max() + 1)

    def find(node: int) -> int:
        while parent[node] != node:
            parent[node] = parent[parent[node]]
            node = parent[node]
        return node

    for a, b in far.T:
        top_a, top_b = find(root[a]), find(root[b])
        if top_a == top_b:
            continue
        ours = members[starts[a]:starts[a] + counts[a]]
        theirs = members[starts[b]:starts[b] + counts[b]]
        if np.isfinite(cKDTree(theirs).query(ours, distance_upper_bound=link)[0]).any():
            parent[max(top_a, top_b)] = min(top_a, top_b)
    group = np.array([find(node) for node in range(len(parent))])[root][cell_of]
    return np.unique(group, return_inverse=True)[1].ravel()


@dataclass(frozen=True)
class TablePlane:
    """What :func:`table_plane` found: ``rows`` ``(k,)`` int64, a row (the first) of each distinct
    point in the plane (none where no plane is a table's); ``distinct``, how many distinct points
    the cloud has; ``reach``, how many times as far the plane's points reach as the rest; the
    plane's unit ``normal`` ``(3,)``, towards the side that holds most of the points off it
    (more than twice ``tolerance`` from it: the object's side), ``offset`` (m: normal . p on the
    plane) and ``tolerance`` (m: its points lie within this of it); ``off`` and ``far``, how many
    distinct points lie off it, and of those on its other side; ``spacing`` (m), the points'
    usual distance to their ``TABLE_NEIGHBOURS - 1``-th nearest (of a sample of
    ``TABLE_SAMPLE`` points, where the cloud has more: then a little longer); ``band`` (m), how
    far the table's own points scatter about the plane, the crop's (``TABLE_CROP_*``)."""

    rows: np.ndarray
    distinct: int
    reach: float
    normal: np.ndarray
    offset: float
    tolerance: float
    off: int
    far: int
    spacing: float
    band: float

    def kept(self, points: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: the points of ``points`` ``(n, 3)`` that a crop at the plane keeps
        (all, where there is no plane): on the object's side, those off it (more than twice
        ``band`` from it) most of whose ``TABLE_NEIGHBOURS - 1`` nearest points lie beyond
        the band too, and of the other points beyond the band, the ones within ``spacing`` of
        such a point (the object's foot). Not the table's noise, whose tail passes the band (at
        20 000 points with 1 mm of Gaussian noise, 0.3 % of a table's points lie beyond three
        standard deviations, out to its edge) and, where the noise's tail is heavy, twice the
        band too, a speck at a time among the table's own points. The table goes, and with it
        any of the object that lies within the band of the table, or beyond it but apart from
        the rest of it."""
        from scipy.spatial import cKDTree

        points = np.asarray(points, dtype=np.float64)
        if not len(self.rows):
            return np.ones(len(points), dtype=bool)
        height = points @ self.normal - self.offset
        off = np.flatnonzero(height > 2.0 * self.band)
        keep = np.zeros(len(points), dtype=bool)
        if not len(off):
            return keep
        near = cKDTree(points).query(points[off], k=min(TABLE_NEIGHBOURS, len(points)))[1]
        near = near.reshape(len(off), -1)[:, 1:]  # (a query of one neighbour answers 1-D)
        keep[off] = 2 * np.count_nonzero(height[near] > self.band, axis=1) > near.shape[1]
        foot = np.flatnonzero((height > self.band) & ~keep)
        if len(foot) and keep.any():
            reach = cKDTree(points[keep]).query(points[foot], distance_upper_bound=self.spacing)[0]
            keep[foot[reach <= self.spacing]] = True
        return keep

    def apart(self, points: np.ndarray, keep: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: of the points of ``points`` ``(n, 3)`` that ``keep`` ``(n,)`` keeps
        (:meth:`kept`), joined into groups where they lie within ``spacing`` of each other,
        those in groups of at least ``TABLE_FEWEST_OFF`` points that stand, along the plane,
        more than ``spacing`` from the largest group."""
        from scipy.spatial import cKDTree

        points = np.asarray(points, dtype=np.float64)
        apart = np.zeros(len(points), dtype=bool)
        rows = np.flatnonzero(keep)
        if not len(self.rows) or not len(rows):
            return apart
        pairs = cKDTree(points[rows]).query_pairs(self.spacing, output_type="ndarray")
        group = _components(pairs.T, len(rows))
        sizes = np.bincount(group)
        main = group == np.argmax(sizes)
        flat = _along(points[rows], self.normal)
        gap = cKDTree(flat[main]).query(flat[~main], distance_upper_bound=self.spacing)[0]
        nearest = np.full(len(sizes), np.inf)
        np.minimum.at(nearest, group[~main], gap)
        far = (sizes >= TABLE_FEWEST_OFF) & (nearest > self.spacing)
        apart[rows[~main & far[group]]] = True
        return apart


def _components(pairs: np.ndarray, count: int) -> np.ndarray:
    """``(count,)`` int: the connected group of each of ``count`` nodes that ``pairs``
    ``(2, k)`` (node indices) join."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    return connected_components(coo_matrix((np.ones(pairs.shape[1]), (pairs[0], pairs[1])),
                                           shape=(count, count)), directed=False)[1]


def _along(points: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """``(n, 3)``: ``points`` ``(n, 3)`` moved along the unit ``normal`` ``(3,)`` onto the plane
    through the origin: where each stands along a plane of that normal."""
    return points - np.outer(points @ normal, normal)


def _plane_reach(points: np.ndarray, normal: np.ndarray, on: np.ndarray, off: np.ndarray,
                 floor: float) -> float:
    """How many times as far the points ``on`` a plane of ``normal`` reach as those ``off`` it
    (boolean masks of ``points`` ``(n, 3)``): the ``TABLE_PERCENTILE``-th percentile of their
    distances, within the plane, from the median of those off it, which no turn of the frame
    changes; the latter at least ``floor`` (m), so that points off it in one spot reach that
    far."""
    flat = _along(points, normal)
    centre = np.median(flat[off], axis=0)
    reach = [float(np.percentile(np.linalg.norm(flat[mask] - centre, axis=1), TABLE_PERCENTILE))
             for mask in (on, off)]
    return reach[0] / max(reach[1], floor)


def spread_indices(count: int, size: int) -> np.ndarray:
    """``(min(count, size),)`` int64: indices evenly spread over ``range(size)``, the first and
    (for two or more) the last included."""
    return np.unique(np.linspace(0, size - 1, min(count, size)).round().astype(np.int64))


def _fitted_plane(points: np.ndarray, normal: np.ndarray, origin: np.ndarray, tolerance: float
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """The plane through ``origin`` ``(3,)`` of ``normal`` ``(3,)`` refitted (least squares) to
    the points ``(n, 3)`` it holds until they are the same points (at most ``TABLE_REFITS``
    times): its unit normal, a point on it, and the distance within which it holds them:
    ``tolerance``, or three times the scatter of the points it holds about it where that is
    larger (noisier than the neighbourhoods showed), up to ``TABLE_WIDEST`` times
    ``tolerance``."""
    held, within = None, tolerance
    for _ in range(TABLE_REFITS):
        on = np.abs((points - origin) @ normal) < within
        if np.count_nonzero(on) < 3 or (held is not None and np.array_equal(on, held)):
            break
        held, origin = on, points[on].mean(axis=0)
        normal = np.linalg.eigh(np.cov((points[on] - origin).T))[1][:, 0]
        scatter = float(np.std((points[on] - origin) @ normal))
        within = min(TABLE_WIDEST * tolerance, max(tolerance, 3.0 * scatter))
    return normal, origin, within


def table_plane(points: np.ndarray) -> TablePlane:
    """The points of ``points`` ``(n, 3)`` in one plane that holds a good share of them and
    reaches several times as far as the points off it, with few between (the ``TABLE_*``
    constants): what a table or floor that a scan took in beside the object looks like. A closed
    object's face does not, as its other faces reach as far, nor does a plate, whose other face
    lies on it or off it, or a low pyramid, whose slopes fill the band between; an object that
    is a wide plate with something standing on it (an L-bracket, a T-section) may, at a few
    thousand points or fewer.

    Planes are tried through points evenly spread over the canonical order (of an evenly
    strided sample of a large cloud), each fitted to the point's neighbours, then to the points
    it holds (:func:`_fitted_plane`) within a tolerance: three times the points' scatter about
    their neighbours' planes (noise), at least a share of their spacing. The plane that reaches
    furthest is kept. The points' order does not change the answer; a turn of the frame changes
    only which points the planes are tried through (the reach is measured the same in any)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    rows = canonical_rows(points)
    distinct = points[rows]
    sample = distinct[spread_indices(TABLE_SAMPLE, len(distinct))]
    found = None
    if len(sample) > TABLE_NEIGHBOURS:
        probes = sample[spread_indices(TABLE_PROBES, len(sample))]
        distance, near = cKDTree(sample).query(probes, k=TABLE_NEIGHBOURS)
        patches = sample[near]
        patches -= patches.mean(axis=1, keepdims=True)
        spread, frames = np.linalg.eigh(np.einsum("pki,pkj->pij", patches, patches))
        scatter = float(np.median(np.sqrt(np.maximum(spread[:, 0], 0.0) / TABLE_NEIGHBOURS)))
        spacing = float(np.median(distance[:, -1]))
        tolerance = max(3.0 * scatter, TABLE_SPACING * spacing)
        best, fitted = TABLE_REACH, []
        for probe in spread_indices(TABLE_CANDIDATES, len(probes)):
            if any(abs((probes[probe] - on_it) @ facing) < width
                   and abs(frames[probe, :, 0] @ facing) > TABLE_SAME_PLANE
                   for facing, on_it, width in fitted):
                continue  # on a plane fitted already, and facing its way: the same plane
            normal, origin, within = _fitted_plane(sample, frames[probe, :, 0], probes[probe],
                                                   tolerance)
            fitted.append((normal, origin, within))
            height = np.abs((sample - origin) @ normal)
            on, off = height < within, height > 2.0 * within
            held, beyond = np.count_nonzero(on), np.count_nonzero(off)
            if (held < TABLE_SHARE * len(sample) or beyond < TABLE_FEWEST_OFF
                    or len(sample) - held - beyond > TABLE_BETWEEN * min(held, beyond)):
                continue
            reach = _plane_reach(sample, normal, on, off, within)
            if reach >= best:
                best, found = reach, (normal, float(origin @ normal), within)
    if found is None:
        return TablePlane(np.zeros(0, dtype=np.int64), len(distinct), 0.0, np.zeros(3), 0.0, 0.0,
                          0, 0, 0.0, 0.0)
    normal, offset, tolerance = found
    height = distinct @ normal - offset
    above, below = (np.count_nonzero(side * height > 2.0 * tolerance) for side in (1.0, -1.0))
    if below > above:  # the normal towards the object's side
        normal, offset, height = -normal, -offset, -height
    held = np.abs(height) < tolerance
    return TablePlane(rows[held], len(distinct), best, normal + 0.0, offset + 0.0, tolerance,
                      above + below, min(above, below), spacing,
                      _crop_band(height[held], tolerance, spacing))


def _crop_band(height: np.ndarray, tolerance: float, spacing: float) -> float:
    """How far (m) a table's points scatter about their plane, from their heights ``(k,)`` above
    it (the object's side positive): the larger of ``TABLE_CROP_SIGMAS`` robust standard
    deviations and the ``TABLE_CROP_TAIL``-th percentile of the depths below it, within
    ``TABLE_CROP_FLOOR`` times ``spacing`` and ``tolerance`` (m)."""
    sigma = 1.4826 * float(np.median(np.abs(height - np.median(height))))
    below = -height[height < 0.0]
    tail = float(np.percentile(below, TABLE_CROP_TAIL)) if len(below) else 0.0
    return min(tolerance, max(TABLE_CROP_SIGMAS * sigma, tail, TABLE_CROP_FLOOR * spacing))


def cropped_at_table(cloud: Cloud) -> tuple[Cloud, TablePlane, int]:
    """``cloud`` without the table or floor that :func:`table_plane` finds in it and without
    what lies beyond it (:meth:`TablePlane.kept`), its normals to match, checked again as a
    cloud; the plane (no rows and the cloud as it was, where none is found); and how many of
    the points kept lie apart from the largest group of them along the table
    (:meth:`TablePlane.apart`). An InputError naming the cloud's file where too little is left,
    or where the plane's other side holds more than ``TABLE_FAR_SHARE`` of the points off it
    (which side is the object's is then a guess)."""
    table = table_plane(cloud.points)
    if not len(table.rows):
        return cloud, table, 0
    if table.far > TABLE_FAR_SHARE * table.off:
        raise InputError(cloud.source, f"cannot crop at its table or floor: {table.far} of the "
                                       f"{table.off} points off the plane lie on its other side, "
                                       "so which side is the object's is not clear; crop it "
                                       f"yourself at {plane_words(table)} (n points to the side "
                                       "with more of them), keeping the object's side")
    keep = table.kept(cloud.points)
    normals = None if cloud.normals is None else cloud.normals[keep]
    try:
        cropped = _validated(cloud.points[keep], normals, cloud.source, units=False)
    except InputError as err:
        raise InputError(err.source, f"cropped at its table or floor "
                                     f"({len(cloud) - np.count_nonzero(keep)} points gone): "
                                     f"{err.problem}") from None
    return cropped, table, int(np.count_nonzero(table.apart(cloud.points, keep)))


def plane_words(table: TablePlane) -> str:
    """The plane of ``table`` in words, e.g. "the plane n . p = +0.0000 m, n = (+0.000, +0.000,
    +1.000)" (rounded first, so that no "-0.000" is printed)."""
    def signed(value: float, digits: int) -> str:
        return f"{round(float(value), digits) + 0.0:+.{digits}f}"

    return (f"the plane n . p = {signed(table.offset, 4)} m, n = "
            f"({', '.join(signed(v, 3) for v in table.normal)})")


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


def _validated(points: np.ndarray, normals: np.ndarray | None, source: str | Path,
               units: bool = True) -> Cloud:
    """The :class:`Cloud` of ``points`` ``(n, 3)`` and ``normals`` ``(n, 3)`` or None, checked
    (the module's rules; an InputError naming ``source``). ``units``: whether a cloud too small
    may be metres divided once too often, and the message says so (not for a cloud cropped
    here, which was checked whole)."""
    points = np.array(points, dtype=np.float64)
    if not np.all(np.isfinite(points)):
        raise InputError(source, f"{np.count_nonzero(~np.isfinite(points).all(axis=1))} points "
                                 "have non-finite coordinates (NaN or inf)")
    # A repeated point counts once (canonical_rows); enough distinct points among the first
    # rows settle it without sorting them all.
    if len(canonical_rows(points[:4 * MIN_POINTS])) < MIN_POINTS:
        distinct = len(canonical_rows(points))
        if distinct < MIN_POINTS:
            counted = (f"{distinct} point{'s' * (distinct != 1)}" if distinct == len(points) else
                       f"{distinct} distinct point{'s' * (distinct != 1)} ({len(points)} in all)")
            raise InputError(source, f"only {counted}; at least {MIN_POINTS} are needed")
    with np.errstate(over="ignore"):  # 1e308 and -1e308 are inf apart: refused as too large
        extent = float(np.max(np.ptp(points, axis=0)))
    if extent > MAX_EXTENT_M:
        raise InputError(source, f"extent {extent:.3g} exceeds {MAX_EXTENT_M} m; coordinates "
                                 "must be metres (millimetres? divide by 1000)")
    if extent < MIN_EXTENT_M:
        raise InputError(source, f"extent {extent:.3g} m is under {MIN_EXTENT_M * 1000:g} mm, "
                                 "too small an object for two fingers" + (
                                     "; coordinates must be metres (divided by 1000 once too "
                                     "often?)" if units else ""))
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
                                     "S needs outward normals (flip them, or orient them if "
                                     "their sides vary)")
    return Cloud(points, normals, Path(source))


def load_cloud_array(array: np.ndarray, source: str | Path = "<array>",
                     keep_normals: bool = True) -> Cloud:
    """A validated :class:`Cloud` from ``array`` shaped 3xn, nx3, 6xn or nx6 (xyz, then
    normals); ``source`` names it in error messages. With ``keep_normals`` false the normals
    are neither checked nor kept (for a caller that reads only the points)."""
    array = np.asarray(array)
    if array.dtype.kind not in "iuf":
        raise InputError(source, f"expected a numeric array, got dtype {array.dtype}")
    array = _orient(array, source)
    normals = array[:, 3:] if keep_normals and array.shape[1] == 6 else None
    return _validated(array[:, :3], normals, source)


#: Bytes of each PLY property type.
_PLY_TYPE_BYTES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2,
                   "int16": 2, "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4,
                   "float": 4, "float32": 4, "double": 8, "float64": 8}
#: The PLY elements that make a file a mesh (its triangles, listed or in strips), and what one of
#: each is called.
_PLY_MESH_ELEMENTS = {"face": "face", "tristrips": "triangle strip"}
#: The names a point's normal has in each format.
_NORMAL_FIELDS = {".ply": ("nx", "ny", "nz"), ".pcd": ("normal_x", "normal_y", "normal_z")}
#: The (TYPE, SIZE) of the binary PCD fields open3d reads (TYPE in any case); any other, as 0.
_PCD_BINARY_FIELDS = {("F", 4), ("I", 1), ("I", 2), ("I", 4), ("U", 1), ("U", 2), ("U", 4)}
#: What a message calls the values of each PCD TYPE.
_PCD_TYPE_NAMES = {"F": "floats", "I": "integers", "U": "unsigned integers"}


@dataclass(frozen=True)
class _Layout:
    """What a ``.ply``/``.pcd`` header says of its points: how many (None where it does not
    say), their fields in file order, the fewest bytes one takes in a binary file (None where
    the header does not say), whether that is exact (no list property), the numbers on a
    point's line in an ASCII file (None where a list property makes it vary or the header does
    not say), and the data's encoding, ``"ascii"``, ``"binary"`` or ``"compressed"``; of an
    ASCII PLY also the data lines before the points (other elements first) and the lines of all
    its elements; and what in the header open3d would misread, if anything."""

    count: int | None
    fields: list[str]
    point_bytes: int | None
    exact: bool
    width: int | None
    data: str
    lines_before: int = 0
    lines: int | None = None
    problem: str | None = None


def _ply_layout(head: str) -> _Layout:
    """The layout of a PLY header (``head``: up to ``end_header``)."""
    count = None
    fields: list[str] = []
    size: int | None = 0
    exact = True
    counts: list[tuple[str, int | None]] = []
    for words in map(str.split, head.splitlines()):
        if words[:1] == ["element"]:
            number = int(words[2]) if len(words) > 2 and words[2].isdecimal() else None
            counts.append((words[1] if len(words) > 1 else "", number))
            if counts[-1][0] == "vertex" and count is None:
                count = number
        elif words[:1] == ["property"] and counts and counts[-1][0] == "vertex" and len(words) >= 3:
            fields.append(words[-1])
            # A list property takes at least its length field (and no items).
            bytes_ = _PLY_TYPE_BYTES.get(words[2] if words[1] == "list" else words[1])
            exact = exact and words[1] != "list"
            size = None if size is None or bytes_ is None else size + bytes_
    vertex = next((k for k, (name, _) in enumerate(counts) if name == "vertex"), 0)
    numbers = [number for _, number in counts]
    before = sum(n for n in numbers[:vertex] if n is not None)
    lines = sum(numbers) if None not in numbers else None
    data = "ascii" if re.search(r"^format\s+ascii\b", head, flags=re.M) else "binary"
    meshed = [f"{number} {_PLY_MESH_ELEMENTS[name]}{'s' * (number != 1)}"
              for name, number in counts if name in _PLY_MESH_ELEMENTS and number]
    # open3d's reader moves to the next point at z (and normal at nz): "z y x" shifts each one.
    late = next((t for t in (("x", "y", "z"), _NORMAL_FIELDS[".ply"]) if set(t) <= set(fields)
                 and fields.index(t[2]) < max(fields.index(t[0]), fields.index(t[1]))), None)
    problem = None
    if meshed:  # open3d would take its vertices for a cloud, and estimate meaningless normals
        problem = (f"holds a mesh ({' and '.join(meshed)}), not a point cloud: sample points "
                   "from its surface (the mesh itself is critical-mass's input)")
    elif late is not None:
        problem = (f"the properties come in the order {' '.join(f for f in fields if f in late)}; "
                   f"open3d reads them right only with {late[2]} after {late[0]} and {late[1]}")
    return _Layout(count, fields, size, exact, len(fields) if exact else None, data, before,
                   lines, problem)


def _pcd_layout(head: str) -> _Layout:
    """The layout of a PCD header (``head``: up to its ``DATA`` line)."""
    lines = {words[0]: words[1:] for words in map(str.split, head.splitlines()) if words}
    fields = lines.get("FIELDS", [])
    points = (lines.get("POINTS") or [""])[0]
    count = int(points) if points.isdecimal() else None
    data = (lines.get("DATA") or [""])[0]
    try:
        sizes = [int(v) for v in lines["SIZE"]]
        counts = [int(v) for v in lines.get("COUNT", ["1"] * len(sizes))]
    except (KeyError, ValueError):
        sizes = counts = None
    size = None if sizes is None else sum(a * b for a, b in zip(sizes, counts))
    # open3d reads the data as binary only where DATA spells it so; anything else, as ASCII.
    kind = {"binary": "binary", "binary_compressed": "compressed"}.get(data, "ascii")
    used = ("x", "y", "z", *_NORMAL_FIELDS[".pcd"])
    zeroed = next(((name, type_.upper(), bytes_) for name, type_, bytes_
                   in zip(fields, lines.get("TYPE", []), sizes or [])
                   if name in used and (type_.upper(), bytes_) not in _PCD_BINARY_FIELDS), None)
    problem = None
    if kind == "ascii" and data.lower() in ("binary", "binary_compressed"):
        problem = (f"DATA {data}: open3d reads binary data only where DATA says {data.lower()} "
                   "(lower case)")
    elif kind != "ascii" and zeroed is not None:
        name, type_, bytes_ = zeroed
        problem = (f"field {name} holds {bytes_}-byte "
                   f"{_PCD_TYPE_NAMES.get(type_, f'values of TYPE {type_}')} in binary data, "
                   "which open3d reads as 0; save it as 4-byte floats (SIZE 4)")
    return _Layout(count, fields, size, True, None if counts is None else sum(counts), kind,
                   problem=problem)


def _header_layout(path: Path, file_size: int) -> _Layout:
    """The layout the ``.ply``/``.pcd`` header announces, checked: the magic; that it announces
    points; that they have x, y and z and all three normal fields or none (open3d fills a missing
    field with whatever its memory held, or crashes); nothing open3d would misread
    (``_Layout.problem``); and that the file holds that many points: in an ASCII file that many data
    lines, each with ``_Layout.width`` numbers (open3d reads a PLY's numbers in a row, whatever the
    lines, and skips a PCD's short line), in a binary one that many points' bytes, in a compressed
    PCD that many points' bytes once uncompressed (a forged count would otherwise have open3d
    allocate for it, or read past its buffer)."""
    with open(path, "rb") as fh:
        head = fh.read(HEADER_BYTES).decode("latin-1")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        if not head.startswith("ply"):
            raise InputError(path, "not a PLY file (it does not start with 'ply')")
        end = re.search(r"^end_header[^\n]*\n", head, flags=re.M)
    else:
        lines = [ln for ln in head.splitlines() if ln.strip() and not ln.startswith("#")]
        if not lines or lines[0].split()[0] not in ("VERSION", "FIELDS"):
            raise InputError(path, "not a PCD file (no VERSION or FIELDS header line)")
        end = re.search(r"^DATA\s+\S+[^\n]*\n", head, flags=re.M | re.I)
    if end is None:
        raise InputError(path, f"the header does not end within its first {HEADER_BYTES} bytes")
    layout = (_ply_layout if suffix == ".ply" else _pcd_layout)(head[:end.end()])
    count, fields = layout.count, layout.fields
    if count is None:
        raise InputError(path, "the header does not say how many points the file holds")
    if count == 0:
        raise InputError(path, "the header announces no points")
    missing = [axis for axis in "xyz" if axis not in fields]
    if missing:
        raise InputError(path, f"the points have no {', '.join(missing)} field (fields: "
                               f"{' '.join(fields) or 'none'})")
    normals = [name for name in _NORMAL_FIELDS[suffix] if name in fields]
    if normals and len(normals) < 3:
        raise InputError(path, f"the points have the normal fields {' '.join(normals)} but not "
                               f"all of {' '.join(_NORMAL_FIELDS[suffix])}")
    if layout.problem is not None:
        raise InputError(path, layout.problem)
    data_start = len(head[:end.end()].encode("latin-1"))
    if layout.data == "ascii":
        _check_ascii_rows(path, data_start, layout, suffix == ".ply")
    elif layout.data == "compressed":
        _check_compressed(path, data_start, file_size, layout)
    elif layout.point_bytes is not None and data_start + count * layout.point_bytes > file_size:
        each = f"{layout.point_bytes} bytes" if layout.exact else f"at least {layout.point_bytes} bytes"
        raise InputError(path, f"truncated file: {file_size - data_start} bytes of data "
                               f"for the {count} points of {each} its header announces")
    return layout


def _check_ascii_rows(path: Path, data_start: int, layout: _Layout, ply: bool) -> None:
    """An ASCII file holds a data line for each point its header announces, each of
    ``layout.width`` numbers where that is known (one per PLY property, the sum of a PCD's
    COUNT), and a PLY no more lines than its elements announce."""
    rows = [line for line in path.read_bytes()[data_start:].splitlines() if line.strip()]
    points = rows[layout.lines_before:layout.lines_before + layout.count]
    if len(points) < layout.count:
        raise InputError(path, f"truncated file: {len(points)} data lines for the {layout.count} "
                               "points its header announces")
    width = layout.width
    wrong = None if width is None else next(
        (k for k, row in enumerate(points) if len(row.split()) != width), None)
    if wrong is not None:
        raise InputError(path, f"data line {layout.lines_before + wrong + 1} holds "
                               f"{len(points[wrong].split())} numbers for the {width} "
                               f"{'properties' if ply else 'values'} of a point")
    if layout.lines is not None and len(rows) > layout.lines:
        raise InputError(path, f"{len(rows)} data lines for the {layout.lines} rows its header's "
                               "elements announce")


def _check_compressed(path: Path, data_start: int, file_size: int, layout: _Layout) -> None:
    """A ``binary_compressed`` PCD: its data start with the compressed and the uncompressed
    size (two little-endian uint32); the latter must be the announced points' bytes, and the
    file must hold the former."""
    with open(path, "rb") as fh:
        fh.seek(data_start)
        sizes = fh.read(8)
    if len(sizes) < 8:
        raise InputError(path, "truncated file: the compressed data have no size record")
    packed, unpacked = (int(v) for v in np.frombuffer(sizes, dtype="<u4"))
    if layout.point_bytes is not None and unpacked != layout.count * layout.point_bytes:
        raise InputError(path, f"the compressed data hold {unpacked} bytes, not the "
                               f"{layout.count} points of {layout.point_bytes} bytes its header "
                               "announces")
    if data_start + 8 + packed > file_size:
        raise InputError(path, f"truncated file: {file_size - data_start - 8} bytes of "
                               f"compressed data where the file says {packed}")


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


def _read_open3d(path: Path, file_size: int, keep_normals: bool) -> Cloud:
    import open3d as o3d

    layout = _header_layout(path, file_size)
    with _captured_stderr() as messages, \
            o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.io.read_point_cloud(str(path), format=path.suffix.lower()[1:],
                                        remove_nan_points=False, remove_infinite_points=False)
    points = np.asarray(cloud.points)
    complaint = next((ln for ln in messages if "error" in ln.lower()), None)
    if complaint is not None:
        raise InputError(path, f"broken or truncated file ({complaint.strip()})")
    if len(points) != layout.count:
        raise InputError(path, f"broken or truncated file: read {len(points)} of the "
                               f"{layout.count} points its header announces")
    if layout.data != "ascii":
        _check_byte_order(path, points)
    normals = np.asarray(cloud.normals) if keep_normals and cloud.has_normals() else None
    return _validated(points, normals, path)


def _check_byte_order(path: Path, points: np.ndarray) -> None:
    """Binary coordinates read in the wrong byte order (a PLY whose format line names the other
    one) take magnitudes of every order, or are all subnormal: refused naming that cause, which
    the finiteness and extent checks would misname, where more than ``ODD_SHARE`` of the
    non-zero ones are implausible (one odd value alone is the extent check's to judge)."""
    magnitude = np.abs(points[np.isfinite(points) & (points != 0.0)])
    odd = magnitude[(magnitude < PLAUSIBLE_M[0]) | (magnitude > PLAUSIBLE_M[1])]
    if len(odd) > ODD_SHARE * len(magnitude):
        raise InputError(path, f"the values are not plausible coordinates (such as {odd[0]:.3g}): "
                               "check the file's byte order")


def load_cloud(path: str | Path, keep_normals: bool = True) -> Cloud:
    """Read and validate the cloud at ``path`` (``.npy``, ``.ply`` or ``.pcd``); with
    ``keep_normals`` false the normals' values are neither checked nor kept (for a caller that
    reads only the points), though a ``.ply``/``.pcd`` header must still name all three normal
    fields or none, in a type open3d reads, for open3d to read the points safely."""
    path = Path(path)
    file_size = regular_file(path)
    if file_size == 0:
        raise InputError(path, "the file is empty")
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".ply", ".pcd"):
        raise InputError(path, f"unsupported file type {path.suffix or '(none)'!r}; expected "
                               ".npy, .ply or .pcd")
    if suffix == ".npy":
        return load_cloud_array(load_npy(path), path, keep_normals)
    return _read_open3d(path, file_size, keep_normals)
