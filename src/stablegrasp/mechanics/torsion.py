"""Stability for a torsion exponent alpha other than 2 (the general path): one conic programme
per ray, solved by clarabel's interior point method.

In units where N <= 1 (the columns of G scaled by :func:`_scaled`) the contact set of Eq. 2 reads
a^2 + b^2 + |M|^alpha <= mu^2 N^2, 0 <= N <= 1. It is convex for alpha >= 2 but is not a cone, so
the closed-form cone machinery of :mod:`stablegrasp.mechanics.domain` does not apply. What is
computed, each contact set written with second-order cones and clarabel's power cones
K_pow(p) = {(x, y, z) : x^p y^(1-p) >= |z|, x, y >= 0}:

* alpha > 2: the integral of Eq. 1 over D itself: |(a, b, s)| <= mu N with (s, 1, M) in
  K_pow(2 / alpha), i.e. s >= |M|^(alpha/2);
* 1 <= alpha < 2: the contact set is not convex; the integral is taken over the convex hull of
  D, which is D built from the convex hull of each contact set: the cone over its N = 1
  cross-section, a^2 + b^2 + N^(2 - alpha) |M|^alpha <= mu^2 N^2 (each smaller cross-section lies
  inside the scaled N = 1 one, so this cone is the hull). Divided by N it is the perspective
  form s1 + s2 <= mu^2 N with s1 N >= a^2 + b^2 (a rotated second-order cone) and (s2, N, M) in
  K_pow(1 / alpha), i.e. s2 >= N (|M| / N)^alpha (at alpha = 1, s2 >= |M|).

Both are convex, so rho(u) = max{t : t u in D} is a convex programme (t, f (8,) and two
auxiliary unknowns per contact; six equalities t u + Gs f = Gs f0, written at unit scale,
:func:`_unit_scale`) and the interior point method ends at its optimum, with no start to choose
and no local stop. The gate is the programme sigma* = max sigma (sigma >= -1) with both
contacts' friction and N <= 1 constraints tightened by sigma: sigma* > CONE_GATE_TOL, the origin
is inside D and the rays start there (f0 = -Gs^+ w_g). Otherwise, with a weight to hold
(w_g != 0), S = 0: the origin is outside D or within CONE_GATE_TOL of leaving it, which the
alpha = 2 path, exact to 1e-9, tells apart: a pair that near its holding limit (S is
discontinuous there anyway), and, for weights under about 1e-5 kg, a pair that holds without
force closure, whose margin grows with the mass from 0 (it scores its full S at 0 kg). With no
weight (gravity off, or mass 0) f = 0 holds the origin, which is then on D's boundary: epsilon
is 0 and the rays start from ``domain.boundary_start``, as on the alpha = 2 path (a strictly
interior start, which the interior point method needs for the rays that leave D at once).
epsilon is the smallest rho over the direction set (an upper bound on the inradius, a few per
cent high at 2000 directions). At alpha = 2 the same programmes (the cone itself) take the rays
of the barrier method whose centring does not converge (:func:`ray_from`).
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp

from stablegrasp.mechanics.config import CONE_GATE_TOL, CONE_TOL, StabilityConfig
from stablegrasp.mechanics.domain import (SPHERE_AREA, boundary_start, direction_weights,
                                          pair_setup, radial_weight, solver_settings)

#: Unknowns: t (sigma in the gate), f = (a1, b1, N1, M1, a2, b2, N2, M2), two auxiliaries a contact.
_T, _F, _AUX, _N_UNKNOWNS = 0, 1, 9, 13
_ACCEPTED = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
_INFEASIBLE = (clarabel.SolverStatus.PrimalInfeasible, clarabel.SolverStatus.AlmostPrimalInfeasible)
_RETRIES = ({}, {"equilibrate_enable": False},
            {"equilibrate_enable": False, "max_step_fraction": 0.9})


class _Programme:
    """clarabel's max t subject to A x + s = b, s in the cones, built a cone at a time."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.b: list[float] = []
        self.cones: list = []

    def add(self, cone, *rows: tuple[dict[int, float], float]) -> None:
        """One cone over the slacks s = b - A x of ``rows``, each ({unknown: entry of A}, b)."""
        for entries, rhs in rows:
            row = np.zeros(_N_UNKNOWNS)
            for k, v in entries.items():
                row[k] = v
            self.rows.append(row)
            self.b.append(rhs)
        self.cones.append(cone)

    def matrices(self) -> tuple[sp.csc_matrix, np.ndarray]:
        return sp.csc_matrix(np.array(self.rows)), np.array(self.b)


