"""The paper's own stability method (METHODS A, read literally), kept as the speed and ranking
baseline: sample feasible force combinations of both fingers, map them through Eq. 3 to points
of the external action domain, take the 6-D convex hull of those points and weight its volume by
the mean weight phi e^-phi of the points. No gate (the paper has none): D = E - w_g with gravity
on, E with gravity off, as for S. It under-fills the domain and is compared with S by speed and
rank correlation only, never by value.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from stablegrasp.mechanics.config import LITERAL_SEED, StabilityConfig
from stablegrasp.mechanics.contact import contact_wrench_matrices
from stablegrasp.mechanics.stability import object_radius, pair_domain, validate_pair


def _feasible_forces(rng: np.random.Generator, count: int, config: StabilityConfig
                     ) -> np.ndarray:
    """(count, 4) contact forces (a, b, N, M) uniform in the set of Eq. 2 (by rejection)."""
    out = np.empty((0, 4))
    n_max, mu, k, alpha = config.n_max, config.mu, config.torsion_k, config.torsion_alpha
    m_max = (mu * n_max) ** (2.0 / alpha) / k ** (1.0 / alpha)
    while len(out) < count:
        draw = rng.uniform(-1.0, 1.0, size=(4 * count, 4)) * [mu * n_max, mu * n_max, 1.0, m_max]
        draw[:, 2] = (draw[:, 2] + 1.0) * 0.5 * n_max
        lhs = draw[:, 0] ** 2 + draw[:, 1] ** 2 + k * np.abs(draw[:, 3]) ** alpha
        out = np.concatenate([out, draw[lhs <= (mu * draw[:, 2]) ** 2]])
    return out[:count]


def literal_pair_stability(p1, o1, p2, o2, *, center, mass: float, config: StabilityConfig,
                           directions: np.ndarray | None = None,
                           radius: float | None = None) -> float:
    """The paper's S of one pair: hull volume of sampled domain points x their mean weight.

    Arguments as :func:`stablegrasp.mechanics.pair_stability`. The number of sampled force
    combinations is ``len(directions)`` when a direction set is given, else
    ``config.n_directions`` (the paper's "around 2000 points"); the samples are the same for
    every pair (seed ``LITERAL_SEED``). A flat (rank-deficient) point set has volume 0.
    """
    points, outward, c = validate_pair(p1, o1, p2, o2, center, mass)
    count = config.n_directions if directions is None else len(directions)
    span = float(np.linalg.norm(points[1] - points[0]))
    G, wg = pair_domain(contact_wrench_matrices(points, outward, c), span,
                        object_radius(points, c, radius), mass, config)
    rng = np.random.default_rng(LITERAL_SEED)
    forces = np.concatenate([_feasible_forces(rng, count, config),
                             _feasible_forces(rng, count, config)], axis=1)
    x = -(forces @ G.T) - wg
    try:
        volume = ConvexHull(x).volume
    except QhullError:
        return 0.0
    phi = np.linalg.norm(x[:, :3], axis=1) + np.linalg.norm(x[:, 3:], axis=1)
    return float(volume * np.mean(phi * np.exp(-phi))) if math.isfinite(volume) else 0.0
