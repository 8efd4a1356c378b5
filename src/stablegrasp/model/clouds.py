"""The network's view of a cloud: a fixed number of points, centred and scaled to the unit sphere.

The network sees every cloud in this normalised frame (centre = the points' mean, scale = their
largest distance from it) and its predictions go back to metres with :func:`denormalise`.
"""

from __future__ import annotations

import numpy as np

#: Below this radius a cloud is treated as a single point (scale 1, to avoid dividing by zero).
DEGENERATE_SCALE = 1e-12


def normalise(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre and scale a cloud to the unit sphere.

    points : (n, 3) float
    Returns ``(normalised (n, 3) float32, centre (3,) float64, scale float)`` with
    ``normalised = (points - centre) / scale``.
    """
    points = np.asarray(points, dtype=np.float64)
    centre = points.mean(axis=0)
    scale = float(np.linalg.norm(points - centre, axis=1).max())
    if scale < DEGENERATE_SCALE:
        scale = 1.0
    return ((points - centre) / scale).astype(np.float32), centre, scale


def denormalise(points: np.ndarray, centre: np.ndarray, scale: float) -> np.ndarray:
    """Back to metres: ``points * scale + centre``; points : (..., 3), returns float64 (..., 3)."""
    return np.asarray(points, dtype=np.float64) * scale + np.asarray(centre, dtype=np.float64)


def resample(n: int, count: int = 2000, rng: np.random.Generator | None = None) -> np.ndarray:
    """``(count,)`` int64: the rows of a cloud of ``n >= 1`` points that make exactly ``count``.

    With n >= count, a random subset without repeats, in increasing order; with n < count,
    every row once, then random repeats.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    if n >= count:
        return np.sort(rng.choice(n, size=count, replace=False)).astype(np.int64)
    extra = rng.choice(n, size=count - n, replace=True)
    return np.concatenate([np.arange(n), extra]).astype(np.int64)
