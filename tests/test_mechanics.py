"""The stability model against a slow, independent conic-programming reference, and its laws."""

from __future__ import annotations

import dataclasses
import math
import zlib

import numpy as np
import pytest
from helpers_mechanics import (boundary_forces, reference_grasp_matrix, reference_pair,
                               reference_rho, reference_support_general, shape_cloud)

from stablegrasp.mechanics import (StabilityConfig, direction_set, force_closure,
                                   literal_pair_stability, object_labels, object_stability,
                                   pair_labels, pair_stability, wrench_capacity)
from stablegrasp.shapes import KINDS

CFG = StabilityConfig()
DIRS = direction_set(2000)[:64]
REL_TOL = 5e-3  # the 0.5 %


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-12)


def _pairs_of(kind: str, rng: np.random.Generator, holding: int, failing: int, cfg=CFG):
    """Random pairs of one shape: `holding` with S > 0 and `failing` with S = 0."""
    p, n, c, m = shape_cloud(kind, rng, 40)
    radius = float(np.max(np.linalg.norm(p - c, axis=1)))
    found = {True: [], False: []}
    for _ in range(2000):
        i, j = rng.choice(len(p), 2, replace=False)
        S = pair_stability(p[i], n[i], p[j], n[j], center=c, mass=m, config=cfg,
                           directions=DIRS[:4], radius=radius)
        bucket = found[S > 0]
        if len(bucket) < (holding if S > 0 else failing):
            bucket.append((p[i], n[i], p[j], n[j]))
        if len(found[True]) >= holding and len(found[False]) >= failing:
            break
    return found[True] + found[False], c, m, radius


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_fast_path_matches_reference_on_every_shape(kind):
    rng = np.random.default_rng(zlib.crc32(kind.encode()))  # hash() of a str varies per process
    pairs, c, m, radius = _pairs_of(kind, rng, holding=3, failing=1)
    assert len(pairs) == 4
    for pair in pairs:
        fast = pair_stability(*pair, center=c, mass=m, config=CFG, directions=DIRS, radius=radius)
        ref = reference_pair(*pair, center=c, mass=m, cfg=CFG, directions=DIRS, radius=radius)
        assert (fast == 0.0) == (ref == 0.0)
        assert _rel(fast, ref) < REL_TOL if ref > 0 else fast == 0.0


@pytest.mark.slow
def test_gravity_off_matches_reference():
    cfg = dataclasses.replace(CFG, gravity=False, torque_length=0.04)
    rng = np.random.default_rng(3)
    for kind in ("cylinder", "two_hemispheres"):
        pairs, c, m, _ = _pairs_of(kind, rng, holding=2, failing=0, cfg=cfg)
        for pair in pairs:
            fast = pair_stability(*pair, center=c, mass=m, config=cfg, directions=DIRS)
            ref = reference_pair(*pair, center=c, mass=m, cfg=cfg, directions=DIRS)
            assert fast > 0 and _rel(fast, ref) < REL_TOL


def _antipodal(width: float, tilt: float = 0.0, offset: float = 0.0, z: float = 0.05):
    """Two contacts on opposite faces x = +-width/2 of a box centred at (0, 0, z)."""
    p1 = np.array([width / 2, offset, z])
    p2 = np.array([-width / 2, 0.0, z])
    o1 = np.array([math.cos(tilt), math.sin(tilt), 0.0])
    return p1, o1, p2, np.array([-1.0, 0.0, 0.0])


@pytest.mark.parametrize("case", ["cone_edge", "tilted", "near_flat_gravity_off", "heavy_edge"])
def test_near_degenerate_pairs_match_reference(case):
    c = np.array([0.0, 0.0, 0.05])
    cfg, mass = CFG, 0.2
    if case == "cone_edge":  # contact line just inside both friction cones
        pair = _antipodal(0.04, offset=0.04 * 0.495)
    elif case == "tilted":
        pair = _antipodal(0.04, tilt=1e-3)
    elif case == "near_flat_gravity_off":  # two fingers on one face, one normal tilted by 1e-3
        cfg = dataclasses.replace(CFG, gravity=False)
        pair = (np.array([0.02, 0.01, 0.05]), np.array([1.0, 1e-3, 0.0]),
                np.array([0.02, -0.01, 0.05]), np.array([1.0, 0.0, 0.0]))
    else:  # close to the heaviest object the pinch can hold
        pair, mass = _antipodal(0.04), 1.9
    fast = pair_stability(*pair, center=c, mass=mass, config=cfg, directions=DIRS)
    ref = reference_pair(*pair, center=c, mass=mass, cfg=cfg, directions=DIRS)
    assert fast > 0
    assert _rel(fast, ref) < REL_TOL


