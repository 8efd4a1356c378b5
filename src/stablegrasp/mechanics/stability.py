"""The stability S of Eq. 1, Ferrari-Canny epsilon and force closure, for a pair and for an object.

S = pi^3 * mean over a fixed direction set of a^-6 Gamma(7) P(7, a rho(u)) with a = phi(u)
(design page, "Stability"), 0 when the origin is not in D (the gate) or G has rank 5 or less.
rho comes from :mod:`stablegrasp.mechanics.domain` (alpha = 2) or
:mod:`stablegrasp.mechanics.torsion` (other alpha).

The traversal (:func:`object_labels`) is coarse-to-fine, and its answer is that of the full set
wherever it matters: every pair is first gated (rank, then phase I: most pairs stop here); each
holding pair's S is estimated on the first 128 directions of the set, the pairs above 0.4 of
the object's best on the first 512, and the pairs above 0.7 of the best (and the 10 best) on the
whole set (``REFINE_LEVELS``). The top pairs are therefore exact on the full set; the others
keep a prefix estimate, whose relative error against the full set (measured on the refined
pairs, returned in ``ObjectLabels.coarse_error``; on the project's objects 4-10 % median at
128 directions and 1-4 % at 512) is far from the labels' thresholds at S / S_max = 0.9 and 0.5.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from stablegrasp.mechanics import domain, torsion
from stablegrasp.mechanics.config import (EPSILON_MIN_STEP, EPSILON_PATTERN_SEED,
                                          EPSILON_SCAN_DIRECTIONS, EPSILON_SEARCH_STEPS,
                                          EPSILON_STARTS, MIN_NORMAL_NORM, REFINE_LEVELS,
                                          REFINE_MIN_PAIRS, StabilityConfig)
from stablegrasp.mechanics.contact import (contact_wrench_matrices, force_closure,
                                           gravity_wrench, normalise_wrenches,
                                           resolve_torque_length)
from stablegrasp.mechanics.directions import check_directions, direction_set
from stablegrasp.params import MIN_TORQUE_LENGTH

SETTINGS = domain.solver_settings()
#: Moves of the epsilon pattern search: the 12 signed axes and 12 fixed oblique directions.
_PATTERN = np.concatenate([np.eye(6), -np.eye(6),
                           np.random.default_rng(EPSILON_PATTERN_SEED).normal(size=(12, 6))])
_PATTERN[12:] /= np.linalg.norm(_PATTERN[12:], axis=1, keepdims=True)


@dataclasses.dataclass
class ObjectLabels:
    """Labels of every keypoint pair of one object.

    S, epsilon : (K, K) float64 symmetric, zero diagonal; force_closure : (K, K) bool;
    refined : (K, K) bool, pairs computed on the full direction set (the others: a prefix);
    best_pair : (2,) int64; coarse_error : (m, levels - 1) float64, |S_level / S - 1| of the
    refined pairs at each earlier level of REFINE_LEVELS (empty for alpha != 2).
    """

    S: np.ndarray
    epsilon: np.ndarray
    force_closure: np.ndarray
    refined: np.ndarray
    best_pair: np.ndarray
    coarse_error: np.ndarray


@dataclasses.dataclass
class _Pair:
    """One pair's factored domain (alpha = 2: scaled grasp matrix and its factors)."""

    Gs: np.ndarray
    wg: np.ndarray
    holds: bool
    interior: bool = False
    P: np.ndarray | None = None
    Z: np.ndarray | None = None
    f0: np.ndarray | None = None
    w0: np.ndarray | None = None


