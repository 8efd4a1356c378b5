"""Two finger contacts on a mesh: where they touch it and the contact normal a flat pad meets there.

A predicted or labelled contact is snapped to the mesh's closest surface point. On the inside of
a face the contact normal is that face's outward normal. On an edge or a vertex a flat finger
pad touches a point whose normal is not unique: the surface's normal cone there is spanned by
the outward normals of every face that meets the point (across edges sharper than
:data:`CREASE_DEG`: a tessellated smooth surface has no edges), and the pad, pressing along the grasp
axis, presses on the direction of that cone closest to its own axis. So the contact normal of
contact i is the direction in the cone of the faces within ``tolerance`` of the snapped point
(the pad's reach: a contact this close to an edge is on it) closest to the outward grasp
direction ``(c_i - c_j) / |c_i - c_j|``: that direction itself when it lies inside the cone (a
face-to-edge grasp of a triangular prism is then antipodal, as it is physically), else the
nearest direction on the cone's boundary. With ``tolerance = 0`` (or on a face's interior) it is
the face normal. The cone's closest direction to d is the projection of d onto the cone, a
non-negative least-squares problem (``scipy.optimize.nnls``).

:func:`contact_normal` is the rule itself, for any surface whose normals near the contact are
known: the mesh's faces here, a cloud's fitted normals in :mod:`stablegrasp.refinement`.

The rule is for convex edges and vertices, where a pad can touch an edge; at a concave crease (the
join of the two-hemisphere object) a pad meets the two faces apart, so the faces across a concave
crease do not widen the cone (:func:`edge_normals`).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.optimize import nnls

#: Faces whose normals are within this angle of the contact face's belong to the same smooth
#: surface (a tessellated sphere's or cylinder's facets differ by 6 degrees or less here), not to
#: an edge: only sharper edges (a prism's 45 to 120 degrees, a rim's 90) widen the cone.
CREASE_DEG = 20.0
#: Below this norm the projection onto the cone is zero: the grasp direction points away from the
#: whole cone, and the face normal closest to it is taken.
ZERO_PROJECTION = 1e-12


def cone_direction(normals: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """The unit vector of the cone spanned by ``normals`` ``(m, 3)`` closest to ``direction`` (3,)."""
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(direction, dtype=np.float64)
    if len(normals) == 1:
        return normals[0]
    weights, _ = nnls(normals.T, d)
    x = normals.T @ weights
    norm = np.linalg.norm(x)
    if norm < ZERO_PROJECTION:
        return normals[int(np.argmax(normals @ d))]
    return x / norm


def edge_normals(own: np.ndarray, nearby: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The rows of ``nearby`` ``(k, 3)`` (surface normals within a pad's reach, at ``offsets``
    ``(k, 3)`` from the contact) that meet ``own`` (3,) at a convex edge sharper than
    :data:`CREASE_DEG`: ``(e, 3)``, empty inside a smooth surface or at a concave crease.

    Convex: the other side falls away below the contact's tangent plane (offset . own <= 0).
    """
    own = np.asarray(own, dtype=np.float64)
    nearby = np.asarray(nearby, dtype=np.float64).reshape(-1, 3)
    offsets = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
    return nearby[(nearby @ own < np.cos(np.radians(CREASE_DEG))) & (offsets @ own <= 0.0)]


def contact_normal(own: np.ndarray, sharp: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """The contact normal (3,) a flat pad pressing along the outward ``direction`` (3,) meets.

    own : (3,) the surface normal at the contact; sharp : (e, 3) the normals of a convex edge
    there (:func:`edge_normals`), which span the normal cone with ``own``; the cone's direction
    nearest ``direction`` is the contact normal (``own`` where ``sharp`` is empty).
    """
    own = np.asarray(own, dtype=np.float64)
    sharp = np.asarray(sharp, dtype=np.float64).reshape(-1, 3)
    if len(sharp) == 0:
        return own
    return cone_direction(np.vstack([own, sharp]), direction)


def faces_near(mesh: trimesh.Trimesh, point: np.ndarray, face: int, tolerance: float) -> np.ndarray:
    """Indices of the faces of ``mesh`` within ``tolerance`` (m) of ``point`` (3,) on ``face``
    (``face`` among them)."""
    if tolerance <= 0.0:
        return np.array([face])
    edge = float(mesh.edges_unique_length.max())
    vertices = mesh.kdtree.query_ball_point(point, tolerance + edge)
    candidates = np.unique(mesh.vertex_faces[vertices].ravel())
    candidates = candidates[candidates >= 0]
    closest = trimesh.triangles.closest_point(mesh.triangles[candidates],
                                              np.repeat(point[None], len(candidates), axis=0))
    near = candidates[np.linalg.norm(closest - point, axis=1) <= tolerance]
    return np.union1d(near, [face])


def closest_points(mesh: trimesh.Trimesh, points: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closest surface points of ``mesh`` to ``points`` ``(k, 3)``, the outward unit normals
    of their faces (both ``(k, 3)`` float64) and the face indices ``(k,)``."""
    closest, _, faces = trimesh.proximity.closest_point(mesh, np.asarray(points, dtype=np.float64))
    faces = np.asarray(faces, dtype=np.int64)
    return (np.asarray(closest, dtype=np.float64),
            np.asarray(mesh.face_normals[faces], dtype=np.float64), faces)


def snap_pair(mesh: trimesh.Trimesh, c1: np.ndarray, c2: np.ndarray, tolerance: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """The two contacts ``c1``, ``c2`` (3,) snapped to ``mesh``, and their outward contact normals.

    tolerance : metres; faces this close to a snapped contact span its normal cone (module doc).
    Returns ``(points (2, 3), normals (2, 3))`` float64, normals unit.
    """
    points, normals, faces = closest_points(mesh, np.stack([c1, c2]))
    axis = points[0] - points[1]
    span = np.linalg.norm(axis)
    if span == 0.0:
        return points, normals
    for k, sign in enumerate((1.0, -1.0)):
        near = faces_near(mesh, points[k], int(faces[k]), tolerance)
        sharp = edge_normals(normals[k], mesh.face_normals[near],
                             mesh.triangles_center[near] - points[k])
        normals[k] = contact_normal(normals[k], sharp, sign * axis / span)
    return points, normals