def test_radial_function_matches_reference_direction_by_direction():
    from stablegrasp.mechanics import domain
    from stablegrasp.mechanics.stability import SETTINGS, _factor, _scaled_columns

    p1, o1, p2, o2 = _antipodal(0.05, tilt=0.1)
    c = np.array([0.01, 0.0, 0.045])
    G = reference_grasp_matrix([p1, p2], [o1, o2], c, CFG.f_ref, 0.05)
    wg = np.array([0, 0, -0.3 * CFG.g / CFG.f_ref, 0, 0, 0])
    pair = _factor(G * np.tile(_scaled_columns(CFG), 2), wg, CFG.mu)
    for u in DIRS[:20]:
        fast, _, converged = domain.radial_steps(pair.P, pair.Z, pair.f0, pair.w0, CFG.mu, u,
                                                 SETTINGS)
        assert converged
        assert fast == pytest.approx(reference_rho(G, wg, CFG, u), rel=1e-5, abs=1e-7)


def test_cannot_hold_is_zero():
    c = np.array([0.0, 0.0, 0.05])
    # side faces meeting at an edge
    S = pair_stability([0.02, 0.0, 0.05], [1, 0, 0], [0.0, 0.02, 0.05], [0, 1, 0],
                       center=c, mass=0.1, config=CFG)
    assert S == 0.0
    # a pinch misaligned beyond the friction cones
    assert pair_stability(*_antipodal(0.04, offset=0.04), center=c, mass=0.1, config=CFG) == 0.0
    # too heavy for the fingers
    assert pair_stability(*_antipodal(0.04), center=c, mass=5.0, config=CFG) == 0.0


def test_rank_deficient_is_exactly_zero():
    cfg = dataclasses.replace(CFG, gravity=False)
    c = np.array([0.0, 0.0, 0.05])
    one_face = ([0.02, 0.01, 0.05], [1, 0, 0], [0.02, -0.01, 0.05], [1, 0, 0])
    assert pair_stability(*one_face, center=c, mass=0.1, config=cfg) == 0.0
    same_point = ([0.02, 0.0, 0.05], [1, 0, 0], [0.02, 0.0, 0.05], [-1, 0, 0])
    assert pair_stability(*same_point, center=c, mass=0.1, config=cfg) == 0.0
    assert reference_pair(*one_face, center=c, mass=0.1, cfg=cfg, directions=DIRS) == 0.0


@pytest.mark.parametrize("alpha, gravity", [(2.0, True), (3.0, True), (1.5, True), (2.0, False)])
def test_a_torque_length_of_zero_is_no_grasp_not_a_division_by_zero(alpha, gravity):
    """helper-36: coincident contacts under grasp_span (l = 0) were a ZeroDivisionError, and one
    repeated keypoint stopped the labelling of its whole object."""
    cfg = StabilityConfig(torque_length="grasp_span", torsion_alpha=alpha, n_directions=16,
                          gravity=gravity)
    c = np.zeros(3)
    same_point = ([0.02, 0.0, 0.0], [1, 0, 0], [0.02, 0.0, 0.0], [-1, 0, 0])
    assert pair_labels(*same_point, center=c, mass=0.05, config=cfg) == (0.0, 0.0, False)
    subnormal = ([1e-310, 0.0, 0.0], [1, 0, 0], [0.0, 0.0, 0.0], [-1, 0, 0])  # had overflowed
    assert pair_stability(*subnormal, center=c, mass=0.05, config=cfg) == 0.0
    assert literal_pair_stability(*same_point, center=c, mass=0.05, config=cfg) == 0.0
    assert wrench_capacity(*same_point, [0, 0, 0, 1, 0, 0], center=c, mass=0.05, config=cfg) == 0.0
    points = np.array([[0.02, 0, 0], [-0.02, 0, 0], [0, 0.02, 0], [0.02, 0, 0]])
    S = object_labels(points, points / 0.02, center=c, mass=0.05, config=cfg).S
    # the general path's solves agree to clarabel's tolerance (mechanics.config.CONE_TOL)
    assert S[0, 3] == 0.0 and S[0, 1] == pytest.approx(S[3, 1], rel=1e-7) and S[0, 1] > 0
    at_centre = np.zeros((3, 3))  # object_radius 0: every pair coincides
    labels = object_labels(at_centre, np.eye(3), center=c, mass=0.05,
                           config=dataclasses.replace(cfg, torque_length="object_radius"))
    assert not labels.S.any()