def _as_vec(x, name: str) -> np.ndarray:
    v = np.asarray(x, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite 3-vector")
    return v


def _unit_rows(normals: np.ndarray) -> np.ndarray:
    """Finite (K, 3) normals as unit rows; a row too long to square (1e200) is first scaled by
    its largest component."""
    with np.errstate(over="ignore"):
        norms = np.linalg.norm(normals, axis=1, keepdims=True)
    if np.any(norms < MIN_NORMAL_NORM):
        raise ValueError("normals must be non-zero")
    long = ~np.isfinite(norms[:, 0])
    if np.any(long):
        normals = normals.copy()
        normals[long] /= np.max(np.abs(normals[long]), axis=1, keepdims=True)
        norms[long] = np.linalg.norm(normals[long], axis=1, keepdims=True)
    return normals / norms


def object_radius(points: np.ndarray, center: np.ndarray, radius: float | None) -> float:
    """The object radius for ``torque_length="object_radius"``: ``radius`` if given (a real
    number of at least ``MIN_TORQUE_LENGTH`` metres, a NumPy scalar or 0-d array too, else a
    ValueError), else the largest distance of ``points`` (K, 3) from ``center``."""
    if radius is None:
        return float(np.max(np.linalg.norm(points - center, axis=1)))
    value = np.asarray(radius)
    if not (value.ndim == 0 and value.dtype.kind in "iuf" and math.isfinite(float(value))
            and float(value) >= MIN_TORQUE_LENGTH):
        raise ValueError(f"radius must be a number of at least {MIN_TORQUE_LENGTH:g} m, "
                         f"got {radius!r}")
    return float(value)


def _scaled_columns(config: StabilityConfig) -> np.ndarray:
    """Column scale taking the unit isotropic cone to (a, b, N, M) in N and N m (alpha = 2)."""
    return config.n_max * np.array([1.0, 1.0, 1.0, 1.0 / math.sqrt(config.torsion_k)])


def _factor(Gs: np.ndarray, wg: np.ndarray, mu: float) -> _Pair:
    """Rank test, gate, and the factors of the radial solves of one pair.

    With the origin on the boundary of D, the radial solves start from
    ``domain.boundary_start`` instead.
    """
    full, P, Z, f0 = domain.pair_setup(Gs, wg, SETTINGS)
    pair = _Pair(Gs=Gs, wg=wg, holds=False)
    if not full:
        return pair
    status, _, w0 = domain.gate(f0, Z, mu, SETTINGS)
    if status < 0:
        return pair
    pair.holds, pair.interior, pair.P, pair.Z = True, status > 0, P, Z
    pair.f0, pair.w0 = (f0, w0) if status > 0 else domain.boundary_start(f0, w0)
    return pair


def pair_domain(wrench: np.ndarray, span: float, radius: float, mass: float,
                config: StabilityConfig) -> tuple[np.ndarray, np.ndarray]:
    """Normalised grasp matrix (6, 8) in physical force units and w_g (6,) of one pair (its
    moment rows 0 where the contacts coincide: :func:`resolve_torque_length`)."""
    length = resolve_torque_length(config, span, radius)
    G = normalise_wrenches(np.concatenate([wrench[0], wrench[1]], axis=1), config.f_ref, length)
    return G, gravity_wrench(mass, config)


def _epsilon(pair: _Pair, mu: float, directions: np.ndarray, rho_min: float,
             u_min: np.ndarray) -> float:
    if not pair.interior:
        return 0.0
    scan = directions[:EPSILON_SCAN_DIRECTIONS]
    return float(domain.inradius(pair.Gs, pair.wg, mu, scan, np.ascontiguousarray(u_min),
                                 rho_min, _PATTERN, EPSILON_SEARCH_STEPS, EPSILON_STARTS,
                                 EPSILON_MIN_STEP))


def _pair_terms(pair: _Pair, directions: np.ndarray, phi: np.ndarray, start: int, stop: int,
                mu: float) -> tuple[float, float, int]:
    """(sum of the ray integrals over directions[start:stop], the smallest rho, its index): the
    barrier method's rays, and the conic programme's where its centring did not converge."""
    total, rho_min, k_min, failed = domain.radial_sum(pair.P, pair.Z, pair.f0, pair.w0, mu,
                                                      directions, phi, start, stop, SETTINGS)
    for k in failed:
        rho = torsion.ray_from(pair.Gs, pair.f0 + pair.Z @ pair.w0, mu, 2.0, directions[k])
        total += domain.radial_weight(rho, phi[k])
        if rho < rho_min:
            rho_min, k_min = rho, int(k)
    return total, rho_min, k_min


def validate_pair(p1, o1, p2, o2, center, mass):
    """Checked inputs of one pair: points (2, 3), unit outward normals (2, 3), centre (3,)."""
    p1, p2 = _as_vec(p1, "p1"), _as_vec(p2, "p2")
    o = _unit_rows(np.stack([_as_vec(o1, "o1"), _as_vec(o2, "o2")]))
    c = _as_vec(center, "center")
    if not (math.isfinite(mass) and mass >= 0):
        raise ValueError("mass must be a non-negative number")
    return np.stack([p1, p2]), o, c


def pair_labels(p1, o1, p2, o2, *, center, mass: float, config: StabilityConfig,
                directions: np.ndarray | None = None, radius: float | None = None
                ) -> tuple[float, float, bool]:
    """(S, epsilon, force closure) of one pair on the given (or the built-in) direction set.

    p1, p2 : (3,) contact points (m); o1, o2 : (3,) outward normals; center : (3,) centre of
    mass; mass : kg; directions : (K, 6) or None (the first config.n_directions of the set);
    radius : the object radius for ``torque_length="object_radius"`` (default: the larger
    distance of the two contacts from the centre).
    """
    dirs = direction_set(config.n_directions) if directions is None else check_directions(directions)
    points, outward, G, wg, _ = _checked_domain(p1, o1, p2, o2, center, mass, config, radius)
    fc = bool(force_closure(points[0], outward[0], points[1], outward[1], config.mu))
    S, eps, _ = _domain_stability(G, wg, config, dirs, domain.direction_weights(dirs), epsilon=True)
    return S, eps, fc


def _checked_domain(p1, o1, p2, o2, center, mass, config: StabilityConfig, radius: float | None):
    """Checked points (2, 3) and outward normals (2, 3), ``pair_domain``'s G (6, 8) and w_g (6,),
    and the torque length l (m; inf where the contacts coincide) of one pair (``radius`` None: the
    farther contact's distance)."""
    points, outward, c = validate_pair(p1, o1, p2, o2, center, mass)
    span = float(np.linalg.norm(points[1] - points[0]))
    radius = object_radius(points, c, radius)
    G, wg = pair_domain(contact_wrench_matrices(points, outward, c), span, radius, mass, config)
    return points, outward, G, wg, resolve_torque_length(config, span, radius)


def wrench_capacity(p1, o1, p2, o2, wrench, *, center, mass: float, config: StabilityConfig,
                    radius: float | None = None) -> float:
    """How many times the external ``wrench`` the pair resists on top of the object's weight:
    the largest t with t * wrench in the disturbance domain D (0 where the pair cannot hold
    the object at all). One ray of the radial function that S integrates over all directions.

    wrench : (6,) force (N) and moment (N m) about ``center``, as a disturbance acts on the
    object; other arguments as :func:`pair_labels`.
    """
    wrench = np.asarray(wrench, dtype=np.float64).reshape(-1)
    if wrench.shape != (6,) or not np.all(np.isfinite(wrench)) or not np.any(wrench):
        raise ValueError("wrench must be 6 finite numbers, not all zero")
    _, _, G, wg, length = _checked_domain(p1, o1, p2, o2, center, mass, config, radius)
    if math.isinf(length):  # the contacts coincide (resolve_torque_length): no grasp
        return 0.0
    x = normalise_wrenches(wrench[:, None], config.f_ref, length)[:, 0]
    u = (x / np.linalg.norm(x))[None, :]
    rho = _domain_stability(G, wg, config, u, domain.direction_weights(u), epsilon=False)[2]
    return float(rho) / float(np.linalg.norm(x))


def _domain_stability(G: np.ndarray, wg: np.ndarray, config: StabilityConfig, dirs: np.ndarray,
                      phi: np.ndarray, epsilon: bool) -> tuple[float, float, float]:
    """(S, epsilon, the smallest rho(u) over ``dirs``) of one pair's domain (``pair_domain``'s
    G (6, 8) and w_g (6,)) on the directions ``dirs`` (K, 6) with their weights ``phi`` (K,);
    epsilon is 0 unless asked for (the general-alpha path always takes it, as that smallest rho);
    all three are 0 where the pair cannot hold the object."""
    if config.torsion_alpha != 2.0:
        return torsion.pair_stability_general(G, wg, config, dirs)
    pair = _factor(G * np.tile(_scaled_columns(config), 2), wg, config.mu)
    if not pair.holds:
        return 0.0, 0.0, 0.0
    total, rho_min, k_min = _pair_terms(pair, dirs, phi, 0, len(dirs), config.mu)
    eps = _epsilon(pair, config.mu, dirs, rho_min, dirs[k_min]) if epsilon else 0.0
    return domain.SPHERE_AREA * total / len(dirs), eps, float(rho_min)


def pair_stability(p1, o1, p2, o2, *, center, mass: float, config: StabilityConfig,
                   directions: np.ndarray | None = None, radius: float | None = None) -> float:
    """S of one pair (Eq. 1); arguments as :func:`pair_labels`."""
    return pair_labels(p1, o1, p2, o2, center=center, mass=mass, config=config,
                       directions=directions, radius=radius)[0]


def pairs_stability(points, normals, pairs, *, center, mass: float, config: StabilityConfig,
                    count: int | None = None, radius: float | None = None) -> np.ndarray:
    """S of chosen pairs of one point set, on the first ``count`` directions of the set.

    points : (K, 3) contact points (m); normals : (K, 3) outward normals; pairs : (m, 2) int
    indices into them; center : (3,); mass : kg; count : a prefix of the direction set (None:
    config.n_directions); radius : the object radius for ``torque_length="object_radius"``
    (default: the largest distance of a point from the centre). Returns (m,) float64. The
    contact matrices are built once for all points and epsilon is not computed, so checking many
    pairs of one cloud (:mod:`stablegrasp.refinement`) costs little more than their radial solves.
    """
    pts, nrm, c = _validate_object(points, normals, center, mass)
    index = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    dirs = direction_set(config.n_directions if count is None else min(int(count), config.n_directions))
    radius = object_radius(pts, c, radius)
    wrench = contact_wrench_matrices(pts, nrm, c)
    spans = np.linalg.norm(pts[index[:, 1]] - pts[index[:, 0]], axis=1)
    phi = domain.direction_weights(dirs)
    out = np.zeros(len(index))
    for k, ((i, j), span) in enumerate(zip(index, spans)):
        G, wg = pair_domain(wrench[[i, j]], span, radius, mass, config)
        out[k] = _domain_stability(G, wg, config, dirs, phi, epsilon=False)[0]
    return out


def _validate_object(points, normals, center, mass):
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or nrm.shape != pts.shape or len(pts) < 2:
        raise ValueError(f"points and normals must be (K, 3) arrays with K >= 2, got "
                         f"{pts.shape} and {nrm.shape}")
    if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(nrm))):
        raise ValueError("points and normals must be finite")
    c = _as_vec(center, "center")
    if not (math.isfinite(mass) and mass >= 0):
        raise ValueError("mass must be a non-negative number")
    return pts, _unit_rows(nrm), c