def _scaled(G: np.ndarray, config: StabilityConfig) -> np.ndarray:
    """Columns scaled so that the set reads a^2 + b^2 + (h(N)) |M|^alpha <= mu^2 N^2, N <= 1."""
    m_scale = (config.n_max ** 2 / config.torsion_k) ** (1.0 / config.torsion_alpha)
    return G * np.tile([config.n_max, config.n_max, config.n_max, m_scale], 2)


def _contact_cones(programme: _Programme, mu: float, alpha: float, sigma: float) -> None:
    """Both contact sets, their friction and N <= 1 constraints tightened by ``sigma`` times the
    unknown t (1: the gate's margin; 0: the sets themselves)."""
    for i in range(2):
        a, b, n, m = (_F + 4 * i + k for k in range(4))
        s1, s2 = _AUX + 2 * i, _AUX + 2 * i + 1
        if alpha >= 2.0:  # |(a, b, w)| <= mu N - sigma t: w = M at 2 (the cone itself, for
            # domain's fallback), else w = s1 with (s1, 1, M) in K_pow(2 / alpha)
            programme.add(clarabel.NonnegativeConeT(1), ({n: 1.0, _T: sigma}, 1.0))
            programme.add(clarabel.SecondOrderConeT(4), ({n: -mu, _T: sigma}, 0.0),
                          ({a: -1.0}, 0.0), ({b: -1.0}, 0.0),
                          ({m if alpha == 2.0 else s1: -1.0}, 0.0))
            if alpha > 2.0:
                programme.add(clarabel.PowerConeT(2.0 / alpha), ({s1: -1.0}, 0.0), ({}, 1.0),
                              ({m: -1.0}, 0.0))
            continue
        # s1 + s2 <= mu^2 N - sigma t; s1 N >= a^2 + b^2; (s2, N, M) in K_pow(1 / alpha)
        programme.add(clarabel.NonnegativeConeT(2), ({n: 1.0, _T: sigma}, 1.0),
                      ({s1: 1.0, s2: 1.0, n: -mu * mu, _T: sigma}, 0.0))
        programme.add(clarabel.SecondOrderConeT(4), ({s1: -1.0, n: -1.0}, 0.0),
                      ({s1: -1.0, n: 1.0}, 0.0), ({a: -2.0}, 0.0), ({b: -2.0}, 0.0))
        if alpha == 1.0:  # K_pow(1) is degenerate for the interior point method: |M| <= s2
            programme.add(clarabel.SecondOrderConeT(2), ({s2: -1.0}, 0.0), ({m: -1.0}, 0.0))
        else:
            programme.add(clarabel.PowerConeT(1.0 / alpha), ({s2: -1.0}, 0.0), ({n: -1.0}, 0.0),
                          ({m: -1.0}, 0.0))


def _programme(Gn: np.ndarray, start: np.ndarray, mu: float, alpha: float, gate: bool):
    """(A, b, cones) of the gate (t is sigma) or of the rays from -w_g - Gs ``start`` (t's column
    of the six equalities holds the direction u, 1 here as a placeholder: A.data[:6], see
    :func:`_ray`). Gn is Gs over its largest entry (:func:`_unit_scale`)."""
    programme = _Programme()
    target = Gn @ start
    programme.add(clarabel.ZeroConeT(6), *(({**{_F + j: Gn[r, j] for j in range(8)},
                                             **({} if gate else {_T: 1.0})}, target[r])
                                           for r in range(6)))
    _contact_cones(programme, mu, alpha, 1.0 if gate else 0.0)
    if gate:  # sigma >= -1: only its sign counts, and bounded it stays well posed where no
        programme.add(clarabel.NonnegativeConeT(1), ({_T: -1.0}, 1.0))  # force has both N >= 0
    return (*programme.matrices(), programme.cones)


