"""Fixtures for the inference and evaluation tests: a small model saved to disk, small clouds.

``saved_model`` writes a randomly initialised network with its ``l2g.json`` to a temporary folder.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from stablegrasp.params import rng

#: A small network (fast on one core) in the model's own config keys.
SMALL_CONFIG: dict = {"feature_dim": 16, "candidates": 12, "neighbours": 4, "projection_neighbours": 3,
                      "sampler_hidden": [32], "local_widths": [8, 8, 8], "local_blocks": 1,
                      "local_k": 4, "local_rank": 4, "global_widths": [8, 8, 8, 16],
                      "global_k": 6, "global_dim": 32, "initial_temperature": 0.1,
                      "graph": "static", "global_points": 0}
#: The cloud size of the saved test model.
TEST_POINTS = 256


def build_network(config: dict | None = None) -> torch.nn.Module:
    """A randomly initialised, seeded network of :mod:`stablegrasp.model`."""
    from stablegrasp.model import L2G

    torch.manual_seed(0)
    return L2G(**(SMALL_CONFIG if config is None else config))


def save_model(folder: Path, net: torch.nn.Module, config: dict, points: int = TEST_POINTS) -> Path:
    """Write ``l2g.pt`` and ``l2g.json`` into ``folder``; returns the ``.pt`` path."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "l2g.pt"
    torch.save(net.state_dict(), path)
    (folder / "l2g.json").write_text(json.dumps({"config": config, "points": points}))
    return path


@pytest.fixture
def saved_model(tmp_path: Path) -> Path:
    """A freshly initialised small network saved as ``<tmp>/model/l2g.pt``."""
    return save_model(tmp_path / "model", build_network(), SMALL_CONFIG)


def box_cloud(count: int = 600, size=(0.04, 0.03, 0.06), key: str = "box") -> np.ndarray:
    """``(count, 3)`` points on the surface of a box resting on z = 0, in metres."""
    gen = rng(7, "tests", key)
    half = np.asarray(size) / 2.0
    pts = gen.uniform(-half, half, size=(count, 3))
    axis = gen.integers(0, 3, size=count)
    sign = gen.choice([-1.0, 1.0], size=count)
    pts[np.arange(count), axis] = sign * half[axis]
    return pts + np.array([0.1, -0.2, half[2]])


def write_dataset(root: Path, kinds=("rectangular_prism", "cylinder"), keypoints: int = 12,
                  points: int = 300, source: str = "stitched") -> list[str]:
    """A tiny pipeline layout under ``root`` (``docs/data.md``): one object per kind (boxes and
    cylinders), its cloud, keypoints (four antipodal side points, the rest sampled), labels by
    :func:`stablegrasp.mechanics.object_stability` (64 directions) and a split with every object
    in test. Returns the ids."""
    import trimesh

    from stablegrasp.mechanics import StabilityConfig, object_stability
    from stablegrasp.surface import closest_points

    ids = []
    for n, kind in enumerate(kinds):
        oid = f"{kind}_{n:03d}"
        ids.append(oid)
        if kind == "cylinder":
            mesh = trimesh.creation.cylinder(radius=0.02, height=0.05, sections=32)
        else:
            mesh = trimesh.creation.box(extents=[0.04, 0.03, 0.05])
        mesh.apply_translation([0.0, 0.0, 0.025])
        folder = root / "data/objects" / oid
        folder.mkdir(parents=True)
        mesh.export(folder / "mesh.obj")
        cloud, faces = trimesh.sample.sample_surface_even(mesh, points, seed=n)
        np.save(folder / f"{source}.npy", np.asarray(cloud).T.astype(np.float32))
        center, mass = mesh.center_mass, float(mesh.volume * 700.0)
        meta = {"id": oid, "kind": kind, "mass": mass, "center_of_mass": center.tolist()}
        (folder / "meta.json").write_text(json.dumps(meta))
        sides = np.array([[0.05, 0, 0.02], [-0.05, 0, 0.02], [0, 0.05, 0.03], [0, -0.05, 0.03]])
        kp_points, kp_normals, _ = closest_points(mesh, sides)
        pick = np.linspace(0, len(cloud) - 1, keypoints - len(sides)).astype(np.int64)
        kp_points = np.vstack([kp_points, np.asarray(cloud)[pick]])
        kp_normals = np.vstack([kp_normals, mesh.face_normals[faces[pick]]])
        kp = np.vstack([kp_points.T, kp_normals.T]).astype(np.float32)
        (root / "data/keypoints" / oid).mkdir(parents=True)
        np.save(root / "data/keypoints" / oid / f"{source}.npy", kp)
        S = object_stability(kp[:3].T.astype(np.float64), kp[3:].T.astype(np.float64), center=center,
                             mass=mass, config=StabilityConfig(n_directions=64))
        best = np.unravel_index(np.argmax(S), S.shape)
        (root / "data/labels" / oid).mkdir(parents=True)
        np.savez(root / "data/labels" / oid / f"{source}.npz", S=S, best_pair=np.array(best))
    (root / "models").mkdir(parents=True, exist_ok=True)
    (root / "models/split.json").write_text(json.dumps({"train": [], "val": [], "test": ids}))
    return ids
