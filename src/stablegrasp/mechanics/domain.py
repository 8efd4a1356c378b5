"""The disturbance domain D of one pair (alpha = 2): its gate, radial function and support function.

With each contact's force scaled to the isotropic cone ``|(a, b, sqrt(k) M)| <= mu N, N <= n_max``
and divided by n_max, a pair is described by its scaled grasp matrix ``Gs`` (6 x 8, normalised
wrench coordinates) and the normalised weight ``w_g``. Every point of D is ``x = -Gs f - w_g``
with f = (a1, b1, N1, M1, a2, b2, N2, M2) feasible. Writing ``f = f0 + P s + Z w`` with ``P`` the
pseudo-inverse of ``Gs``, ``Z`` its 2-D null space and ``f0 = -P w_g`` leaves 2 (gate) or 3
(radial function) unknowns, solved by a log-barrier path-following Newton method on the
self-concordant barrier ``-log(s^2 - |q|^2) - log(1 - N)`` of each contact: exact to the
tolerances of :mod:`stablegrasp.mechanics.config` in about 27 Newton steps of a 3 x 3 system.

* gate: origin in D  <=>  the phase-I programme ``min sigma : |q_i| <= mu N_i + sigma,
  N_i <= 1 + sigma`` over w ends at or below zero; its solution is the start of every radial
  solve. Where the origin is on the boundary of D (sigma* = 0: gravity off, no force closure)
  the radial solves start from the origin moved towards an interior point by BOUNDARY_SHIFT
  (see ``stability._factor``), which moves rho by about that much.
* radial function: rho(u) = max{t : t u + w_g + Gs f = 0, f feasible}. A solve whose centring
  does not converge (from a start near D's boundary) is flagged, and ``stability._pair_terms``
  takes that ray from the conic programme of :mod:`stablegrasp.mechanics.torsion` instead.
* support function: h(v) = sum_i max(0, c_N + mu |(c_a, c_b, c_M)|) - v . w_g with c = -Gs_i^T v.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from stablegrasp.mechanics import config

#: |S^5|, the area of the unit sphere of R^6: S is it times the mean ray integral.
SPHERE_AREA = math.pi ** 3
#: Barrier degree: two second-order cones (2 each) and two linear bounds.
_NU = 6.0
# Positions in the settings array: numba freezes module globals into its cached machine code and
# does not notice when config.py changes, so the kernels take the tolerances as an argument.
_RANK, _GATE, _NEWTON, _LOOSE, _RTOL, _ATOL, _TAU0, _GROWTH, _MAXIT = range(9)


def solver_settings() -> np.ndarray:
    """The tolerances of :mod:`stablegrasp.mechanics.config` as the kernels' (9,) argument."""
    return np.array([config.RANK_RTOL, config.GATE_TOL, config.NEWTON_TOL, config.LOOSE_TOL,
                     config.RHO_RTOL, config.RHO_ATOL, config.TAU_START, config.BARRIER_GROWTH,
                     config.MAX_NEWTON], dtype=np.float64)