def _solve(A: sp.csc_matrix, b: np.ndarray, cones: list) -> float | None:
    """max t: t, or None where the programme is infeasible. Where clarabel ends with neither an
    optimum nor a certificate (now and then on a boundary pair's ray that leaves D at once:
    "insufficient progress"), it tries again without equilibration, then with shorter steps
    too (_RETRIES); a RuntimeError if none ends."""
    q = np.zeros(_N_UNKNOWNS)
    q[_T] = -1.0
    P = sp.csc_matrix((_N_UNKNOWNS, _N_UNKNOWNS))
    for retry in _RETRIES:
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False  # nothing to remove in these programmes
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = CONE_TOL
        for name, value in retry.items():
            setattr(settings, name, value)
        solution = clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
        if solution.status in _ACCEPTED:
            return float(solution.x[_T])
        if solution.status in _INFEASIBLE:
            return None
    raise RuntimeError(f"clarabel ended a stability programme with status {solution.status}")


def pair_stability_general(G: np.ndarray, wg: np.ndarray, config: StabilityConfig,
                           directions: np.ndarray) -> tuple[float, float, float]:
    """(S, epsilon, the smallest rho(u) over ``directions``) of one pair for any alpha >= 1
    (epsilon is that smallest rho, but 0 where the origin lies on the boundary of D).

    G : (6, 8) normalised grasp matrix on physical (a, b, N, M); wg : (6,) normalised weight;
    directions : (K, 6) unit vectors.
    """
    Gs = _scaled(G, config)
    full, _, _, f0 = pair_setup(Gs, wg, solver_settings())  # the rank test, f0 = -Gs^+ w_g
    if not full:
        return 0.0, 0.0, 0.0
    mu, alpha = config.mu, config.torsion_alpha
    Gn, scale = _unit_scale(Gs)
    sigma = _solve(*_programme(Gn, f0, mu, alpha, gate=True))
    interior = sigma is not None and sigma > CONE_GATE_TOL
    if not interior and np.any(wg):  # outside D, or within CONE_GATE_TOL of leaving it
        return 0.0, 0.0, 0.0
    start = f0 if interior else boundary_start(f0, np.zeros(2))[0]  # w_g = 0: f = 0 holds it
    A, b, cones = _programme(Gn, start, mu, alpha, gate=False)
    rho = scale * np.array([_ray(A, b, cones, u) for u in directions])
    phi = direction_weights(directions)
    terms = np.array([radial_weight(r, a) for r, a in zip(rho, phi)])
    rho_min = float(rho.min())
    return SPHERE_AREA * float(np.mean(terms)), rho_min if interior else 0.0, rho_min


def _unit_scale(Gs: np.ndarray) -> tuple[np.ndarray, float]:
    """Gs over its largest entry, and that entry: the programmes' equalities are written with the
    first, their t in its units (rho over the second). D's size follows n_max / f_ref, and the
    interior point method's tolerances are those of a programme of unit scale."""
    scale = float(np.max(np.abs(Gs)))
    return Gs / scale, scale


def _ray(A: sp.csc_matrix, b: np.ndarray, cones: list, u: np.ndarray) -> float:
    """rho along the unit direction u (6,) from the programme's start, over the programme's
    scale: the largest t >= 0 with start + t u in D (0 should the line miss D, which a start
    inside D rules out). A's first column is t's: its six entries, the rows of the equalities,
    take u."""
    A.data[:6] = u
    t = _solve(A, b, cones)
    return 0.0 if t is None else max(t, 0.0)


def ray_from(Gs: np.ndarray, start: np.ndarray, mu: float, alpha: float, u: np.ndarray) -> float:
    """rho(u) of one direction from the point -w_g - Gs ``start`` of D (``start`` (8,) a strictly
    feasible force) by the conic programme: the alpha = 2 barrier method's fallback where its
    centring does not converge (``domain.radial_steps``). Gs : (6, 8), scaled as :func:`_scaled`
    (at alpha = 2 as ``stability._scaled_columns``); u : (6,) unit."""
    Gn, scale = _unit_scale(Gs)
    return scale * _ray(*_programme(Gn, start, mu, alpha, gate=False), u)
