"""Stability for a torsion exponent alpha other than 2 (slow, general path).

The contact set of Eq. 2, a^2 + b^2 + k |M|^alpha <= mu^2 N^2 with 0 <= N <= n_max, is convex
for alpha >= 2 but is not a cone, so the closed-form cone machinery of
:mod:`stablegrasp.mechanics.domain` does not apply. What is computed:

* alpha >= 2: the integral of Eq. 1 over D itself (D is convex and, past the gate, star-shaped
  about the origin);
* 1 <= alpha < 2: the contact set is not convex; the integral is taken over the convex hull of
  D, which is D built from the convex hull of each contact set: the cone over its n_max
  cross-section, a^2 + b^2 + k (N / n_max)^(2 - alpha) |M|^alpha <= mu^2 N^2 (each smaller
  cross-section lies inside the scaled n_max one, so this cone is the hull).

rho(u) is a 3-unknown smooth nonlinear programme (t and the 2-D null space of G), solved by
SLSQP (with the fallbacks of :func:`_ray`) from the gate's start: the most interior point
SLSQP finds, or the squeeze nearest every N = 1/2 where that is further inside (where SLSQP
fails at the square root's kink: a pure squeeze with gravity off). epsilon is the smallest rho
over the direction set (an upper bound on the inradius, a few per cent high at 2000
directions). Where the origin lies
on the boundary of D (the gate's margin within GATE_TOL of 0; with gravity off, where f = 0
holds it and no interior point was found: a pair without force closure), the rays start
BOUNDARY_SHIFT of the way to the interior force f_c (every N = 1/2), as on the alpha = 2 path,
and epsilon is 0.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.optimize import minimize

from stablegrasp.mechanics.config import (BOUNDARY_SHIFT, GATE_TOL, RANK_RTOL, SLSQP_TOL,
                                          StabilityConfig)
from stablegrasp.mechanics.domain import direction_weights, radial_weight

_SPHERE_AREA = math.pi ** 3
_GATE_STARTS = ((0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))
_F_C = np.tile([0.0, 0.0, 0.5, 0.0], 2)  # every N = 1/2: strictly inside both contact sets
_FALLBACK_TOL = 1e-10  # trust-constr's xtol and gtol, where SLSQP ends infeasible
_BACKOFF_STEPS = 60  # bisections back to the feasible set, where trust-constr ends outside too


def _scaled(G: np.ndarray, config: StabilityConfig) -> np.ndarray:
    """Columns scaled so that the set reads a^2 + b^2 + (h(N)) |M|^alpha <= mu^2 N^2, N <= 1."""
    m_scale = (config.n_max ** 2 / config.torsion_k) ** (1.0 / config.torsion_alpha)
    return G * np.tile([config.n_max, config.n_max, config.n_max, m_scale], 2)


def _slacks(f: np.ndarray, mu: float, alpha: float) -> np.ndarray:
    """Constraint values (>= 0 feasible) of both contacts, (6,) from f (8,).

    The friction constraint is written mu N - sqrt(a^2 + b^2 + torsion), concave in f, so that
    SLSQP sees a convex programme.
    """
    out = np.empty(6)
    for i in range(2):
        a, b, n, m = f[4 * i: 4 * i + 4]
        n_pos = max(n, 0.0)
        torsion = abs(m) ** alpha * (n_pos ** (2.0 - alpha) if alpha < 2.0 else 1.0)
        out[3 * i] = mu * n - math.sqrt(a * a + b * b + torsion)
        out[3 * i + 1] = n
        out[3 * i + 2] = 1.0 - n
    return out


def pair_stability_general(G: np.ndarray, wg: np.ndarray, config: StabilityConfig,
                           directions: np.ndarray) -> tuple[float, float, float]:
    """(S, epsilon, the smallest rho(u) over ``directions``) of one pair for any alpha >= 1
    (epsilon is that smallest rho, but 0 where the origin lies on the boundary of D).

    G : (6, 8) normalised grasp matrix on physical (a, b, N, M); wg : (6,) normalised weight;
    directions : (K, 6) unit vectors.
    """
    Gs = _scaled(G, config)
    U, sv, Vt = np.linalg.svd(Gs)
    if sv[5] < RANK_RTOL * sv[0]:
        return 0.0, 0.0, 0.0
    P = np.linalg.pinv(Gs)
    Z = Vt[6:].T
    f0 = -P @ wg
    mu, alpha = config.mu, config.torsion_alpha

    def margin(x):
        return _slacks(f0 + Z @ x[:2], mu, alpha) - x[2] * np.array([1.0, 0.0, 1.0] * 2)

    best = None
    for w_start in _GATE_STARTS:  # the square roots make SLSQP start-sensitive
        x0 = np.array([*w_start, min(0.0, float(np.min(margin(np.array([*w_start, 0.0])))))])
        res = minimize(lambda x: -x[2], x0, method="SLSQP",
                       jac=lambda x: np.array([0.0, 0.0, -1.0]),
                       bounds=[(None, None), (None, None), (-1.0, 1.0)],
                       constraints=[{"type": "ineq", "fun": margin}],
                       options={"ftol": SLSQP_TOL, "maxiter": 500})
        if res.success and np.all(margin(res.x) > -GATE_TOL) and (best is None
                                                                  or res.x[2] > best[2]):
            best = res.x
    # Where SLSQP fails (at the square root's kink: a pure squeeze with gravity off), the point
    # of f0 + Z w nearest f_c still shows an interior origin if it is strictly inside: the rays
    # need a strictly feasible start, not the most interior one.
    w_c = Z.T @ (_F_C - f0)  # Z's columns are orthonormal
    at_c = margin(np.array([*w_c, 0.0]))
    sigma_c = float(np.min(at_c[[0, 2, 3, 5]]))  # the rows margin tightens
    if (best is None or best[2] < sigma_c) and np.all(at_c >= 0.0):
        best = np.array([*w_c, sigma_c])
    if best is not None and best[2] >= -GATE_TOL:
        interior, w0 = bool(best[2] > GATE_TOL), best[:2]
    elif not np.any(wg):  # f = 0 holds the origin: on D's boundary (SLSQP fails at that kink)
        interior, w0 = False, np.zeros(2)
    else:
        return 0.0, 0.0, 0.0
    if not interior:  # measured from a point just inside D (the module's docstring)
        f0 = BOUNDARY_SHIFT * _F_C + (1.0 - BOUNDARY_SHIFT) * f0
        w0 = (1.0 - BOUNDARY_SHIFT) * w0
    phi = direction_weights(directions)
    rho = np.array([_ray(f0, -P @ u, Z, w0, mu, alpha) for u in directions])
    terms = np.array([radial_weight(r, a) for r, a in zip(rho, phi)])
    rho_min = float(rho.min())
    return _SPHERE_AREA * float(np.mean(terms)), rho_min if interior else 0.0, rho_min


def _ray(f0: np.ndarray, g: np.ndarray, Z: np.ndarray, w0: np.ndarray, mu: float, alpha: float
         ) -> float:
    """rho along one direction: the largest t >= 0 with f0 + t g + Z w feasible for some w (2,),
    from the strictly feasible start (t, w) = (0, w0); f0, g (8,), Z (8, 2).

    SLSQP first. Where it ends outside the contact sets by more than GATE_TOL (up to 1 % of the
    rays of a pair inside D, a fifth to a third of one on its boundary: its iteration limit at
    a kink of the square root; at alpha < 2 up to 60 % too far out), trust-constr from the same
    start; where that ends outside too (or at no number), the farthest feasible point on the
    way from the start to its end (a lower bound on rho). A local solve may also stop short
    inside, which is not caught (a ray 35 % short at alpha = 1.9 has been seen)."""
    start = np.array([0.0, *w0])

    def slacks(x):
        return _slacks(f0 + x[0] * g + Z @ x[1:], mu, alpha)

    def feasible(x):
        return float(np.min(slacks(x))) >= -GATE_TOL

    problem = dict(fun=lambda x: -x[0], x0=start, jac=lambda x: np.array([-1.0, 0.0, 0.0]),
                   constraints=[{"type": "ineq", "fun": slacks}])
    x = minimize(method="SLSQP", options={"ftol": SLSQP_TOL, "maxiter": 100}, **problem).x
    if not feasible(x):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # its notes on quasi-Newton updates of a linear aim
            x = minimize(method="trust-constr", options={"xtol": _FALLBACK_TOL, "maxiter": 100,
                                                         "gtol": _FALLBACK_TOL}, **problem).x
    if not feasible(x):
        x = x if np.all(np.isfinite(x)) else start
        low, high = 0.0, 1.0
        for _ in range(_BACKOFF_STEPS):
            mid = 0.5 * (low + high)
            low, high = (mid, high) if feasible(start + mid * (x - start)) else (low, mid)
        x = start + low * (x - start)
    return max(float(x[0]), 0.0)