@njit(cache=True, fastmath=False, error_model="numpy")
def _centre(f0, F, gamma, obj, mu, z, tau, tol, work, max_it):
    """Newton's method on tau obj.z + barrier(f0 + F z) from a strictly feasible z (in place).

    f0 : (8,), F : (8, 3), gamma : (3,) the shift added to mu N and to 1 - N (phase I),
    obj : (3,), work : (4, 3) scratch. Damped steps 1 / (1 + lambda) keep z strictly feasible
    (self-concordance); stops when the Newton decrement squared is below tol. Returns the
    number of steps, or -1 when the Hessian stops being positive definite.
    """
    grad = work[0]
    ds = work[1]
    sg = work[2]
    dl = work[3]
    for it in range(max_it):
        h00 = h10 = h11 = h20 = h21 = h22 = 0.0
        for k in range(3):
            grad[k] = tau * obj[k]
        gz = gamma[0] * z[0] + gamma[1] * z[1] + gamma[2] * z[2]
        for i in range(2):
            r = 4 * i
            a = f0[r] + F[r, 0] * z[0] + F[r, 1] * z[1] + F[r, 2] * z[2]
            b = f0[r + 1] + F[r + 1, 0] * z[0] + F[r + 1, 1] * z[1] + F[r + 1, 2] * z[2]
            n = f0[r + 2] + F[r + 2, 0] * z[0] + F[r + 2, 1] * z[1] + F[r + 2, 2] * z[2]
            m = f0[r + 3] + F[r + 3, 0] * z[0] + F[r + 3, 1] * z[1] + F[r + 3, 2] * z[2]
            s = mu * n + gz
            inv_d = 1.0 / (s * s - a * a - b * b - m * m)
            inv_l = 1.0 / (1.0 - n + gz)
            for k in range(3):
                sg[k] = mu * F[r + 2, k] + gamma[k]
                ds[k] = 2.0 * inv_d * (s * sg[k] - a * F[r, k] - b * F[r + 1, k] - m * F[r + 3, k])
                dl[k] = inv_l * (gamma[k] - F[r + 2, k])
                grad[k] -= ds[k] + dl[k]
            c = 2.0 * inv_d
            h00 += ds[0] * ds[0] + dl[0] * dl[0] - c * (sg[0] * sg[0] - F[r, 0] * F[r, 0]
                                                        - F[r + 1, 0] * F[r + 1, 0]
                                                        - F[r + 3, 0] * F[r + 3, 0])
            h10 += ds[1] * ds[0] + dl[1] * dl[0] - c * (sg[1] * sg[0] - F[r, 1] * F[r, 0]
                                                        - F[r + 1, 1] * F[r + 1, 0]
                                                        - F[r + 3, 1] * F[r + 3, 0])
            h11 += ds[1] * ds[1] + dl[1] * dl[1] - c * (sg[1] * sg[1] - F[r, 1] * F[r, 1]
                                                        - F[r + 1, 1] * F[r + 1, 1]
                                                        - F[r + 3, 1] * F[r + 3, 1])
            h20 += ds[2] * ds[0] + dl[2] * dl[0] - c * (sg[2] * sg[0] - F[r, 2] * F[r, 0]
                                                        - F[r + 1, 2] * F[r + 1, 0]
                                                        - F[r + 3, 2] * F[r + 3, 0])
            h21 += ds[2] * ds[1] + dl[2] * dl[1] - c * (sg[2] * sg[1] - F[r, 2] * F[r, 1]
                                                        - F[r + 1, 2] * F[r + 1, 1]
                                                        - F[r + 3, 2] * F[r + 3, 1])
            h22 += ds[2] * ds[2] + dl[2] * dl[2] - c * (sg[2] * sg[2] - F[r, 2] * F[r, 2]
                                                        - F[r + 1, 2] * F[r + 1, 2]
                                                        - F[r + 3, 2] * F[r + 3, 2])
        # Cholesky of the 3 x 3 Hessian, then the Newton step and decrement.
        l00 = math.sqrt(h00)
        l10 = h10 / l00
        l20 = h20 / l00
        l11 = math.sqrt(h11 - l10 * l10)
        l21 = (h21 - l20 * l10) / l11
        l22 = math.sqrt(h22 - l20 * l20 - l21 * l21)
        y0 = -grad[0] / l00
        y1 = (-grad[1] - l10 * y0) / l11
        y2 = (-grad[2] - l20 * y0 - l21 * y1) / l22
        lam2 = y0 * y0 + y1 * y1 + y2 * y2
        dz2 = y2 / l22
        dz1 = (y1 - l21 * dz2) / l11
        dz0 = (y0 - l10 * dz1 - l20 * dz2) / l00
        if not lam2 < 1e300:
            return -1
        step = 1.0 if lam2 < 0.0625 else 1.0 / (1.0 + math.sqrt(lam2))
        z[0] += step * dz0
        z[1] += step * dz1
        z[2] += step * dz2
        if lam2 < tol:
            return it + 1
    return max_it


@njit(cache=True, fastmath=False, error_model="numpy")
def pair_setup(Gs, wg, settings):
    """Factor one pair: (full_rank, P (8, 6), Z (8, 2), f0 (8,)) from Gs (6, 8), w_g (6,)."""
    U, sv, Vt = np.linalg.svd(Gs)
    P = np.zeros((8, 6))
    Z = np.ascontiguousarray(Vt[6:8, :].T)
    if sv[5] < settings[_RANK] * sv[0]:
        return False, P, Z, np.zeros(8)
    for i in range(8):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += Vt[k, i] * U[j, k] / sv[k]
            P[i, j] = acc
    f0 = -(P @ wg)
    return True, P, Z, f0


#: Every N = 1/2, no tangential force, no torsion: strictly inside every contact set (any alpha).
INTERIOR_FORCE = np.tile([0.0, 0.0, 0.5, 0.0], 2)


