"""The ~50 grasp feature points of a dense cloud, and the keypoints stage.

The paper keeps "only the key grasping feature points ... and removed redundant points". Here
that is farthest-point sampling in a joint space of position and normal (``feature_fps``): each
point is ``(p / scale, w * n)`` with ``scale`` the cloud's RMS radius about its centroid and
``w`` the normal weight, so the picks spread over the surface AND over the directions of its
normals: every flat face, the bands of turning normals along edges and the curved patches are
represented, while a second point close in both position and normal to one already chosen is
never taken. ``fps`` is plain farthest-point sampling on positions, ``random`` a seeded choice.
Every method starts from, or draws with, the caller's generator, so it is deterministic.

Keypoints are drawn only from points whose normal agrees with its neighbourhood's (positive dot
product with the mean normal of its nearest neighbours). A normal estimated from a noisy cloud
is sometimes flipped (inward); sampling in normal space would otherwise seek such outliers out,
and a pair of flipped normals "pinches" the object from inside and gets a spurious S.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from stablegrasp.errors import InputError
from stablegrasp.layout import read_index
from stablegrasp.params import PARAMS_NAME, rng
from stablegrasp.shapes import SOURCES
from stablegrasp.storage import atomic_dir, load_npy, save_json, save_npy

METHODS = ("feature_fps", "fps", "random")
#: ``keypoints.normal_weight`` when the caller gives none.
DEFAULT_NORMAL_WEIGHT = 0.5
#: Below this RMS radius (m) a cloud is treated as a point and positions are not rescaled.
DEGENERATE_SCALE = 1e-9
#: Neighbours whose mean normal a point's normal must agree with to be a keypoint candidate.
CONSISTENCY_NEIGHBOURS = 10


def farthest_point_sampling(features: np.ndarray, count: int, start: int) -> np.ndarray:
    """``(count,)`` int64 indices into ``features`` ``(n, d)``, greedily each farthest (in
    Euclidean distance) from those already chosen, beginning with ``start``."""
    if count > len(features):
        raise ValueError(f"cannot choose {count} of {len(features)} points")
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = start
    nearest = np.sum((features - features[start]) ** 2, axis=1)
    for i in range(1, count):
        chosen[i] = int(np.argmax(nearest))
        np.minimum(nearest, np.sum((features - features[chosen[i]]) ** 2, axis=1), out=nearest)
    return chosen


def feature_space(points: np.ndarray, normals: np.ndarray,
                  normal_weight: float = DEFAULT_NORMAL_WEIGHT) -> np.ndarray:
    """``(n, 6)``: ``points`` ``(n, 3)`` over their RMS radius beside ``normal_weight * normals``
    ``(n, 3)``."""
    centred = points - points.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum(centred ** 2, axis=1))))
    scale = scale if scale > DEGENERATE_SCALE else 1.0
    return np.hstack([centred / scale, normal_weight * normals])


def consistent_normals(points: np.ndarray, normals: np.ndarray,
                       neighbours: int = CONSISTENCY_NEIGHBOURS) -> np.ndarray:
    """``(n,)`` bool: the points whose normal has a positive dot product with the mean normal
    of its ``neighbours`` nearest other points (``points``, ``normals`` ``(n, 3)``)."""
    k = min(neighbours, len(points) - 1)
    if k < 1:
        return np.ones(len(points), dtype=bool)
    _, index = cKDTree(points).query(points, k=k + 1)
    mean = normals[index[:, 1:]].sum(axis=1)
    return np.einsum("ij,ij->i", mean, normals) > 0


def check_request(count: int, method: str, n: int | None = None) -> None:
    """A ValueError, worded for the ``keypoints`` params, unless ``method`` is one of
    :data:`METHODS` and ``count`` is positive and (given ``n``) at most a cloud's ``n`` points."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if count < 1:
        raise ValueError(f"count must be positive, got {count}")
    if n is not None and count > n:
        raise ValueError(f"count is {count}, more than the {n} points")


def select_keypoints(points: np.ndarray, normals: np.ndarray, count: int, method: str,
                     rng: np.random.Generator,
                     normal_weight: float = DEFAULT_NORMAL_WEIGHT) -> np.ndarray:
    """``(count,)`` int64 indices of the keypoints of a cloud ``points``/``normals`` ``(n, 3)``.

    ``method`` is one of :data:`METHODS`; ``rng`` picks the first point (or all, ``random``).
    Candidates are the points of :func:`consistent_normals` (all points where fewer than
    ``count`` are).
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    n = len(points)
    check_request(count, method, n)
    candidates = np.flatnonzero(consistent_normals(points, normals))
    if len(candidates) < count:
        candidates = np.arange(n)
    points, normals = points[candidates], normals[candidates]
    if method == "random":
        chosen = rng.choice(len(candidates), size=count, replace=False)
        return np.sort(candidates[chosen]).astype(np.int64)
    features = feature_space(points, normals, normal_weight) if method == "feature_fps" else points
    chosen = farthest_point_sampling(features, count, int(rng.integers(len(candidates))))
    return candidates[chosen].astype(np.int64)


def keypoints_dataset(objects_dir: str | Path, out_dir: str | Path, params: Mapping[str, Any],
                      seed: int, metrics_path: str | Path | None = None) -> dict:
    """Write ``data/keypoints/`` (``out_dir``, replaced atomically) for every object of
    ``objects_dir`` and both sources, from the ``keypoints`` params group; returns the metrics."""
    count, method = int(params["count"]), params["method"]
    try:
        check_request(count, method)
    except ValueError as exc:
        raise InputError(PARAMS_NAME, f"keypoints.{exc}") from None
    start = time.perf_counter()
    objects_dir = Path(objects_dir)
    index = read_index(objects_dir / "index.json")
    with atomic_dir(out_dir) as tmp:
        for entry in tqdm(index, desc="keypoints", unit="object", disable=None):
            oid = entry["id"]
            for source in SOURCES:
                points = load_npy(objects_dir / oid / f"{source}.npy").T.astype(np.float64)
                normals = load_npy(objects_dir / oid / f"{source}_normals.npy").T.astype(np.float64)
                try:
                    check_request(count, method, len(points))
                except ValueError as exc:
                    raise InputError(PARAMS_NAME, f"keypoints.{exc} of "
                                                  f"{objects_dir / oid / source}.npy") from None
                chosen = select_keypoints(points, normals, count, method,
                                          rng(seed, "keypoints", oid, source),
                                          float(params["normal_weight"]))
                keys = np.hstack([points[chosen], normals[chosen]]).T.astype(np.float32)
                save_npy(tmp / oid / f"{source}.npy", keys)
                save_npy(tmp / oid / f"{source}_index.npy", chosen)
    metrics = {"objects": len(index), "sources": list(SOURCES), "count": count, "method": method,
               "seconds": round(time.perf_counter() - start, 2)}
    if metrics_path is not None:
        save_json(metrics_path, metrics)
    return metrics