@pytest.mark.parametrize("radius", [0.0, -0.04, float("nan"), math.inf, True, "4 cm", 1e-309,
                                    np.complex128(0.04 + 1j), [0.04]])
def test_a_given_radius_must_be_a_length(radius):
    """helper-36: 0 was a ZeroDivisionError, NaN and 1e-309 a LinAlgError, a negative radius was
    taken."""
    with pytest.raises(ValueError, match=r"radius must be a number of at least 1e-06 m, got"):
        pair_stability(*_antipodal(0.04), center=np.array([0.0, 0.0, 0.05]), mass=0.1,
                       config=CFG, radius=radius)


def test_a_given_radius_may_be_any_real_numpy_number():
    c = np.array([0.0, 0.0, 0.05])
    S = pair_stability(*_antipodal(0.04), center=c, mass=0.1, config=CFG, radius=0.04)
    for radius in (np.float32(0.04), np.array(0.04), np.float64(0.04)):
        assert pair_stability(*_antipodal(0.04), center=c, mass=0.1, config=CFG,
                              radius=radius) == pytest.approx(S, rel=1e-6)


def test_a_normal_too_long_to_square_is_its_direction():
    """helper-36: a normal of length 1e200 overflowed to a LinAlgError."""
    c = np.array([0.0, 0.0, 0.05])
    p1, o1, p2, o2 = _antipodal(0.04)
    S = pair_stability(p1, o1, p2, o2, center=c, mass=0.1, config=CFG)
    assert pair_stability(p1, np.asarray(o1) * 1e200, p2, o2, center=c, mass=0.1,
                          config=CFG) == pytest.approx(S, rel=1e-12)


def test_symmetry_of_pair_and_object():
    rng = np.random.default_rng(5)
    p, n, c, m = shape_cloud("rectangular_prism", rng, 14)
    S = object_stability(p, n, center=c, mass=m, config=CFG)
    assert S.shape == (14, 14)
    np.testing.assert_array_equal(S, S.T)
    assert np.all(np.diag(S) == 0) and S.max() > 0
    p1, o1, p2, o2 = _antipodal(0.05, tilt=0.05, offset=0.003)
    kw = dict(center=[0.0, 0.0, 0.05], mass=0.2, config=CFG, directions=DIRS)
    assert pair_stability(p1, o1, p2, o2, **kw) == pytest.approx(
        pair_stability(p2, o2, p1, o1, **kw), rel=1e-9)


def test_object_top_pairs_are_exact_on_the_full_set():
    rng = np.random.default_rng(8)
    p, n, c, m = shape_cloud("cylinder", rng, 24)
    cfg = dataclasses.replace(CFG, n_directions=512)
    labels = object_labels(p, n, center=c, mass=m, config=cfg)
    i, j = labels.best_pair
    assert labels.refined[i, j]
    radius = float(np.max(np.linalg.norm(p - c, axis=1)))
    top = np.argsort(-labels.S[np.triu_indices(24, 1)])[:5]
    iu, ju = np.triu_indices(24, 1)
    for k in top:
        a, b = iu[k], ju[k]
        assert labels.refined[a, b]
        exact = pair_stability(p[a], n[a], p[b], n[b], center=c, mass=m, config=cfg,
                               radius=radius)
        assert labels.S[a, b] == pytest.approx(exact, rel=1e-9)
    holding = labels.S > 0
    assert np.all(labels.epsilon[holding] > 0) and np.all(labels.epsilon[~holding] == 0)


def test_force_closure_flag():
    mu = CFG.mu
    p1, o1, p2, o2 = _antipodal(0.04)
    assert force_closure(p1, o1, p2, o2, mu)
    assert not force_closure(*_antipodal(0.04, offset=0.03), mu)  # 37 degrees off the normals
    assert force_closure(*_antipodal(0.04, offset=0.015), mu)  # 20.6 degrees, inside the cone
    assert not force_closure(p1, -o1, p2, -o2, mu)  # inward normals given as outward
    cfg = dataclasses.replace(CFG, gravity=False)
    _, _, fc = pair_labels(p1, o1, p2, o2, center=[0, 0, 0.05], mass=0.1, config=cfg)
    assert fc