def boundary_start(f0: np.ndarray, w0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the origin is on D's boundary, the start of the radial solves (f0 (8,) and w0 (2,)
    of ``f = f0 + Z w``): BOUNDARY_SHIFT of the way from f0 + Z w0 to INTERIOR_FORCE, strictly
    feasible; the rays are then measured from BOUNDARY_SHIFT x_c, x_c that force's point of D."""
    return (config.BOUNDARY_SHIFT * INTERIOR_FORCE + (1.0 - config.BOUNDARY_SHIFT) * f0,
            (1.0 - config.BOUNDARY_SHIFT) * w0)


@njit(cache=True, fastmath=False, error_model="numpy")
def gate(f0, Z, mu, settings):
    """Phase I: (status, margin, w (2,)). status 1: the origin is strictly inside D, w the
    start of every radial solve; 0: on its boundary (within GATE_TOL; gravity off without force
    closure is the usual case); -1: outside D. margin is the phase-I optimum sigma*.
    """
    F = np.zeros((8, 3))
    F[:, 0] = Z[:, 0]
    F[:, 1] = Z[:, 1]
    gamma = np.array([0.0, 0.0, 1.0])
    obj = np.array([0.0, 0.0, 1.0])
    sigma0 = 0.0
    for i in range(2):
        r = 4 * i
        q = math.sqrt(f0[r] ** 2 + f0[r + 1] ** 2 + f0[r + 3] ** 2)
        sigma0 = max(sigma0, q - mu * f0[r + 2], f0[r + 2] - 1.0, -mu * f0[r + 2])
    z = np.array([0.0, 0.0, sigma0 + 1.0])
    last = z.copy()
    work = np.empty((4, 3))
    gate_tol = settings[_GATE]
    max_it = int(settings[_MAXIT])
    tau = 1.0
    while True:
        if _centre(f0, F, gamma, obj, mu, z, tau, settings[_NEWTON], work, max_it) < 0:
            z[:] = last
            break
        gap = _NU / tau
        if z[2] < 0.0 and gap < 0.01 * -z[2]:
            return 1, z[2], z[:2].copy()
        if z[2] - gap > gate_tol or gap < gate_tol:
            break
        last[:] = z
        tau *= settings[_GROWTH]
    if z[2] < -gate_tol:
        return 1, z[2], z[:2].copy()
    if z[2] - _NU / tau <= gate_tol:
        return 0, z[2], z[:2].copy()
    return -1, z[2], z[:2].copy()


@njit(cache=True, fastmath=False, error_model="numpy")
def radial_steps(P, Z, f0, w0, mu, u, settings):
    """(rho(u), Newton steps, converged): rho = max{t : t u in D}, u (6,) unit, the origin inside D.

    Long-step path following: loose centring while the bound nu / tau is above the tolerance
    max(RHO_RTOL t, RHO_ATOL), one tight centring at the end (settings: solver_settings());
    rho is the midpoint of the final bracket [t, t + nu / tau]. A centring that takes all of its
    MAX_NEWTON steps or loses the Hessian's definiteness (seen from starts near D's boundary: a
    boundary pair's ``boundary_start``, the gate's point of a pair that barely holds) leaves rho
    short: converged is then False and rho the last centred t, a lower bound
    (``stability._pair_terms`` solves such a ray again).
    """
    F = np.empty((8, 3))
    for i in range(8):
        acc = 0.0
        for j in range(6):
            acc -= P[i, j] * u[j]
        F[i, 0] = acc
        F[i, 1] = Z[i, 0]
        F[i, 2] = Z[i, 1]
    gamma = np.zeros(3)
    obj = np.array([-1.0, 0.0, 0.0])
    z = np.array([0.0, w0[0], w0[1]])
    last = z.copy()
    work = np.empty((4, 3))
    max_it = int(settings[_MAXIT])
    tau = settings[_TAU0]
    steps = 0
    while True:
        n = _centre(f0, F, gamma, obj, mu, z, tau, settings[_LOOSE], work, max_it)
        if n < 0 or n >= max_it:
            return max(last[0], 0.0), steps, False
        steps += n
        if _NU / tau < max(settings[_RTOL] * z[0], settings[_ATOL]):
            n = _centre(f0, F, gamma, obj, mu, z, tau, settings[_NEWTON], work, max_it)
            if n < 0 or n >= max_it:
                return max(last[0], 0.0), steps, False
            return max(z[0] + 0.5 * _NU / tau, 0.0), steps + n, True
        last[:] = z
        tau *= settings[_GROWTH]


