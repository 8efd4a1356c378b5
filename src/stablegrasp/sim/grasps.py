"""The grasps the knock experiment compares, as contact pairs on the object's mesh.

* **network**: the trained predictor's top grasp on the object's cloud (``train.cloud_source``),
  with its predicted approach angle tried first;
* **analytic_best**: the labels' ``best_pair`` of keypoints;
* **intuitive**: what a person would do: through the centre of mass, across the narrowest
  horizontal width (``INTUITIVE_DIRECTIONS`` directions, contacts by ray casting from the centre
  of mass), from straight above;
* **random**: a random antipodal keypoint pair (force closure at the model's mu, narrower than the
  open hand), drawn from ``rng(seed, "simulate", id, "random")``;
* **validity**: keypoint pairs with S > 0 that fit the hand, at evenly spaced ranks of S (so they
  span its range; where the Panda cannot execute a rank's pair, the nearest rank's that it can),
  for the rank correlation of S with the critical mass.
* **zero**: keypoint pairs that the labels score S = 0 (the model's "cannot hold the object"),
  that fit the hand and are at least ``ZERO_MIN_WIDTH`` wide (a two-contact pinch, not one pad's
  patch), drawn at random from ``rng(seed, "simulate", id, "zero")`` (where the Panda cannot
  execute a draw, the next draw that it can), to check the model's gate against the physics.

Every pair's contacts are snapped to the mesh (closest point, the contact normal of
:mod:`stablegrasp.surface`: the face's, or on an edge its normal cone's closest to the grasp axis) before
it is simulated and before its S and epsilon are computed, so the physics and the model see the
same contacts. Keypoint pairs have no angle: they try the approach fan of
``grasp.approach_angles`` (from straight above outwards) and take the first feasible angle.
"""

from __future__ import annotations

import numpy as np
import trimesh

from stablegrasp.loader import spread_indices
from stablegrasp.surface import snap_pair
from stablegrasp.sim.robot import MAX_WIDTH

#: Horizontal directions (over half a turn) searched for the narrowest width.
INTUITIVE_DIRECTIONS = 180
#: The narrowest pair drawn as an S = 0 grasp, m: narrower, both contacts fall on one pad.
ZERO_MIN_WIDTH = 0.01


def snapped_pair(mesh: trimesh.Trimesh, c1: np.ndarray, c2: np.ndarray, edge_tolerance: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(p1, o1, p2, o2): the contacts (3,) snapped to ``mesh`` and their outward contact normals
    there (:func:`stablegrasp.surface.snap_pair`; ``edge_tolerance`` in metres)."""
    points, normals = snap_pair(mesh, c1, c2, edge_tolerance)
    return points[0], normals[0], points[1], normals[1]


def intuitive_pair(mesh: trimesh.Trimesh, center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Contacts (3,) each: the narrowest horizontal chord of ``mesh`` through ``center`` (3,)."""
    phi = np.arange(INTUITIVE_DIRECTIONS) * np.pi / INTUITIVE_DIRECTIONS
    dirs = np.column_stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)])
    rays = np.vstack([dirs, -dirs])
    origins = np.repeat(np.asarray(center, dtype=np.float64)[None], len(rays), axis=0)
    hits, ray_ids, _ = mesh.ray.intersects_location(origins, rays, multiple_hits=False)
    reach = np.full(len(rays), np.inf)
    np.minimum.at(reach, ray_ids, np.linalg.norm(hits - origins[ray_ids], axis=1))
    width = reach[:INTUITIVE_DIRECTIONS] + reach[INTUITIVE_DIRECTIONS:]
    k = int(np.argmin(width))
    return center + reach[k] * dirs[k], center - reach[INTUITIVE_DIRECTIONS + k] * dirs[k]


def random_antipodal_pair(points: np.ndarray, normals: np.ndarray, mu: float,
                          gen: np.random.Generator) -> tuple[int, int] | None:
    """A random keypoint pair (i, j) in force closure that fits the hand; None if none does.

    points, normals : (n, 3) the keypoints and their outward normals.
    """
    from stablegrasp.mechanics import force_closure

    i, j = np.triu_indices(points.shape[0], k=1)
    for k in gen.permutation(len(i)):
        a, b = int(i[k]), int(j[k])
        if (np.linalg.norm(points[a] - points[b]) <= MAX_WIDTH
                and force_closure(points[a], normals[a], points[b], normals[b], mu)):
            return a, b
    return None


def _pairs_in_hand(points: np.ndarray, min_width: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The keypoint pairs (i, j), i < j, as two index arrays in ``np.triu_indices`` order, whose
    contacts among ``points`` (n, 3) are ``min_width`` to ``MAX_WIDTH`` apart: the hand fits
    them."""
    i, j = np.triu_indices(len(points), k=1)
    width = np.linalg.norm(points[i] - points[j], axis=1)
    fits = (width >= min_width) & (width <= MAX_WIDTH)
    return i[fits], j[fits]


def validity_candidates(S: np.ndarray, points: np.ndarray, count: int, tries: int
                        ) -> list[list[tuple[int, int]]]:
    """Per rank of ``count`` evenly spaced ranks of S (lowest and highest included) among the
    pairs with S > 0 that fit the hand, up to ``tries`` pairs (i, j): that rank's, then the
    nearest ranks on either side within its share of the ranks (halfway to the next chosen rank).
    The first of each list that the hand can execute stands for its rank, so the grasps span the
    range of S even where the Panda cannot reach some pairs.

    S : (n, n) the labels' stability; points : (n, 3) the keypoints.
    """
    i, j = _pairs_in_hand(points)
    positive = S[i, j] > 0
    i, j = i[positive], j[positive]
    n = len(i)
    if n == 0:
        return []
    order = np.argsort(S[i, j], kind="stable")
    ranks = spread_indices(count, n)
    bounds = np.concatenate([[-1], (ranks[:-1] + ranks[1:]) // 2, [n - 1]])
    out = []
    for k, r in enumerate(ranks):
        lo, hi = bounds[k] + 1, bounds[k + 1]
        near = sorted(range(lo, hi + 1), key=lambda q: (abs(q - r), q))[:tries]
        out.append([(int(i[order[q]]), int(j[order[q]])) for q in near])
    return out


def zero_candidates(S: np.ndarray, points: np.ndarray, count: int, tries: int,
                    gen: np.random.Generator) -> list[list[tuple[int, int]]]:
    """``count`` disjoint lists of up to ``tries`` keypoint pairs (i, j) with S = 0 that fit the
    hand and are at least ``ZERO_MIN_WIDTH`` wide, in a random order drawn from ``gen`` (fewer
    lists when fewer pairs qualify). The first of each list that the hand can execute stands for
    it, as for :func:`validity_candidates`.

    S : (n, n) the labels' stability; points : (n, 3) the keypoints.
    """
    i, j = _pairs_in_hand(points, ZERO_MIN_WIDTH)
    keep = np.flatnonzero(S[i, j] == 0)
    order = keep[gen.permutation(len(keep))]
    chunks = [order[k:k + tries] for k in range(0, len(order), tries)] if tries > 0 else []
    return [[(int(i[q]), int(j[q])) for q in chunk] for chunk in chunks[:count]]