def _support(G, wg, cfg, v):
    """The support function of D at unit rows v (m, 6), from the physical grasp matrix."""
    total = -v @ wg
    for i in range(2):
        c = -v @ G[:, 4 * i: 4 * i + 4]
        tang = np.sqrt(c[:, 0] ** 2 + c[:, 1] ** 2 + c[:, 3] ** 2 / cfg.torsion_k)
        total += cfg.n_max * np.maximum(0.0, c[:, 2] + cfg.mu * tang)
    return total


def _support_brute(G, wg, cfg, count, rng):
    """min over unit v of the support function of D: random search, then Nelder-Mead from the
    four best (an upper bound on epsilon that is close to it)."""
    from scipy.optimize import minimize

    v = rng.normal(size=(count, 6))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    h = _support(G, wg, cfg, v)
    best = h.min()
    for start in v[np.argsort(h)[:4]]:
        res = minimize(lambda x: _support(G, wg, cfg, (x / np.linalg.norm(x))[None])[0], start,
                       method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12,
                                                      "maxiter": 6000, "maxfev": 6000})
        best = min(best, res.fun)
    return best


def test_epsilon_against_brute_force():
    rng = np.random.default_rng(11)
    c = np.array([0.0, 0.0, 0.05])
    for pair in (_antipodal(0.04), _antipodal(0.05, tilt=0.2, offset=0.004)):
        _, eps, _ = pair_labels(*pair, center=c, mass=0.2, config=CFG, radius=0.05)
        G = reference_grasp_matrix([pair[0], pair[2]], [pair[1], pair[3]], c, CFG.f_ref, 0.05)
        wg = np.array([0, 0, -0.2 * CFG.g / CFG.f_ref, 0, 0, 0])
        brute = _support_brute(G, wg, CFG, 100_000, rng)
        assert 0 < eps <= brute * (1 + 1e-4)
        # the ball of radius epsilon lies inside D
        for u in DIRS[:10]:
            assert reference_rho(G, wg, CFG, u) >= eps * (1 - 1e-6)


def test_S_grows_with_span_under_fixed_torque_length():
    cfg = dataclasses.replace(CFG, torque_length=0.05)
    values = [pair_stability(*_antipodal(w), center=[0.0, 0.0, 0.05], mass=0.2, config=cfg)
              for w in (0.02, 0.035, 0.05, 0.065, 0.08)]
    assert all(b > a for a, b in zip(values, values[1:]))


def test_a_ray_whose_centring_does_not_converge_is_solved_again():
    """Two of sphere_040's sampled keypoints (the pipeline's own data, gravity on), a pair that
    barely holds (epsilon 3.7e-4): from its gate's start, near D's boundary, the barrier
    method's centring ran out of Newton steps on one ray of 128 and stopped short, S 24.53
    where the reference gives 33.437 (session 44; 126 of the pipeline's 1 200 labels files
    moved). Such a ray is now the conic programme's."""
    p1, o1 = [0.0002775015018414706, -0.001362661481834948, 6.27439803793095e-05], [
        0.018590709194540977, -0.0847955122590065, -0.9962249398231506]
    p2, o2 = [-0.015088929794728756, 0.0126663688570261, 0.025116046890616417], [
        -0.727041482925415, 0.641937792301178, 0.24357041716575623]
    kw = dict(center=[0.0, 0.0, 0.02029674059431316], mass=0.024463923030148976,
              directions=direction_set(2000)[:128], radius=0.020294187220755384)
    S = pair_stability(p1, o1, p2, o2, config=CFG, **kw)
    assert S == pytest.approx(reference_pair(p1, o1, p2, o2, cfg=CFG, **kw), rel=1e-6)


def test_a_boundary_pair_whose_domain_is_a_needle_keeps_its_ray():
    """Gravity off, normals 122 degrees apart (no force closure): the origin is on D's boundary
    and D is thin there; one of 200 directions runs 3.6 into it (helper-41). From the boundary
    start the barrier method lost its Hessian's definiteness in its fourth centring and gave
    S = 8e-26; the conic programme takes that ray (the reference, from the origin itself, 1.7e-5
    apart)."""
    pair = ([-0.028057830420655478, 0.010618764150584563, 0.0707771985988327],
            [-0.9352610140218494, 0.35395880501948546, 0.0],
            [0.02377391782669913, 0.018297563530955626, 0.05345259528271762],
            [0.7924639275566377, 0.6099187843651875, 0.0])
    cfg = dataclasses.replace(CFG, gravity=False)
    kw = dict(center=[0.0, 0.0, 0.04], mass=0.15833626974092554,
              directions=direction_set(2000)[:200])
    S, eps, closure = pair_labels(*pair, config=cfg, **kw)
    assert eps == 0.0 and not closure
    assert S == pytest.approx(reference_pair(*pair, cfg=cfg, **kw), rel=1e-4)


