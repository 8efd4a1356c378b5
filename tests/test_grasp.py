"""The 7-DoF grasp frame of L2G."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stablegrasp.grasp import Grasp, approach_angles, grasp_axis, grasp_rotation
from stablegrasp.sim.inputs import grasp_from_json


@pytest.mark.parametrize("theta", [0.0, 0.4, np.pi / 2, 2.5, np.pi])
@pytest.mark.parametrize("c1, c2", [([0.03, 0.01, 0.05], [-0.03, -0.01, 0.04]),
                                    ([0.0, 0.0, 0.02], [0.0, 0.0, 0.08]),
                                    ([0.01, -0.02, 0.0], [0.05, 0.03, 0.06])])
def test_frame_is_a_rotation_with_x_along_the_contacts(c1, c2, theta):
    r = grasp_rotation(np.array(c1), np.array(c2), theta)
    assert np.allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(r), 1.0)
    d = np.array(c1) - np.array(c2)
    assert np.isclose(abs(r[:, 0] @ d), np.linalg.norm(d))
    assert r[2, 0] >= 0


def test_half_pi_approaches_from_above_and_zero_from_the_side():
    c1, c2 = np.array([0.04, 0.0, 0.03]), np.array([-0.04, 0.0, 0.03])
    assert np.allclose(grasp_rotation(c1, c2, np.pi / 2)[:, 2], [0, 0, 1])
    side = grasp_rotation(c1, c2, 0.0)[:, 2]
    assert np.isclose(side[2], 0.0) and np.isclose(np.linalg.norm(side), 1.0)


def test_json_round_trips_the_pose():
    g = Grasp(np.array([0.02, 0.01, 0.05]), np.array([-0.02, -0.01, 0.03]), 1.2, score=0.7)
    js = g.to_json()
    assert np.allclose(js["position"], (g.c1 + g.c2) / 2)
    assert np.isclose(js["width"], np.linalg.norm(g.c1 - g.c2))
    assert np.allclose(Rotation.from_quat(js["quaternion"]).as_matrix(), g.rotation)
    assert set(js) == {"c1", "c2", "angle", "width", "score", "stability", "position", "quaternion"}
    assert js["stability"] is None  # not checked: JSON null, never NaN
    assert Grasp(g.c1, g.c2, 1.2, stability=12.5).to_json()["stability"] == 12.5
    # Written and read back as critical-mass reads a grasp file: the same grasp and pose.
    back = grasp_from_json(json.loads(json.dumps(js)), "grasp.json")
    np.testing.assert_array_equal(back.c1, g.c1)
    np.testing.assert_array_equal(back.c2, g.c2)
    assert back.theta == g.theta
    np.testing.assert_allclose(back.rotation, g.rotation, atol=1e-12)


def test_coincident_contacts_are_rejected():
    with pytest.raises(ValueError):
        grasp_axis(np.zeros(3), np.zeros(3))


def test_fan_starts_from_above():
    fan = approach_angles(7)
    assert np.isclose(fan[0], np.pi / 2) and fan.min() == 0.0 and np.isclose(fan.max(), np.pi)
