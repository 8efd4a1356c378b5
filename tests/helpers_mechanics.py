"""Test helpers of the stability model: small analytic clouds of the six shapes and a slow,
independent reference for rho(u) and S (one clarabel conic programme per direction)."""

from __future__ import annotations

import math

import clarabel
import numpy as np
import scipy.sparse as sp
from scipy.special import gammainc

DENSITY = 700.0


def _sample_sphere_cap(rng, n, radius, centre, upper):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v[:, 2] = np.abs(v[:, 2]) * (1 if upper else -1)
    return centre + radius * v, v


def _sample_disk(rng, n, radius, z, up, inner=0.0):
    r = np.sqrt(rng.uniform(inner ** 2, radius ** 2, n))
    a = rng.uniform(0, 2 * math.pi, n)
    p = np.stack([r * np.cos(a), r * np.sin(a), np.full(n, z)], axis=1)
    nrm = np.tile([0.0, 0.0, 1.0 if up else -1.0], (n, 1))
    return p, nrm


def _prism(rng, n, corners, height):
    """Right prism over a convex CCW polygon (m, 2), resting on z = 0."""
    m = len(corners)
    edges = np.roll(corners, -1, axis=0) - corners
    lengths = np.linalg.norm(edges, axis=1)
    area = 0.5 * abs(np.sum(corners[:, 0] * np.roll(corners[:, 1], -1)
                            - np.roll(corners[:, 0], -1) * corners[:, 1]))
    weights = np.concatenate([lengths * height, [area, area]])
    face = rng.choice(m + 2, size=n, p=weights / weights.sum())
    pts = np.zeros((n, 3))
    nrm = np.zeros((n, 3))
    for k in range(n):
        f = face[k]
        if f < m:
            s = rng.uniform()
            xy = corners[f] + s * edges[f]
            pts[k] = (*xy, rng.uniform(0, height))
            nrm[k] = (edges[f, 1], -edges[f, 0], 0.0)
            nrm[k] /= lengths[f]
        else:
            while True:  # rejection inside the polygon
                xy = rng.uniform(corners.min(0), corners.max(0))
                cr = (edges[:, 0] * (xy[1] - corners[:, 1]) - edges[:, 1] * (xy[0] - corners[:, 0]))
                if np.all(cr >= 0):
                    break
            top = f == m + 1
            pts[k] = (*xy, height if top else 0.0)
            nrm[k] = (0.0, 0.0, 1.0 if top else -1.0)
    centroid = corners.mean(axis=0)
    return pts, nrm, np.array([*centroid, height / 2]), DENSITY * area * height


