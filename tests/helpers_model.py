"""Small synthetic datasets in the contract's format (``docs/data.md``) for the model's tests.

Spheres and boxes resting on the table, their clouds and outward normals sampled analytically,
keypoints a random subset of the cloud, and a stand-in for the analytic labels: S of a pair is its
antipodality (both normals along the grasp axis, opposed) times a Gaussian of the distance of its
midpoint from the centroid, so that the best grasps are centred antipodal ones, as in the real
labels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stablegrasp.model.data import DataPaths
from stablegrasp.storage import save_json, save_npy, save_npz

#: Width (m) of the Gaussian that rewards grasps through the centroid.
CENTRE_SIGMA = 0.01


def sphere_cloud(radius: float, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points and (n, 3) outward normals of a sphere resting on z = 0."""
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals * radius + [0.0, 0.0, radius], normals


def box_cloud(size: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points and normals of an axis-aligned box of ``size`` (3,) resting on z = 0."""
    size = np.asarray(size, dtype=np.float64)
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]]).repeat(2)
    face = rng.choice(6, size=n, p=areas / areas.sum())
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    points = (rng.random((n, 3)) - 0.5) * size
    points[np.arange(n), axis] = sign * size[axis] / 2
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return points + [0.0, 0.0, size[2] / 2], normals


def synthetic_labels(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(n, n) stand-in stability of every pair of (n, 3) contacts with (n, 3) normals."""
    d = points[None, :, :] - points[:, None, :]
    dist = np.linalg.norm(d, axis=-1)
    axis = d / np.maximum(dist, 1e-12)[..., None]
    along_i = -(normals[:, None, :] * axis).sum(-1)
    along_j = (normals[None, :, :] * axis).sum(-1)
    antipodal = np.clip(along_i, 0, None) * np.clip(along_j, 0, None)
    mid = (points[None] + points[:, None]) / 2 - points.mean(0)
    S = antipodal ** 4 * np.exp(-(mid ** 2).sum(-1) / (2 * CENTRE_SIGMA ** 2))
    np.fill_diagonal(S, 0.0)
    return (S + S.T) / 2


def write_dataset(root: Path, per_kind: int = 2, points: int = 400, keypoints: int = 24,
                  seed: int = 0, source: str = "stitched") -> DataPaths:
    """Write spheres (kind ``sphere``) and boxes (``rectangular_prism``) under ``root``."""
    rng = np.random.default_rng(seed)
    paths = DataPaths(root / "objects", root / "keypoints", root / "labels")
    index = []
    for kind in ("sphere", "rectangular_prism"):
        for k in range(per_kind):
            oid = f"{kind}_{k:03d}"
            if kind == "sphere":
                pts, nrm = sphere_cloud(rng.uniform(0.02, 0.035), points, rng)
            else:
                pts, nrm = box_cloud(rng.uniform([0.02, 0.03, 0.03], [0.04, 0.07, 0.08]),
                                     points, rng)
            pts = pts + [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.0]
            kp = np.sort(rng.choice(points, size=keypoints, replace=False))
            S = synthetic_labels(pts[kp], nrm[kp])
            best = np.array(np.unravel_index(np.argmax(S), S.shape), dtype=np.int64)
            save_npy(paths.objects / oid / f"{source}.npy", pts.T.astype(np.float32))
            save_npy(paths.objects / oid / f"{source}_normals.npy", nrm.T.astype(np.float32))
            save_npy(paths.keypoints / oid / f"{source}.npy",
                     np.concatenate([pts[kp], nrm[kp]], axis=1).T.astype(np.float32))
            save_npy(paths.keypoints / oid / f"{source}_index.npy", kp.astype(np.int64))
            save_npz(paths.labels / oid / f"{source}.npz", S=S, best_pair=best)
            index.append({"id": oid, "kind": kind})
    save_json(paths.objects / "index.json", {"objects": index})
    return paths


#: A narrow network with every part present, for fast tests: its sizes, over a config's.
TINY_MODEL = dict(candidates=12, neighbours=6, global_dim=64, global_widths=[16, 16, 32, 32],
                  local_widths=[8, 16, 24], local_rank=6, sampler_hidden=[64, 64], global_k=8)


def whole_config(sizes: dict) -> dict:
    """Every argument of ``L2G`` (as ``build_l2g`` requires them): ``sizes``, and L2G's own
    defaults for the others, as JSON holds them (lists, not tuples)."""
    import inspect

    from stablegrasp.model import L2G

    defaults = {name: list(p.default) if isinstance(p.default, tuple) else p.default
                for name, p in inspect.signature(L2G).parameters.items()}
    return {**defaults, **sizes}


def tiny_params(root: Path) -> dict:
    """The repository's params with a tiny network, one epoch, and MLflow under ``root``."""
    from stablegrasp.params import load_params

    params = load_params()
    params["pretrain"].update(epochs=1, batch_size=4)
    params["train"].update(
        pretrained=False, max_epochs=1, batch_size=2, lr=1e-3, threads=1,
        split={"train": 0.5, "val": 0.25, "test": 0.25},
        model={**params["train"]["model"], **TINY_MODEL},
        mlflow_uri=f"sqlite:///{root / 'mlflow.db'}", mlflow_artifacts=str(root / "mlartifacts"))
    return params
