"""Reading what a user hands the simulation: a mesh file and a grasp file, validated once here.

Anything wrong (a missing or unreadable file, a mesh that is not watertight, bad JSON, a missing
key, a non-finite number, an angle that would bring the hand up from under the table, a contact
that is not on the mesh) is an :class:`~stablegrasp.errors.InputError` naming the file.

The grasp file may hold one grasp or the whole output of ``stablegrasp predict --json``
(``{"grasps": [...]}``, best first): then its top grasp is the one simulated.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from stablegrasp.errors import InputError
from stablegrasp.grasp import DEGENERATE, Grasp
from stablegrasp.storage import load_json

GRASP_KEYS = ("c1", "c2", "angle")
#: A contact farther than this from the mesh's surface (m) means the grasp is not on the mesh.
CONTACT_TOLERANCE = 0.01
#: A mesh larger than this (m) across is not an object a Panda grasps: most likely millimetres.
MAX_EXTENT = 1.0
#: Slack on the angle's range [0, pi] for rounding in a written file.
ANGLE_SLACK = 1e-6


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """A watertight mesh with outward faces from any file trimesh reads."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such mesh file")
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise InputError(path, f"not a readable mesh ({type(exc).__name__})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(path, "holds no triangles")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputError(path, "has non-finite vertex coordinates")
    if not mesh.is_watertight:
        raise InputError(path, "is not watertight (mass and inertia need a closed surface)")
    extent = float(np.max(mesh.extents))
    if extent > MAX_EXTENT:
        raise InputError(path, f"is {extent:g} m across; meshes are read in metres (is it in millimetres?)")
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def grasp_from_json(data: object, source: str | Path) -> Grasp:
    """A :class:`Grasp` from the predictor's JSON form (at least c1, c2, angle)."""
    if not isinstance(data, dict):
        raise InputError(source, "a grasp must be a JSON object with c1, c2 and angle")
    missing = [k for k in GRASP_KEYS if k not in data]
    if missing:
        raise InputError(source, f"grasp lacks {', '.join(missing)}")
    try:
        c1 = np.asarray(data["c1"], dtype=np.float64)
        c2 = np.asarray(data["c2"], dtype=np.float64)
        angle = float(data["angle"])
    except (TypeError, ValueError):
        raise InputError(source, "c1 and c2 must be three numbers each, angle a number") from None
    if c1.shape != (3,) or c2.shape != (3,):
        raise InputError(source, "c1 and c2 must be three numbers each")
    if not (np.all(np.isfinite(c1)) and np.all(np.isfinite(c2)) and np.isfinite(angle)):
        raise InputError(source, "grasp holds a non-finite number")
    if np.linalg.norm(c1 - c2) < DEGENERATE:
        raise InputError(source, "the two contacts coincide")
    if not -ANGLE_SLACK <= angle <= np.pi + ANGLE_SLACK:
        raise InputError(source, f"angle must be in [0, pi] (pi/2 is from straight above), got {angle:g}")
    return Grasp(c1, c2, angle)


def load_grasp(path: str | Path) -> Grasp:
    """One grasp from a JSON file: a grasp object, or predict's output (its top grasp)."""
    data = load_json(path)
    if isinstance(data, dict) and "grasps" in data:
        grasps = data["grasps"]
        if not isinstance(grasps, list) or not grasps:
            raise InputError(path, "'grasps' must be a non-empty list of grasps")
        data = grasps[0]
    return grasp_from_json(data, path)


def rest_on_table(mesh: trimesh.Trimesh, grasp: Grasp) -> tuple[trimesh.Trimesh, Grasp, float]:
    """Move mesh and grasp together vertically so that the mesh's lowest point is on the table
    (z = 0, ``docs/data.md``); returns both moved and the shift ``dz`` in metres."""
    dz = -float(mesh.bounds[0, 2])
    if dz == 0.0:
        return mesh, grasp, 0.0
    shift = np.array([0.0, 0.0, dz])
    moved = mesh.copy().apply_translation(shift)
    return moved, Grasp(grasp.c1 + shift, grasp.c2 + shift, grasp.theta), dz


def check_grasp_on_mesh(mesh: trimesh.Trimesh, grasp: Grasp, mesh_path: str | Path,
                        grasp_path: str | Path) -> None:
    """Both contacts within :data:`CONTACT_TOLERANCE` of the mesh's surface, else an error."""
    _, distance, _ = trimesh.proximity.closest_point(mesh, np.stack([grasp.c1, grasp.c2]))
    for name, d in zip(("c1", "c2"), distance):
        if d > CONTACT_TOLERANCE:
            raise InputError(grasp_path, f"{name} lies {d * 1000:.0f} mm from the surface of "
                             f"{mesh_path} (more than {CONTACT_TOLERANCE * 1000:.0f} mm): "
                             "the grasp and the mesh must be in the same frame, in metres")