def shape_cloud(kind: str, rng: np.random.Generator, n: int = 40):
    """Points (n, 3), outward normals (n, 3), centre of mass (3,) and mass of a small object."""
    if kind == "sphere":
        r = 0.03
        p, nrm = _sample_sphere_cap(rng, n, r, np.array([0, 0, r]), True)
        p[: n // 2, 2] = 2 * r - p[: n // 2, 2]
        nrm[: n // 2, 2] *= -1
        return p, nrm, np.array([0, 0, r]), DENSITY * 4 / 3 * math.pi * r ** 3
    if kind == "cylinder":
        r, h = 0.03, 0.08
        ns = int(n * 0.7)
        a = rng.uniform(0, 2 * math.pi, ns)
        side = np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(0, h, ns)], axis=1)
        side_n = np.stack([np.cos(a), np.sin(a), np.zeros(ns)], axis=1)
        top, top_n = _sample_disk(rng, (n - ns) // 2, r, h, True)
        bot, bot_n = _sample_disk(rng, n - ns - (n - ns) // 2, r, 0.0, False)
        return (np.concatenate([side, top, bot]), np.concatenate([side_n, top_n, bot_n]),
                np.array([0, 0, h / 2]), DENSITY * math.pi * r * r * h)
    if kind == "rectangular_prism":
        lx, ly = 0.05, 0.04
        c = np.array([[-lx, -ly], [lx, -ly], [lx, ly], [-lx, ly]]) / 2
        return _prism(rng, n, c, 0.07)
    if kind == "triangular_prism":
        s = 0.06
        c = np.array([[0, 0], [s, 0], [s / 2, s * math.sqrt(3) / 2]]) - [s / 2, s / (2 * math.sqrt(3))]
        return _prism(rng, n, c, 0.08)
    if kind == "octagonal_prism":
        a = (np.arange(8) + 0.5) * math.pi / 4
        c = 0.03 * np.stack([np.cos(a), np.sin(a)], axis=1)
        return _prism(rng, n, c, 0.06)
    if kind == "two_hemispheres":
        r1, r2 = 0.035, 0.02
        n1 = n // 2
        n2 = (n - n1) * 2 // 3
        lo, lo_n = _sample_sphere_cap(rng, n1, r1, np.array([0, 0, r1]), False)
        hi, hi_n = _sample_sphere_cap(rng, n2, r2, np.array([0, 0, r1]), True)
        ring, ring_n = _sample_disk(rng, n - n1 - n2, r1, r1, True, inner=r2)
        v1, v2 = 2 / 3 * math.pi * r1 ** 3, 2 / 3 * math.pi * r2 ** 3
        zc = (v1 * (r1 - 3 * r1 / 8) + v2 * (r1 + 3 * r2 / 8)) / (v1 + v2)
        return (np.concatenate([lo, hi, ring]), np.concatenate([lo_n, hi_n, ring_n]),
                np.array([0, 0, zc]), DENSITY * (v1 + v2))
    raise ValueError(kind)


def reference_grasp_matrix(p, o, center, f_ref, length):
    """Normalised 6 x 8 grasp matrix on (a, b, N, M) per contact, tangents from an SVD."""
    cols = []
    for pi, oi in zip(p, o):
        n = -np.asarray(oi) / np.linalg.norm(oi)
        tangents = np.linalg.svd(n[None, :])[2][1:]
        arm = np.asarray(pi) - center
        for axis in (tangents[0], tangents[1], n):
            cols.append(np.concatenate([axis, np.cross(arm, axis)]))
        cols.append(np.concatenate([np.zeros(3), n]))
    G = np.array(cols).T
    G[:3] /= f_ref
    G[3:] /= f_ref * length
    return G


def _cones_problem(G, wg, cfg, u):
    """Clarabel data for max t (u given) or feasibility (u None) of t u + w_g + G f = 0."""
    nt = 0 if u is None else 1
    nv = nt + 8
    rows_eq = np.zeros((6, nv))
    if u is not None:
        rows_eq[:, 0] = u
    rows_eq[:, nt:] = G
    soc = []
    for i in range(2):
        block = np.zeros((4, nv))
        base = nt + 4 * i
        block[0, base + 2] = -cfg.mu
        block[1, base] = -1.0
        block[2, base + 1] = -1.0
        block[3, base + 3] = -math.sqrt(cfg.torsion_k)
        soc.append(block)
    bound = np.zeros((2, nv))
    bound[0, nt + 2] = 1.0
    bound[1, nt + 6] = 1.0
    A = np.vstack([rows_eq, *soc, bound])
    b = np.concatenate([-wg, np.zeros(8), [cfg.n_max, cfg.n_max]])
    cones = [clarabel.ZeroConeT(6), clarabel.SecondOrderConeT(4), clarabel.SecondOrderConeT(4),
             clarabel.NonnegativeConeT(2)]
    q = np.zeros(nv)
    if u is not None:
        q[0] = -1.0
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = 1e-10
    settings.tol_gap_rel = 1e-10
    settings.tol_feas = 1e-10
    solver = clarabel.DefaultSolver(sp.csc_matrix((nv, nv)), q, sp.csc_matrix(A), b, cones,
                                    settings)
    return solver.solve()


def reference_pair(p1, o1, p2, o2, *, center, mass, cfg, directions, radius=None):
    """Reference S of one pair on ``directions`` (K, 6): rank, gate and rho all by clarabel/SVD."""
    p = np.array([p1, p2], dtype=float)
    c = np.asarray(center, dtype=float)
    span = float(np.linalg.norm(p[1] - p[0]))
    if radius is None:
        radius = float(np.max(np.linalg.norm(p - c, axis=1)))
    length = {"grasp_span": span, "object_radius": radius}.get(cfg.torque_length,
                                                               cfg.torque_length)
    G = reference_grasp_matrix(p, [o1, o2], c, cfg.f_ref, length)
    wg = np.zeros(6)
    if cfg.gravity:
        wg[2] = -mass * cfg.g / cfg.f_ref
    sv = np.linalg.svd(G, compute_uv=False)
    if sv[5] < 1e-9 * sv[0]:
        return 0.0
    if "Solved" not in str(_cones_problem(G, wg, cfg, None).status):
        return 0.0
    rho = np.array([max(0.0, _cones_problem(G, wg, cfg, u).x[0]) for u in directions])
    a = np.linalg.norm(directions[:, :3], axis=1) + np.linalg.norm(directions[:, 3:], axis=1)
    terms = math.gamma(7) * gammainc(7, a * rho) / a ** 6
    return math.pi ** 3 * float(np.mean(terms))


def reference_rho(G, wg, cfg, u):
    """rho(u) by clarabel for a given normalised grasp matrix (6, 8) and w_g (6,)."""
    return _cones_problem(G, wg, cfg, u).x[0]


def _golden_max(f, lo, hi, steps=45):
    """The largest value of a concave f on [lo, hi] by golden-section search (the interval
    shrinks to 1e-9.4 of itself; the ends count too)."""
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    x1, x2 = b - ratio * (b - a), a + ratio * (b - a)
    f1, f2 = f(x1), f(x2)
    for _ in range(steps):
        if f1 < f2:
            a, x1, f1 = x1, x2, f2
            x2 = a + ratio * (b - a)
            f2 = f(x2)
        else:
            b, x2, f2 = x2, x1, f1
            x1 = b - ratio * (b - a)
            f1 = f(x1)
    return max(f1, f2, f(lo), f(hi))


def _section_support(ct, cm, r, k, alpha):
    """max of ct |(a, b)| + cm |M| over a^2 + b^2 + k |M|^alpha <= r (ct, cm >= 0): concave in
    |M| along the section's boundary."""
    if r <= 0.0:
        return 0.0
    return _golden_max(lambda m: ct * math.sqrt(max(r - k * m ** alpha, 0.0)) + cm * m, 0.0,
                       (r / k) ** (1.0 / alpha))


def reference_support_general(G, wg, cfg, v):
    """h_D(v) = max over D of v . x for any alpha >= 1, from the contact sets of Eq. 2 alone (the
    convex hull of each for alpha < 2), by nested golden-section searches (each section's
    support is concave in N: the sections of a convex set): an independent check of the
    general path. G : (6, 8) normalised grasp matrix on physical (a, b, N, M); wg, v : (6,)."""
    total = -float(v @ wg)
    k, alpha, mu, n_max = cfg.torsion_k, cfg.torsion_alpha, cfg.mu, cfg.n_max
    for i in range(2):
        c = -G[:, 4 * i: 4 * i + 4].T @ v
        ct, cn, cm = math.hypot(c[0], c[1]), c[2], abs(c[3])
        if alpha < 2.0:  # the cone over the N = n_max section
            total += max(0.0, cn * n_max + _section_support(ct, cm, (mu * n_max) ** 2, k, alpha))
        else:
            total += _golden_max(lambda n: cn * n + _section_support(ct, cm, (mu * n) ** 2, k,
                                                                     alpha), 0.0, n_max)
    return total


def boundary_forces(cfg, rng, count):
    """``count`` random forces (count, 8) on the boundary of both contact sets of Eq. 2 (the
    friction limit taken, N uniform in [0, n_max]; for alpha < 2 on its hull, the cone over the
    N = n_max section)."""
    k, alpha, mu, n_max = cfg.torsion_k, cfg.torsion_alpha, cfg.mu, cfg.n_max
    out = np.zeros((count, 8))
    for row in out:
        for i in range(2):
            n = rng.uniform(0.0, n_max)
            level = n_max if alpha < 2.0 else n
            r = (mu * level) ** 2
            m = rng.uniform(-1.0, 1.0) * (r / k) ** (1.0 / alpha)
            t = math.sqrt(max(r - k * abs(m) ** alpha, 0.0))
            angle = rng.uniform(0.0, 2.0 * math.pi)
            force = np.array([t * math.cos(angle), t * math.sin(angle), level, m])
            row[4 * i: 4 * i + 4] = force * (n / level if alpha < 2.0 else 1.0)
    return out