def test_explicit_directions_give_pi_cubed_times_the_mean():
    pair = _antipodal(0.04)
    kw = dict(center=[0.0, 0.0, 0.05], mass=0.1, config=CFG)
    whole = pair_stability(*pair, **kw, directions=DIRS[:8])
    parts = [pair_stability(*pair, **kw, directions=DIRS[k: k + 1]) for k in range(8)]
    assert whole == pytest.approx(np.mean(parts), rel=1e-12)
    assert 0 < max(parts) <= math.pi ** 3 * 720


@pytest.mark.slow
def test_other_torsion_exponents():
    pair = _antipodal(0.05, tilt=0.05, offset=0.002)
    kw = dict(center=[0.0, 0.0, 0.05], mass=0.2, directions=DIRS[:32])
    base = pair_stability(*pair, config=CFG, **kw)
    near = pair_stability(*pair, config=dataclasses.replace(CFG, torsion_alpha=2.0 + 1e-6), **kw)
    assert near == pytest.approx(base, rel=REL_TOL)
    for alpha in (1.5, 3.0):
        S = pair_stability(*pair, config=dataclasses.replace(CFG, torsion_alpha=alpha), **kw)
        assert S > 0


def test_the_general_path_measures_an_origin_on_the_boundary_as_alpha_2_does():
    """Gravity off, fingers on two faces that meet at an edge: f = 0 puts the origin on D's
    boundary, with no force closure. Just off alpha = 2 the general path gives alpha = 2's S
    and epsilon 0 (it had given S = 0), and at alpha = 3 a larger S (looser torsion)."""
    edge = ([0.02, 0.0, 0.0], [1, 0, 0], [0.0, 0.02, 0.0], [0, 1, 0])
    cfg = dataclasses.replace(CFG, gravity=False)
    kw = dict(center=np.zeros(3), mass=0.1, directions=DIRS[:8])
    S, eps, closure = pair_labels(*edge, config=cfg, **kw)
    assert S > 0 and eps == 0.0 and not closure
    near = pair_labels(*edge, config=dataclasses.replace(cfg, torsion_alpha=2.0 + 1e-9), **kw)
    assert near[0] == pytest.approx(S, rel=1e-6) and near[1] == 0.0
    assert pair_stability(*edge, config=dataclasses.replace(cfg, torsion_alpha=3.0), **kw) > S


def test_the_general_path_finds_a_pure_squeeze_inside_d():
    """A centred pinch with gravity off (or no mass) is a pure squeeze, at the kink of the
    friction cone's square root, where the SLSQP of sessions up to 43 found no interior point
    (at alpha = 1.5: S = 0 at 1e-6 kg, 0 or a boundary pair's S at 0 kg) and, once found, rays
    that stopped at once (epsilon 0 on 2000 directions). On every direction of the set epsilon
    is now positive, and the squeeze's S is a light object's."""
    pinch = ([0.02, 0.0, 0.0], [1, 0, 0], [-0.02, 0.0, 0.0], [-1, 0, 0])
    cfg = dataclasses.replace(CFG, torsion_alpha=1.5)
    kw = dict(center=np.zeros(3), directions=direction_set(2000))
    off = pair_labels(*pinch, mass=0.1, config=dataclasses.replace(cfg, gravity=False), **kw)
    light = pair_labels(*pinch, mass=1e-6, config=cfg, **kw)
    assert off[0] > 0 and off[1] > 0.5 and off[2]
    assert light[0] == pytest.approx(off[0], rel=1e-5) and light[1] == pytest.approx(off[1], rel=1e-5)


