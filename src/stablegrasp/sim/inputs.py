"""Reading what a user hands the simulation: a mesh file and a grasp file, validated once here.

Anything wrong (a missing or unreadable file, a mesh that is not watertight, bad JSON, a missing
key, a non-finite number) is an :class:`~stablegrasp.errors.InputError` naming the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from stablegrasp.errors import InputError
from stablegrasp.grasp import DEGENERATE, Grasp
from stablegrasp.storage import load_json

GRASP_KEYS = ("c1", "c2", "angle")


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
    return Grasp(c1, c2, angle)


def load_grasp(path: str | Path) -> Grasp:
    """One grasp from a JSON file."""
    return grasp_from_json(load_json(path), path)