def object_labels(points, normals, *, center, mass: float, config: StabilityConfig,
                  directions: np.ndarray | None = None) -> ObjectLabels:
    """S, epsilon and force closure of every keypoint pair of one object (the traversal).

    points : (K, 3) keypoints (m); normals : (K, 3) outward normals; center : (3,); mass : kg;
    directions : (M, 6) or None (the built-in set of config.n_directions). The object radius
    (``torque_length="object_radius"``) is the largest distance from the centre to the points.
    """
    pts, nrm, c = _validate_object(points, normals, center, mass)
    dirs = direction_set(config.n_directions) if directions is None else check_directions(directions)
    K = len(pts)
    radius = object_radius(pts, c, None)
    wrench = contact_wrench_matrices(pts, nrm, c)
    I, J = np.triu_indices(K, 1)
    fc = np.zeros((K, K), dtype=bool)
    fc[I, J] = force_closure(pts[I], nrm[I], pts[J], nrm[J], config.mu)
    S = np.zeros((K, K))
    eps = np.zeros((K, K))
    refined = np.zeros((K, K), dtype=bool)
    spans = np.linalg.norm(pts[J] - pts[I], axis=1)
    if config.torsion_alpha != 2.0:
        for i, j, span in zip(I, J, spans):
            G, wg = pair_domain(wrench[[i, j]], span, radius, mass, config)
            S[i, j], eps[i, j], _ = torsion.pair_stability_general(G, wg, config, dirs)
        refined[I, J] = True
        coarse_error = np.zeros((0, len(REFINE_LEVELS) - 1))
    else:
        coarse_error = _traverse(wrench, I, J, spans, radius, mass, config, dirs, S, eps, refined)
    S, eps, fc, refined = (m | m.T if m.dtype == bool else m + m.T for m in (S, eps, fc, refined))
    best = np.unravel_index(int(np.argmax(S)), S.shape)
    return ObjectLabels(S=S, epsilon=eps, force_closure=fc, refined=refined,
                        best_pair=np.array(sorted(best), dtype=np.int64), coarse_error=coarse_error)