@pytest.mark.parametrize("alpha", [1.5, 3.0, 2.0 + 1e-9])
def test_the_general_path_drops_a_pair_just_past_its_holding_limit(alpha):
    """A centred pinch holds up to m = 2 mu N_max / g. A millionth over it the origin is outside
    D: S = 0, as at alpha = 2, where a band of +-1e-6 about the gate's zero had taken it for a
    boundary pair (here S of 1e-47; elsewhere full S, or clarabel's errors; helper-41). Well
    inside, S > 0."""
    pinch = ([0.02, 0.0, 0.0], [1, 0, 0], [-0.02, 0.0, 0.0], [-1, 0, 0])
    cfg = dataclasses.replace(CFG, torsion_alpha=alpha)
    limit = 2 * cfg.mu * cfg.n_max / cfg.g
    kw = dict(center=np.zeros(3), config=cfg, directions=DIRS[:16])
    assert pair_labels(*pinch, mass=limit * (1 + 1e-6), **kw) == (0.0, 0.0, True)
    assert pair_stability(*pinch, mass=limit * (1 - 1e-3), **kw) > 0


def test_the_general_path_solves_in_units_far_from_the_defaults():
    """f_ref = 0.01 N and n_max = 1000 N make D some 10^5 times larger in its normalised units;
    with gravity off, clarabel had ended half of 36 pairs' programmes without an answer at
    alpha = 1.5 (a RuntimeError that stops a whole object's labels; helper-41). The
    programmes' equalities are now written at unit scale. This checks that every pair ends;
    the values are checked at the defaults by the tests above."""
    rng = np.random.default_rng(11)
    cfg = StabilityConfig(f_ref=0.01, n_max=1000.0, torsion_alpha=1.5, gravity=False)
    for kind in KINDS * 6:
        p, n, c, m = shape_cloud(kind, rng, 40)
        i, j = rng.choice(40, 2, replace=False)
        assert pair_stability(p[i], n[i], p[j], n[j], center=c, mass=m, config=cfg,
                              directions=DIRS[:32]) >= 0.0


@pytest.mark.parametrize("alpha", [1.5, 1.9, 3.0])
def test_every_point_of_the_general_domain_lies_within_its_rays(alpha):
    """Forces on the boundary of both contact sets (their hull below alpha = 2) make points x of
    D, so rho(x / |x|) >= |x|: the capacity against x is at least 1. A local solve that stops
    short inside D (a ray 35 % short at alpha = 1.9 in session 42) fails this."""
    pinch, c, mass, length, G, wg = _tilted_pinch_domain()
    cfg = dataclasses.replace(CFG, torsion_alpha=alpha)
    points = -wg - boundary_forces(cfg, np.random.default_rng(0), 100) @ G.T
    scale = np.array([1, 1, 1, length, length, length]) * cfg.f_ref
    capacity = [wrench_capacity(*pinch, x * scale, center=c, mass=mass, config=cfg) for x in points]
    assert min(capacity) >= 1.0 - 1e-7


@pytest.mark.slow
@pytest.mark.parametrize("alpha, count", [(1.5, 2), (1.9, 2), (3.0, 1)])
def test_the_general_rays_meet_the_support_function_bound(alpha, count):
    """Weak duality: rho(u) <= h_D(v) / (v . u) for every v with v . u > 0, h_D from the contact
    sets alone (an independent computation); minimised over v it meets rho (strong duality), so
    each ray is the global optimum, neither past D nor short of it."""
    from scipy.optimize import minimize

    pinch, c, mass, length, G, wg = _tilted_pinch_domain()
    cfg = dataclasses.replace(CFG, torsion_alpha=alpha)
    scale = np.array([1, 1, 1, length, length, length]) * cfg.f_ref
    for u in DIRS[:count]:
        rho = wrench_capacity(*pinch, u * scale, center=c, mass=mass, config=cfg)
        plane = np.linalg.svd(u[None, :])[2][1:].T  # v = u + plane y: v . u = 1
        bounds = []

        def bound(y):
            bounds.append(reference_support_general(G, wg, cfg, u + plane @ y))
            return bounds[-1]

        y, last = np.zeros(5), math.inf
        for _ in range(4):  # restarted while it gains: the simplex stalls at the kinks of h_D
            found = minimize(bound, y, method="Nelder-Mead",
                             options={"xatol": 1e-10, "fatol": 1e-12, "maxfev": 3000})
            if found.fun > last * (1.0 - 1e-9):
                break
            y, last = found.x, found.fun
        assert min(bounds) >= rho * (1.0 - 1e-7)
        assert min(bounds) == pytest.approx(rho, rel=1e-4)


