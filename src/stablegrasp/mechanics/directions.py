"""The fixed set of unit directions of R^6 over which Eq. 1's spherical mean is estimated.

A scrambled Sobol sequence (seeded by ``DIRECTION_SEED``) mapped to Gaussians by the inverse
normal CDF and normalised: quasi-random, so every power-of-two prefix is itself a balanced set
(the coarse pass uses the first COARSE_DIRECTIONS), and fixed, so S is repeatable.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.special import ndtri
from scipy.stats import qmc

from stablegrasp.mechanics.config import DIRECTION_SEED


@functools.lru_cache(maxsize=8)
def _cached(n: int) -> np.ndarray:
    m = 1 << max(0, int(n - 1).bit_length())
    sample = qmc.Sobol(d=6, scramble=True, seed=DIRECTION_SEED).random(m)[:n]
    gauss = ndtri(np.clip(sample, 1e-12, 1.0 - 1e-12))
    out = gauss / np.linalg.norm(gauss, axis=1, keepdims=True)
    out.setflags(write=False)
    return out


def direction_set(n: int) -> np.ndarray:
    """The first ``n`` directions: (n, 6) float64 unit vectors (read-only, cached)."""
    return _cached(int(n))


def check_directions(directions: np.ndarray) -> np.ndarray:
    """Validate a caller's direction set: (K, 6) finite, normalised here; returns float64 (K, 6)."""
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 6 or len(d) == 0 or not np.all(np.isfinite(d)):
        raise ValueError(f"directions must be a finite (K, 6) array, got shape {d.shape}")
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    if np.any(norms == 0):
        raise ValueError("directions must be non-zero")
    return np.ascontiguousarray(d / norms)
