"""Ground-truth grasps from the analytic labels: positives, negatives and their approach angles.

A keypoint pair is positive when its stability is near its object's best (S / S_max at least
``positive_ratio``) and negative when well below it (S / S_max under ``negative_ratio``, or S = 0).
Each ground-truth grasp gets the approach angle theta closest to straight down at which a simple
Franka Panda hand (two finger boxes and a palm box, in the hand frame of ``stablegrasp.grasp``)
touches neither the object's cloud nor the table z = 0. All lengths here are metres, world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stablegrasp.grasp import approach_angles, approach_basis, grasp_axis

#: Panda finger: thickness along X (beyond the contact), half-width along Y, reach along Z
#: (from below the contact towards the palm). Palm: half-extents along X and Y, depth along Z.
FINGER_THICKNESS = 0.010
FINGER_HALF_WIDTH = 0.011
FINGER_Z = (-0.010, 0.045)
PALM_HALF_X = 0.102
PALM_HALF_Y = 0.031
PALM_Z = (0.045, 0.110)
#: Gap between a contact and its finger box, so that the cloud's points at the contact itself
#: (and its depth noise) do not count as a collision.
CONTACT_CLEARANCE = 0.003
#: Number of approach angles tried in [0, pi].
FAN = 13


@dataclass(frozen=True)
class GraspTargets:
    """The ground truth of one object; pairs index its keypoints.

    positives : (P, 2) int64, positive_theta : (P,) float64,
    negatives : (Q, 2) int64, negative_theta : (Q,) float64,
    s_max : the object's largest S.
    """

    positives: np.ndarray
    positive_theta: np.ndarray
    negatives: np.ndarray
    negative_theta: np.ndarray
    s_max: float


def hand_boxes(width: float) -> np.ndarray:
    """The hand's boxes ``(3, 2, 3)`` (finger, finger, palm; min and max corner) in its frame."""
    inner = width / 2.0 + CONTACT_CLEARANCE
    outer = inner + FINGER_THICKNESS
    y = FINGER_HALF_WIDTH
    return np.array([
        [[inner, -y, FINGER_Z[0]], [outer, y, FINGER_Z[1]]],
        [[-outer, -y, FINGER_Z[0]], [-inner, y, FINGER_Z[1]]],
        [[-PALM_HALF_X, -PALM_HALF_Y, PALM_Z[0]], [PALM_HALF_X, PALM_HALF_Y, PALM_Z[1]]],
    ])


def _corners(boxes: np.ndarray) -> np.ndarray:
    """(b, 8, 3) corners of boxes (b, 2, 3)."""
    pick = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, 8).T
    return np.stack([boxes[:, pick[:, axis], axis] for axis in range(3)], axis=-1)


def approach_angle(c1: np.ndarray, c2: np.ndarray, cloud: np.ndarray,
                   fan: int = FAN) -> tuple[float, bool]:
    """The collision-free approach angle closest to straight down, and whether one was found.

    c1, c2 : (3,) contacts; cloud : (N, 3) the object's points. With no free angle, pi/2.
    """
    centre = (c1 + c2) / 2.0
    boxes = hand_boxes(float(np.linalg.norm(c1 - c2)))
    corners = _corners(boxes).reshape(-1, 3)
    # The frame of grasp_rotation for every angle at once: X is fixed, and Y, Z turn in the
    # plane of tY, tZ: Z = cos tY + sin tZ, Y = Z x X = cos (tY x X) + sin (tZ x X).
    x = grasp_axis(c1, c2)
    ty, tz = approach_basis(x)
    thetas = approach_angles(fan)
    cos, sin = np.cos(thetas)[:, None], np.sin(thetas)[:, None]
    yx, zx = np.cross(ty, x), np.cross(tz, x)
    rel = cloud - centre
    px = rel @ x
    r2 = (rel * rel).sum(1)
    inside = np.zeros(len(thetas), dtype=bool)
    for lo, hi in boxes:
        # Only points in a box's X slab (X does not turn with theta) and no nearer to the
        # centre than the box itself (the distance does not turn either) can be inside it.
        reach = float((np.clip(0.0, lo, hi) ** 2).sum())
        near = rel[(px >= lo[0]) & (px <= hi[0]) & (r2 >= reach)]
        py = cos * (near @ yx) + sin * (near @ zx)
        pz = cos * (near @ ty) + sin * (near @ tz)
        inside |= ((py >= lo[1]) & (py <= hi[1]) & (pz >= lo[2]) & (pz <= hi[2])).any(axis=1)
    lowest = (centre[2] + corners[:, 0] * x[2] + corners[:, 1] * (cos * yx[2] + sin * zx[2])
              + corners[:, 2] * (cos * ty[2] + sin * tz[2]))
    free = ~inside & (lowest.min(axis=1) >= 0.0)
    if free.any():
        return float(thetas[np.argmax(free)]), True
    return float(np.pi / 2), False


def grasp_targets(S: np.ndarray, keypoints: np.ndarray, cloud: np.ndarray,
                  positive_ratio: float, negative_ratio: float, max_negatives: int,
                  rng: np.random.Generator, fan: int = FAN) -> GraspTargets:
    """Positives, a random subset of at most ``max_negatives`` negatives, and their angles.

    S : (n, n) stability of keypoint pairs; keypoints : (n, 3); cloud : (N, 3).
    """
    S = np.asarray(S, dtype=np.float64)
    i, j = np.triu_indices(len(S), k=1)
    s = S[i, j]
    s_max = float(s.max()) if len(s) else 0.0
    ratio = s / s_max if s_max > 0 else np.zeros_like(s)
    pos = (ratio >= positive_ratio) & (s > 0)
    neg = np.flatnonzero((ratio < negative_ratio) | (s <= 0))
    if len(neg) > max_negatives:
        neg = np.sort(rng.choice(neg, size=max_negatives, replace=False))
    positives = np.stack([i[pos], j[pos]], axis=1).astype(np.int64)
    negatives = np.stack([i[neg], j[neg]], axis=1).astype(np.int64)

    def angles(pairs: np.ndarray) -> np.ndarray:
        return np.array([approach_angle(keypoints[a], keypoints[b], cloud, fan)[0]
                         for a, b in pairs], dtype=np.float64)

    return GraspTargets(positives, angles(positives), negatives, angles(negatives), s_max)