def _tilted_pinch_domain():
    """A tilted, off-centre pinch of a 0.1 kg object: the pair, centre, mass, object radius and
    the reference normalised grasp matrix (6, 8) and weight (6,) of its domain."""
    pinch = ([0.02, 0.001, 0.003], [1, 0.05, 0], [-0.02, 0.0, 0.0], [-1, 0, 0.02])
    c, mass = np.zeros(3), 0.1
    length = max(np.linalg.norm(pinch[0]), np.linalg.norm(pinch[2]))
    G = reference_grasp_matrix([pinch[0], pinch[2]], [pinch[1], pinch[3]], c, CFG.f_ref, length)
    wg = np.array([0.0, 0.0, -mass * CFG.g / CFG.f_ref, 0.0, 0.0, 0.0])
    return pinch, c, mass, length, G, wg


@pytest.mark.parametrize("alpha", [1.999, 2.001])
def test_the_general_path_takes_no_ray_past_the_contact_sets(alpha):
    """Just off alpha = 2 every ray of the general path is alpha = 2's within 0.3 %: on the
    eighth of these directions SLSQP had stopped outside the contact sets, 28 % too far."""
    pinch = ([0.02, 0.001, 0.003], [1, 0.05, 0], [-0.02, 0.0, 0.0], [-1, 0, 0.02])
    c, mass = np.zeros(3), 0.1
    length = max(np.linalg.norm(pinch[0]), np.linalg.norm(pinch[2]))  # the object radius
    physical = DIRS[:16] * np.array([1, 1, 1, length, length, length]) * CFG.f_ref
    cfg = dataclasses.replace(CFG, torsion_alpha=alpha)
    exact = [wrench_capacity(*pinch, w, center=c, mass=mass, config=CFG) for w in physical]
    general = [wrench_capacity(*pinch, w, center=c, mass=mass, config=cfg) for w in physical]
    assert general == pytest.approx(exact, rel=3e-3)


def test_literal_method_baseline():
    c = [0.0, 0.0, 0.05]
    good = literal_pair_stability(*_antipodal(0.04), center=c, mass=0.1, config=CFG)
    assert good > 0
    assert good == literal_pair_stability(*_antipodal(0.04), center=c, mass=0.1, config=CFG)
    cfg = dataclasses.replace(CFG, gravity=False)
    one_face = ([0.02, 0.01, 0.05], [1, 0, 0], [0.02, -0.01, 0.05], [1, 0, 0])
    assert literal_pair_stability(*one_face, center=c, mass=0.1, config=cfg) == 0.0


def test_config_is_checked_by_the_params_rules():
    """Every field has its rule in params.RULES (so load_params refuses a bad label value before
    any stage starts), and a config built directly is checked by the same rules."""
    from stablegrasp.errors import InputError
    from stablegrasp.params import RULES

    assert {f"label.{f.name}" for f in dataclasses.fields(StabilityConfig)} <= set(RULES)
    with pytest.raises(InputError, match="^params.yaml: label.mu must be a number > 0, got -1.0$"):
        StabilityConfig(mu=-1.0)
    with pytest.raises(InputError, match="^params.yaml: label.torque_length must be a number "
                                         ">= 1e-06 or one of object_radius, grasp_span, got "
                                         "'span'$"):
        StabilityConfig(torque_length="span")
    with pytest.raises(InputError, match="^params.yaml: label.torsion_alpha must be a number >= 1"):
        StabilityConfig(torsion_alpha=0.5)
    with pytest.raises(InputError, match="^params.yaml: label.n_directions must be an integer"):
        StabilityConfig(n_directions=2000.0)
    with pytest.raises(InputError, match="^params.yaml: label.g must be a number > 0, got None$"):
        StabilityConfig.from_params({"g": None})  # an empty YAML value is no default
    cfg = StabilityConfig.from_params({"torsion_k": "1.0e4", "n_max": 20, "n_jobs": 2,
                                       "torque_length": 0.05})
    assert cfg.torsion_k == 1.0e4 and cfg.n_max == 20.0 and cfg.torque_length == 0.05
    assert type(cfg.n_max) is float and type(cfg.n_directions) is int
    assert StabilityConfig(torque_length="grasp_span").torque_length == "grasp_span"
    with pytest.raises(ValueError, match="^p2 must be a finite 3-vector$"):
        pair_stability([0, 0, 0], [1, 0, 0], [0, 0, np.nan], [-1, 0, 0], center=[0, 0, 0],
                       mass=0.1, config=CFG)