@njit(cache=True, fastmath=False, error_model="numpy")
def radial_weight(rho, a):
    """The ray integral of Eq. 1: a^-6 Gamma(7) P(7, a rho) (0 for rho <= 0)."""
    x = a * rho
    if x <= 0.0:
        return 0.0
    if x < 3.0:
        term = math.exp(-x)
        for n in range(1, 8):
            term *= x / n
        total = term
        n = 8
        while term > 1e-17 * total:
            term *= x / n
            total += term
            n += 1
        p = total
    else:
        term = 1.0
        total = 1.0
        for n in range(1, 7):
            term *= x / n
            total += term
        p = 1.0 - math.exp(-x) * total
    return 720.0 * p / a ** 6


@njit(cache=True, fastmath=False, error_model="numpy")
def direction_weights(directions):
    """phi(u) = |u_F| + |u_M| of each unit direction: (K,) from (K, 6)."""
    out = np.empty(directions.shape[0])
    for k in range(directions.shape[0]):
        u = directions[k]
        out[k] = (math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
                  + math.sqrt(u[3] ** 2 + u[4] ** 2 + u[5] ** 2))
    return out


@njit(cache=True, fastmath=False, error_model="numpy")
def radial_sum(P, Z, f0, w0, mu, directions, phi, start, stop, settings):
    """Sum of radial_weight over directions[start:stop], the smallest rho and its index, and the
    indices of the directions whose solve did not converge (radial_steps; left out of both)."""
    total = 0.0
    rho_min = np.inf
    k_min = start
    failed = np.empty(stop - start, dtype=np.int64)
    n_failed = 0
    for k in range(start, stop):
        rho, _, converged = radial_steps(P, Z, f0, w0, mu, directions[k], settings)
        if not converged:
            failed[n_failed] = k
            n_failed += 1
            continue
        total += radial_weight(rho, phi[k])
        if rho < rho_min:
            rho_min = rho
            k_min = k
    return total, rho_min, k_min, failed[:n_failed]


@njit(cache=True, fastmath=False, error_model="numpy")
def support(Gs, wg, mu, v):
    """h_D(v) = max over D of v . x: (6,) direction v, not necessarily unit."""
    total = 0.0
    for row in range(6):
        total -= v[row] * wg[row]
    for i in range(2):
        ca = cb = cn = cm = 0.0
        for row in range(6):
            ca -= Gs[row, 4 * i] * v[row]
            cb -= Gs[row, 4 * i + 1] * v[row]
            cn -= Gs[row, 4 * i + 2] * v[row]
            cm -= Gs[row, 4 * i + 3] * v[row]
        total += max(0.0, cn + mu * math.sqrt(ca * ca + cb * cb + cm * cm))
    return total


@njit(cache=True, fastmath=False, error_model="numpy")
def _sphere_h(Gs, wg, mu, v):
    """h(v / |v|) = h(v) / |v| (h is positively homogeneous)."""
    return support(Gs, wg, mu, v) / math.sqrt(np.sum(v * v))


@njit(cache=True, fastmath=False, error_model="numpy")
def _pattern_search(Gs, wg, mu, v, best, pattern, steps, min_step):
    """Minimise h(v / |v|) from v (6,, unit, in place) with the moves of pattern (m, 6),
    halving the step (from 0.1) after each round without progress, down to min_step."""
    delta = 0.1
    trial = np.empty(6)
    for _ in range(steps):
        improved = False
        for p in range(pattern.shape[0]):
            for k in range(6):
                trial[k] = v[k] + delta * pattern[p, k]
            h = _sphere_h(Gs, wg, mu, trial)
            if h < best:
                best = h
                nv = math.sqrt(np.sum(trial * trial))
                for k in range(6):
                    v[k] = trial[k] / nv
                improved = True
        if not improved:
            delta *= 0.5
            if delta < min_step:
                break
    return best


@njit(cache=True, fastmath=False, error_model="numpy")
def inradius(Gs, wg, mu, directions, u_rho, upper, pattern, steps, starts, min_step):
    """Ferrari-Canny epsilon: min over unit v of h(v), by pattern search on the sphere.

    Starts from u_rho (the direction of the smallest rho) and the ``starts`` directions of
    the set with the smallest h; upper (the smallest rho) bounds the answer.
    """
    K = directions.shape[0]
    hs = np.empty(K)
    for k in range(K):
        hs[k] = support(Gs, wg, mu, directions[k])
    order = np.argsort(hs) if starts > 1 else np.array([np.argmin(hs)])
    best = upper
    v = np.empty(6)
    for s in range(min(starts, K) + 1):
        if s == 0:
            v[:] = u_rho
        else:
            v[:] = directions[order[s - 1]]
        h = _pattern_search(Gs, wg, mu, v, _sphere_h(Gs, wg, mu, v), pattern, steps, min_step)
        best = min(best, h)
    return best
