"""The physics check of the network's candidates: S on the cloud, the local search, the order."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from helpers_inference import box_cloud, saved_model  # noqa: F401
from stablegrasp.errors import InputError
from stablegrasp.mechanics import StabilityConfig, direction_set, pair_stability
from stablegrasp.refinement import CloudPhysics, RefinementConfig, check_candidates

SIZE = np.array([0.04, 0.03, 0.06])
CONFIG = RefinementConfig(coarse_directions=64, search_pairs=3, search_steps=3, final_directions=512,
                          stability=StabilityConfig(n_directions=512))
#: The candidates' own pairs only (no lines through the centre of mass).
CANDIDATES_ONLY = dataclasses.replace(CONFIG, antipodes=False, centroid_lines=0)


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    return box_cloud(1500, size=tuple(SIZE))


def _index_near(cloud, point):
    return int(np.argmin(np.linalg.norm(cloud - point, axis=1)))


def test_normals_are_outward_face_normals_on_a_box(cloud):
    physics = CloudPhysics(cloud, CONFIG)
    centre = cloud.mean(axis=0)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            target = centre.copy()
            target[axis] += sign * SIZE[axis] / 2
            want = np.zeros(3)
            want[axis] = sign
            normal = physics.normals([_index_near(cloud, target)])[0]
            assert normal @ want > 0.99


def test_pair_score_is_the_mechanics_s_of_the_cloud_contacts(cloud):
    physics = CloudPhysics(cloud, CONFIG)
    centre = cloud.mean(axis=0)
    i = _index_near(cloud, centre + [SIZE[0] / 2, 0, 0])
    j = _index_near(cloud, centre - [SIZE[0] / 2, 0, 0])
    n = physics.normals([i, j])
    want = pair_stability(cloud[i], n[0], cloud[j], n[1], center=physics.center, mass=physics.mass,
                          config=CONFIG.stability, radius=physics.radius,
                          directions=direction_set(64))
    assert want > 0 and physics.stability([(i, j), (j, i), (i, i)], 64).tolist() == \
        pytest.approx([want, want, 0.0], rel=1e-12)


def test_search_climbs_from_a_poor_pair_and_the_order_is_by_s(cloud):
    centre = cloud.mean(axis=0)
    high = np.array([0.0, 0.0, 0.022])  # both contacts near the top of the two x faces
    poor = (_index_near(cloud, centre + [SIZE[0] / 2, 0, 0] + high),
            _index_near(cloud, centre - [SIZE[0] / 2, 0, 0] + high))
    # Two adjacent faces, each normal at 45 degrees to the axis: holds nothing.
    skew = (_index_near(cloud, centre + [SIZE[0] / 2, 0, 0]),
            _index_near(cloud, centre + [0, SIZE[1] / 2, 0]))
    first = np.array([poor[0], skew[0]])
    second = cloud[[poor[1], skew[1]]] + 1e-4  # regressed c2: a little off the cloud
    no_search = check_candidates(cloud, first, second, np.array([0.9, 0.8]),
                                 dataclasses.replace(CANDIDATES_ONLY, search_pairs=0))
    # Closing along the line, then along the pair's own axis, keeps each contact on its face.
    faces = {poor: ((0, 1.0), (0, -1.0)), skew: ((0, 1.0), (1, 1.0))}
    for found, given in zip(no_search, (poor, skew)):
        for (axis, sign) in faces[given]:
            face = cloud[:, axis].max() if sign > 0 else cloud[:, axis].min()
            assert any(cloud[k, axis] == pytest.approx(face, abs=1e-9) for k in (found.i, found.j))
    assert no_search[0].S > 0 and no_search[1].S == 0.0
    searched = check_candidates(cloud, first, second, np.array([0.9, 0.8]), CANDIDATES_ONLY)
    S = [p.S for p in searched]
    assert S == sorted(S, reverse=True)
    assert all(p.exact for p in searched[:CONFIG.final_pairs] if p.S > 0)
    assert searched[0].S > no_search[0].S
    assert cloud[searched[0].i][2] < cloud[poor[0]][2] or cloud[searched[0].j][2] < cloud[poor[1]][2]
    assert searched[0].origin == 0


def test_ties_and_pairs_that_do_not_hold_follow_the_network_score(cloud):
    centre = cloud.mean(axis=0)
    face = [_index_near(cloud, centre + [SIZE[0] / 2, y, 0]) for y in (-0.01, 0.0, 0.01)]
    first = np.array(face[:2])
    second = cloud[[face[1], face[2]]]
    pairs = check_candidates(cloud, first, second, np.array([0.2, 0.7]), CANDIDATES_ONLY)
    assert [p.S for p in pairs] == [0.0, 0.0] and not any(p.exact for p in pairs)
    assert [p.origin for p in pairs] == [1, 0]


def test_config_from_params_takes_label_and_density_and_rejects_unknown_keys():
    params = {"predict": {"refine": False, "search_steps": 1}, "label": {"mu": 0.3},
              "generate": {"density": 500.0}}
    config = RefinementConfig.from_params(params)
    assert (config.refine, config.search_steps, config.density, config.stability.mu) == \
        (False, 1, 500.0, 0.3)
    with pytest.raises(InputError, match="unknown predict keys"):
        RefinementConfig.from_params({"predict": {"search": 1}})


def test_predictor_refined_grasps_carry_s_best_first_on_cloud_points(saved_model):
    from stablegrasp.inference import Predictor

    predictor = Predictor.load(saved_model, seed=1)
    cloud = box_cloud()
    grasps = predictor.predict(cloud, top=None, refine=True)
    S = np.array([g.stability for g in grasps])
    checked = np.isfinite(S)
    assert checked[0] and list(S[checked]) == sorted(S[checked], reverse=True)
    # The unchecked candidates (S unknown) follow the checked ones.
    assert not checked[np.argmax(~checked):].any() or checked.all()
    for g in grasps:
        for c in (g.c1, g.c2):
            assert np.min(np.linalg.norm(cloud - c, axis=1)) < 1e-12
    plain = predictor.predict(cloud, top=None, refine=False)
    assert all(np.isnan(g.stability) for g in plain)
    assert predictor.predict(cloud, top=2, refine=True)[0].c1.tolist() == grasps[0].c1.tolist()


def test_the_line_along_a_normal_closes_across_the_box(cloud):
    physics = CloudPhysics(cloud, CONFIG)
    centre = cloud.mean(axis=0)
    i = _index_near(cloud, centre + [SIZE[0] / 2, 0.004, -0.01])
    (near, j), = physics.close(cloud[[i]], physics.normals([i]))
    assert cloud[near][0] == pytest.approx(cloud[:, 0].max(), abs=1e-12)
    assert cloud[j][0] == pytest.approx(cloud[:, 0].min(), abs=1e-12)
    assert np.linalg.norm((cloud[j] - cloud[i])[1:]) <= CONFIG.ray_radius
    assert physics.misalignment([(i, j)])[0] < np.radians(5.0)
    # A line that misses the cloud closes on nothing.
    assert physics.close([[1.0, 1.0, 1.0]], [[1.0, 0.0, 0.0]]).tolist() == [[-1, -1]]
    # A same-face pair holds nothing; the line along the normal of its c1 makes a pair that holds.
    k = _index_near(cloud, centre + [SIZE[0] / 2, -0.004, -0.01])
    pairs = check_candidates(cloud, np.array([i]), cloud[[k]], np.array([1.0]),
                             dataclasses.replace(CONFIG, centroid_lines=0))
    assert pairs[0].S > 0 and pairs[-1].S == 0.0



def test_close_follows_its_rule_on_any_line_and_cloud():
    """The compiled close against the docstring's rule, line by line, on a random cloud (points
    on a sphere, lines through random points in random directions, and five that pass it by)."""
    gen = np.random.default_rng(7)
    points = gen.normal(size=(800, 3))
    points = 0.03 * points / np.linalg.norm(points, axis=1, keepdims=True)
    through = np.vstack([points[gen.integers(0, 800, 60)], gen.uniform(0.05, 0.1, (5, 3))])
    directions = gen.normal(size=(65, 3))
    directions[60:] = np.cross(through[60:], directions[60:])  # square to the way to the centre
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    physics = CloudPhysics(points, CONFIG)
    closed = physics.close(through, directions)
    for t, d, got in zip(through, directions, closed):
        along = (points - t) @ d
        reach = np.flatnonzero(((points - t) ** 2).sum(axis=1) - along ** 2
                               <= CONFIG.ray_radius ** 2)
        if not len(reach):
            assert got.tolist() == [-1, -1]
            continue
        for side, sign in enumerate((1.0, -1.0)):
            depth = sign * along[reach]
            patch = reach[depth >= depth.max() - CONFIG.pad_depth]
            gap = ((points[patch] - points[patch].mean(axis=0)) ** 2).sum(axis=1)
            assert got[side] == patch[np.argmin(gap)]
    assert (closed[:60] >= 0).all() and (closed[60:] == -1).all()

def test_a_line_grazing_a_face_closes_on_its_edges(cloud):
    """Two pads closing along a line in the top face meet its two edges, not the face inside."""
    physics = CloudPhysics(cloud, CONFIG)
    centre = cloud.mean(axis=0)
    inside = [_index_near(cloud, centre + [x, 0.0, SIZE[2] / 2]) for x in (0.006, -0.006)]
    (i, j), = physics.settle([inside])
    assert cloud[i, 0] > cloud[:, 0].max() - CONFIG.ray_radius
    assert cloud[j, 0] < cloud[:, 0].min() + CONFIG.ray_radius
    # On the faces of a convex cloud a pair along a face normal stays where it is.
    face = [_index_near(cloud, centre + [sign * SIZE[0] / 2, 0.0, 0.0]) for sign in (1, -1)]
    (a, b), = physics.settle([face])
    assert np.linalg.norm(cloud[a] - cloud[face[0]]) <= CONFIG.ray_radius
    assert np.linalg.norm(cloud[b] - cloud[face[1]]) <= CONFIG.ray_radius


def test_centroid_lines_find_the_long_side_the_candidates_miss():
    """On a thin box (x 1.5 cm, y 5 cm), candidates across the thin side only: the horizontal
    lines through the centre of mass add the grasp across the long side, which holds more."""
    long_box = box_cloud(2000, size=(0.015, 0.05, 0.05))
    centre = long_box.mean(axis=0)
    first = np.array([_index_near(long_box, centre + [0.0075, y, 0.0]) for y in (-0.01, 0.01)])
    second = long_box[[_index_near(long_box, centre + [-0.0075, y, 0.0]) for y in (-0.01, 0.01)]]
    config = dataclasses.replace(CONFIG, search_pairs=0)
    without = check_candidates(long_box, first, second, np.array([0.9, 0.8]),
                               dataclasses.replace(config, centroid_lines=0))
    with_lines = check_candidates(long_box, first, second, np.array([0.9, 0.8]), config)
    best = with_lines[0]
    assert abs(long_box[best.i, 1] - long_box[best.j, 1]) > 0.045  # across the long side
    assert best.S > without[0].S > 0 and best.origin == 0


def test_a_contact_on_a_cloud_edge_takes_the_grasp_axis():
    import trimesh

    from stablegrasp.shapes import canonical_mesh

    prism = canonical_mesh("triangular_prism", {"side": 0.05, "height": 0.06}, 1, 3)
    points, _ = trimesh.sample.sample_surface_even(prism, 4000, seed=3)
    points = np.asarray(points, dtype=np.float64)
    physics = CloudPhysics(points, CONFIG)
    corner = prism.vertices[np.argmax(prism.vertices @ [1.0, 0.3, 0.0])]
    edge = _index_near(points, [corner[0], corner[1], 0.03])
    centre = np.array([0.0, 0.0, 0.03])
    face = _index_near(points, centre - (points[edge] - centre) / 2)
    normal = physics.contact_normals([(edge, face)])[0, 0]
    # The cone of a vertical edge holds horizontal directions only: the axis, levelled.
    level = (points[edge] - points[face]) * [1.0, 1.0, 0.0]
    assert normal @ (level / np.linalg.norm(level)) > np.cos(np.radians(3.0))
    assert physics.stability([(edge, face)], 64)[0] > 0




def test_a_pad_closing_beside_a_vertex_meets_the_vertex():
    """A line 3 mm to the side of a triangular prism's vertical edge: a flat pad within reach of
    the edge touches the edge first, so the contact is on it, not on the face the line crosses."""
    import trimesh

    from stablegrasp.shapes import canonical_mesh

    prism = canonical_mesh("triangular_prism", {"side": 0.05, "height": 0.06}, 1, 3)
    points, _ = trimesh.sample.sample_surface_even(prism, 4000, seed=3)
    points = np.asarray(points, dtype=np.float64)
    physics = CloudPhysics(points, CONFIG)
    corner = prism.vertices[np.argmax(prism.vertices @ [1.0, 0.3, 0.0])]
    outward = corner[:2] / np.linalg.norm(corner[:2])
    direction = np.array([*outward, 0.0])
    beside = np.array([0.0, 0.0, 0.03]) + 0.003 * np.array([-outward[1], outward[0], 0.0])
    (i, j), = physics.close([beside], [direction])
    to_edge = np.linalg.norm((points[i] - corner)[:2])
    assert to_edge < 1.5e-3
    # The far side is a face square to the line: the contact stays on the line.
    offset = points[j] - beside
    assert np.linalg.norm(offset - (offset @ direction) * direction) < 1.5e-3


def test_without_network_candidates_only_the_centroid_lines_are_checked(cloud):
    centre = cloud.mean(axis=0)
    first = np.array([_index_near(cloud, centre + [SIZE[0] / 2, 0.0, 0.02])])
    second = cloud[[_index_near(cloud, centre - [SIZE[0] / 2, 0.0, -0.02])]]
    config = dataclasses.replace(CONFIG, network_candidates=False, search_pairs=0)
    pairs = check_candidates(cloud, first, second, np.array([1.0]), config)
    heights = np.array([[cloud[p.i, 2], cloud[p.j, 2]] for p in pairs])
    # Every pair lies on a horizontal line through the centre of mass (within a pad's reach of
    # it, then of its own axis).
    physics = CloudPhysics(cloud, config)
    assert len(pairs) > 0 and np.abs(heights - physics.center[2]).max() <= 2 * config.ray_radius
    assert all(p.origin == 0 for p in pairs)
    assert check_candidates(cloud, first, second, np.array([1.0]),
                            dataclasses.replace(config, centroid_lines=0)) == []


def test_pairs_wider_than_the_hand_are_never_kept():
    """On a 10 x 3 x 5 cm box the centroid lines find the long span (10 cm) as well as the short
    one; a hand that opens 7.6 cm gets only pairs it can close on, the wider one is dropped even
    though it holds."""
    box = box_cloud(2500, size=(0.10, 0.03, 0.05), key="wide")
    centre = box.mean(axis=0)
    first = np.array([_index_near(box, centre + [0.0, 0.015, 0.0])])
    second = box[[_index_near(box, centre + [0.0, -0.015, 0.0])]]
    config = dataclasses.replace(CONFIG, search_pairs=1)

    def widths(pairs):
        return [float(np.linalg.norm(box[p.i] - box[p.j])) for p in pairs]

    assert max(widths(check_candidates(box, first, second, np.array([0.9]),
                                       dataclasses.replace(config, max_width=1.0)))) > 0.095
    kept = check_candidates(box, first, second, np.array([0.9]), config)
    assert kept and max(widths(kept)) <= config.max_width and kept[0].S > 0


def test_the_widest_pair_is_the_simulations_hand():
    from stablegrasp.params import load_params
    from stablegrasp.sim.robot import MAX_WIDTH

    assert RefinementConfig().max_width == MAX_WIDTH
    assert RefinementConfig.from_params(load_params()).max_width == MAX_WIDTH