def test_pairs_stability_is_pair_stability_of_each_pair_on_a_prefix():
    from stablegrasp.mechanics import direction_set, pair_stability, pairs_stability

    gen = np.random.default_rng(11)
    half = gen.normal(size=(6, 3))
    # Points on a sphere of 2 cm: six near-antipodal pairs (k, k + 6) and some that cannot hold.
    points = np.vstack([half, -half + 0.3 * gen.normal(size=(6, 3))])
    points = 0.02 * points / np.linalg.norm(points, axis=1, keepdims=True)
    normals = points / 0.02
    config = StabilityConfig(n_directions=256)
    pairs = np.array([(0, 6), (1, 7), (8, 2), (3, 9), (0, 1), (4, 5), (5, 11)])
    center = np.array([0.001, -0.002, 0.0])
    got = pairs_stability(points, normals, pairs, center=center, mass=0.1, config=config, count=64,
                          radius=0.05)
    want = [pair_stability(points[i], normals[i], points[j], normals[j], center=center, mass=0.1,
                           config=config, directions=direction_set(64), radius=0.05)
            for i, j in pairs]
    assert np.count_nonzero(np.asarray(want) > 0) >= 2
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)


@pytest.mark.parametrize("alpha", [2.0, 2.5, 1.5])
def test_wrench_capacity_of_a_centred_pinch_is_the_friction_budget(alpha):
    """Fingers on the x axis through the centre of mass, mass m: a push down is resisted up to
    2 mu N_max - m g, up to 2 mu N_max + m g, sideways up to sqrt((2 mu N_max)^2 - (m g)^2), and
    a twist about the grasp axis up to the two torsion limits, each finger carrying half the
    weight: 2 ((mu^2 N_max^2 - (m g / 2)^2) / k)^(1 / alpha) (the hull's N_max section below 2)."""
    cfg = dataclasses.replace(CFG, torsion_alpha=alpha)
    m, c = 0.3, np.zeros(3)
    pinch = ([0.02, 0.0, 0.0], [1, 0, 0], [-0.02, 0.0, 0.0], [-1, 0, 0])
    budget, weight = 2 * cfg.mu * cfg.n_max, m * cfg.g

    def capacity(wrench):
        return wrench_capacity(*pinch, wrench, center=c, mass=m, config=cfg)

    assert capacity([0, 0, -1, 0, 0, 0]) == pytest.approx(budget - weight, rel=1e-6)
    assert capacity([0, 0, 2, 0, 0, 0]) == pytest.approx((budget + weight) / 2, rel=1e-6)
    assert capacity([0, 1, 0, 0, 0, 0]) == pytest.approx(math.sqrt(budget ** 2 - weight ** 2), rel=1e-6)
    limit = ((budget ** 2 - weight ** 2) / (4 * cfg.torsion_k)) ** (1 / alpha)
    assert capacity([0, 0, 0, 1, 0, 0]) == pytest.approx(2 * limit, rel=1e-6)


def test_wrench_capacity_is_zero_where_the_pair_cannot_hold():
    c = np.array([0.0, 0.0, 0.05])
    edge = ([0.02, 0.0, 0.05], [1, 0, 0], [0.0, 0.02, 0.05], [0, 1, 0])
    assert wrench_capacity(*edge, [1, 0, 0, 0, 0, 0], center=c, mass=0.1, config=CFG) == 0.0
    with pytest.raises(ValueError, match="wrench"):
        wrench_capacity(*edge, [0, 0, 0], center=c, mass=0.1, config=CFG)


def test_the_speed_stage_refuses_more_literal_pairs_than_there_are():
    """helper-34: speed.literal_pairs above the pairs was numpy's traceback, after the labels."""
    from helpers_data import sphere_cloud
    from stablegrasp.errors import InputError
    from stablegrasp.speed import traversal_speed

    points, normals = sphere_cloud(6)
    com = np.array([0.0, 0.0, 0.03])
    with pytest.raises(InputError, match=r"^params.yaml: speed.literal_pairs \(16\) must not "
                                         r"exceed the 15 pairs of 6 keypoints"):
        traversal_speed(points, normals, com, 0.1, StabilityConfig(n_directions=64), 16, 0)
    assert traversal_speed(points, normals, com, 0.1, StabilityConfig(n_directions=64), 15,
                           0)["literal_pairs_timed"] == 15