def _traverse(wrench, I, J, spans, radius, mass, config, dirs, S, eps, refined) -> np.ndarray:
    """The alpha = 2 coarse-to-fine pass; fills the upper triangles of S, eps and refined.

    Returns (m, levels - 1): |S_level / S - 1| of each fully refined pair at the earlier levels.
    """
    mu = config.mu
    scale = np.tile(_scaled_columns(config), 2)
    phi = domain.direction_weights(dirs)
    n_dirs = len(dirs)
    counts = [min(n if n is not None else n_dirs, n_dirs) for n, _ in REFINE_LEVELS]
    held = []
    for i, j, span in zip(I, J, spans):
        G, wg = pair_domain(wrench[[i, j]], span, radius, mass, config)
        pair = _factor(G * scale, wg, mu)
        if pair.holds:
            held.append([i, j, pair, 0.0, np.inf, 0, 0, []])  # total, rho_min, k_min, done, history
    if not held:
        return np.zeros((0, len(counts) - 1))
    for level, (count, (_, fraction)) in enumerate(zip(counts, REFINE_LEVELS)):
        if level == 0:
            chosen = held
        else:
            estimates = np.array([h[3] / h[6] for h in held])
            order = np.argsort(-estimates, kind="stable")
            cut = fraction * estimates[order[0]]
            chosen = [held[k] for rank, k in enumerate(order)
                      if estimates[k] >= cut or (level == len(counts) - 1
                                                 and rank < REFINE_MIN_PAIRS)]
        for h in chosen:
            if h[6] >= count:
                continue
            if h[6] > 0:
                h[7].append(h[3] / h[6])
            total, rho_min, k_min = _pair_terms(h[2], dirs, phi, h[6], count, mu)
            h[3] += total
            if rho_min < h[4]:
                h[4], h[5] = rho_min, k_min
            h[6] = count
    errors = []
    for i, j, pair, total, rho_min, k_min, done, history in held:
        S[i, j] = domain.SPHERE_AREA * total / done
        refined[i, j] = done == n_dirs
        if refined[i, j] and len(history) == len(counts) - 1 and total > 0:
            errors.append([abs(e / (total / done) - 1.0) for e in history])
        eps[i, j] = _epsilon(pair, mu, dirs, rho_min, dirs[k_min])
    return np.array(errors).reshape(-1, len(counts) - 1)


def object_stability(points, normals, *, center, mass: float, config: StabilityConfig
                     ) -> np.ndarray:
    """S of every keypoint pair: (K, K) float64, symmetric, zero diagonal (see object_labels)."""
    return object_labels(points, normals, center=center, mass=mass, config=config).S
