"""Reading what a user hands the simulation: a mesh file and a grasp file, validated once here.

Anything wrong (a missing or unreadable file, a mesh that is not watertight, bad JSON, a missing
key, a non-finite number, an angle that would bring the hand up from under the table, a contact
that is not on the mesh) is an :class:`~stablegrasp.errors.InputError` naming the file.

The grasp file may hold one grasp or the whole output of ``stablegrasp predict --json``
(``{"grasps": [...]}``, best first): then its top grasp is the one simulated.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from stablegrasp.errors import InputError
from stablegrasp.grasp import DEGENERATE, Grasp
from stablegrasp.params import number
from stablegrasp.storage import load_json, regular_file

GRASP_KEYS = ("c1", "c2", "angle")
#: A contact farther than this from the mesh's surface (m) means the grasp is not on the mesh.
CONTACT_TOLERANCE = 0.01
#: A mesh larger than this (m) across is not an object a Panda grasps: most likely millimetres.
MAX_EXTENT = 1.0
#: Slack on the angle's range [0, pi] for rounding in a written file.
ANGLE_SLACK = 1e-6
#: The object masses (kg) the simulation takes. Lighter, pybullet does not resolve the contacts
#: of the object with the Panda's fingers, which weigh 0.1 kg each: a 5 cm box of 3, 5 and 7 g
#: came out thrown, held to 0.03 kg and held to 0.27 kg (the pipeline's lightest object is 10 g).
#: Heavier, the object's inertia overflows long before; two pads hold nothing near it anyway.
MASS_RANGE = (0.01, 1000.0)


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """A watertight mesh with outward faces from any file trimesh reads."""
    path = Path(path)
    regular_file(path)
    if not path.suffix:
        raise InputError(path, "has no file extension, which trimesh reads the format from "
                               "(.obj, .stl, .ply, .off, .glb, ...)")
    try:
        str(path).encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(path, "the file name is not valid UTF-8, which trimesh cannot open: "
                               "rename the file") from None
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        said = " ".join(str(exc).split())[:120]
        raise InputError(path, f"not a readable mesh ({type(exc).__name__}"
                               f"{': ' + said if said else ''})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(path, "holds no triangles")
    # Checked before processing, which drops non-finite vertices and leaves a hole instead.
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputError(path, "has non-finite vertex coordinates")
    mesh.process()
    # A triangle over one vertex twice (zero area once the copies of a vertex are merged) or a
    # triangle listed twice adds nothing to the surface, but it leaves edges that other than two
    # faces share, which makes a closed surface read as open.
    faces = mesh.faces
    mesh.update_faces((faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
                      & (faces[:, 2] != faces[:, 0]))
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if not mesh.is_watertight:
        raise InputError(path, "is not watertight (mass and inertia need a closed surface)")
    if not mesh.is_winding_consistent:
        raise InputError(path, "has faces wound both ways (some facing in, some out): mass and "
                               "inertia need one orientation")
    if mesh.body_count > 1:
        raise InputError(path, f"holds {mesh.body_count} separate bodies; the simulation grasps "
                               "one object")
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
    for key, count in (("c1", 3), ("c2", 3), ("angle", None)):
        value = data[key]
        if not (number(value) if count is None else isinstance(value, list)
                and len(value) == count and all(map(number, value))):
            what = "a number" if count is None else "a list of three numbers"
            raise InputError(source, f"{key} must be {what}, got {json.dumps(value)[:60]}")
    try:
        c1, c2 = (np.array(data[key], dtype=np.float64) for key in ("c1", "c2"))
        angle = float(data["angle"])
    except OverflowError:
        raise InputError(source, "grasp holds a number too large for a float") from None
    if not (np.all(np.isfinite(c1)) and np.all(np.isfinite(c2)) and np.isfinite(angle)):
        raise InputError(source, "grasp holds a non-finite number")
    if np.abs(c1 - c2).max() < DEGENERATE:  # (a norm overflows on contacts near 1e308)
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


def object_mass(mass: float | None, mesh: trimesh.Trimesh, density: float,
                mesh_path: str | Path) -> float:
    """The object's mass in kg: ``mass`` (``--mass``) or, if None, the mesh's volume times
    ``density``; outside :data:`MASS_RANGE` it is an :class:`InputError`."""
    low, high = MASS_RANGE
    if mass is not None:
        if not low <= mass <= high:
            raise InputError("--mass", f"must be a mass in kg from {low:g} to {high:g}, got {mass}")
        return float(mass)
    weight = float(mesh.volume * density)
    if not low <= weight <= high:
        raise InputError(mesh_path, f"weighs {weight:.3g} kg at generate.density {density:g} "
                                    f"kg/m^3; the simulation takes {low:g} to {high:g} kg "
                                    "(give --mass, or is the mesh in other units?)")
    return weight


def place_on_table(mesh: trimesh.Trimesh, grasp: Grasp) -> tuple[trimesh.Trimesh, Grasp, np.ndarray]:
    """Move mesh and grasp together so that the mesh stands on the table at the origin: its
    lowest point at z = 0 (``docs/data.md``) and the middle of its horizontal extent at x = y = 0
    (the scene is built around the object; far out it would leave the table, and float32
    physics loses its precision). Returns both moved and the shift ``(3,)`` in metres."""
    low, high = mesh.bounds
    shift = np.array([-(low[0] + high[0]) / 2, -(low[1] + high[1]) / 2, -low[2]]) + 0.0  # no -0.0
    if not np.any(shift):
        return mesh, grasp, shift
    moved = mesh.copy().apply_translation(shift)
    return moved, Grasp(grasp.c1 + shift, grasp.c2 + shift, grasp.theta), shift


def check_grasp_on_mesh(mesh: trimesh.Trimesh, grasp: Grasp, mesh_path: str | Path,
                        grasp_path: str | Path) -> None:
    """Both contacts within :data:`CONTACT_TOLERANCE` of the mesh's surface, else an error."""
    with np.errstate(all="ignore"):  # a contact near the float range overflows on the way
        _, distance, _ = trimesh.proximity.closest_point(mesh, np.stack([grasp.c1, grasp.c2]))
    for name, d in zip(("c1", "c2"), distance):
        if not d <= CONTACT_TOLERANCE:  # NaN too
            far = f"{d * 1000:.0f} mm" if d < 1e6 else "more than 1000 km"
            raise InputError(grasp_path, f"{name} lies {far} from the surface of "
                             f"{mesh_path} (more than {CONTACT_TOLERANCE * 1000:.0f} mm): "
                             "the grasp and the mesh must be in the same frame, in metres")
