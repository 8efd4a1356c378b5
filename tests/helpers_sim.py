"""Small worlds for the simulation tests: one box, a centred grasp, a coarse bisection, and a
one-object dataset in the layout of ``docs/data.md`` for the stage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from stablegrasp.grasp import Grasp
from stablegrasp.sim.scene import SimConfig, SimObject, box_mesh
from stablegrasp.storage import save_json, save_npy, save_npz

BOX = np.array([0.03, 0.02, 0.06])
BOX_MASS = 0.025
#: Four trials: the heaviest ball, then three halvings of [0, 1] kg.
COARSE = dict(mass_bounds=(0.0, 1.0), tolerance=0.2)


def box(size=BOX, mass: float = BOX_MASS) -> SimObject:
    """A box of ``size`` (3,) m resting on the table, centred on the z axis."""
    size = np.asarray(size, dtype=np.float64)
    return SimObject.from_mesh(box_mesh(size, [0.0, 0.0, size[2] / 2]), mass)


def centre_grasp(size=BOX, axis: int = 0, theta: float = np.pi / 2, height: float | None = None) -> Grasp:
    """Across the box along ``axis`` (0: x, 1: y) through its centre (or at ``height``)."""
    size = np.asarray(size, dtype=np.float64)
    c1 = np.array([0.0, 0.0, size[2] / 2 if height is None else height])
    c2 = c1.copy()
    c1[axis], c2[axis] = size[axis] / 2, -size[axis] / 2
    return Grasp(c1, c2, theta)


def coarse(**overrides) -> SimConfig:
    return SimConfig(**{**COARSE, **overrides})


def write_grasp(path: Path, grasp: Grasp) -> Path:
    path.write_text(json.dumps(grasp.to_json()), encoding="utf-8")
    return path


def box_keypoints(size=BOX, per_face: int = 2) -> np.ndarray:
    """(6, n) keypoints with outward normals on the four side faces of the box, at mid height
    and a little above."""
    size = np.asarray(size, dtype=np.float64)
    rows = []
    for axis in (0, 1):
        for sign in (1.0, -1.0):
            for k in range(per_face):
                p = np.array([0.0, 0.0, size[2] * (0.5 + 0.15 * k)])
                p[axis] = sign * size[axis] / 2
                n = np.zeros(3)
                n[axis] = sign
                rows.append(np.concatenate([p, n]))
    return np.asarray(rows).T


def write_dataset(root: Path, oid: str = "rectangular_prism_000", size=BOX) -> Path:
    """A one-object dataset under ``root`` (objects, keypoints, labels; no model, no split)."""
    size = np.asarray(size, dtype=np.float64)
    mesh = box_mesh(size, [0.0, 0.0, size[2] / 2])
    mesh.density = 700.0
    obj_dir = root / "data/objects" / oid
    obj_dir.mkdir(parents=True)
    mesh.export(obj_dir / "mesh.obj")
    save_json(root / "data/objects/index.json", {"objects": [{"id": oid, "kind": "rectangular_prism"}]})
    save_json(obj_dir / "meta.json", {"id": oid, "kind": "rectangular_prism", "mass": mesh.mass,
                                      "center_of_mass": mesh.center_mass, "inertia": mesh.moment_inertia})
    keypoints = box_keypoints(size)
    save_npy(obj_dir / "stitched.npy", keypoints[:3].astype(np.float32))
    save_npy(root / "data/keypoints" / oid / "stitched.npy", keypoints.astype(np.float32))
    n = keypoints.shape[1]
    S = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j and np.dot(keypoints[3:, i], keypoints[3:, j]) < -0.99:
                S[i, j] = 1.0 + keypoints[2, i] + keypoints[2, j] + abs(keypoints[0, i])
    best = np.array(np.unravel_index(np.argmax(S), S.shape), dtype=np.int64)
    save_npz(root / "data/labels" / oid / "stitched.npz", S=S, epsilon=S / 10,
             force_closure=S > 0, best_pair=best)
    return root
