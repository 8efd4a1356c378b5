"""benchmarks/sim_checkouts.py: the same grasps for two checkouts, and how their results compare."""

from __future__ import annotations

import numpy as np
import pytest

from helpers_scripts import load_script
from stablegrasp.params import load_params
from stablegrasp.shapes import KINDS


@pytest.fixture(scope="module")
def tool():
    return load_script("benchmarks/sim_checkouts.py", "sim_checkouts")


def test_the_grasps_are_fig10s_and_two_chords_per_object_seeded(tool):
    params = load_params()
    first, again = tool.cases(params, 1), tool.cases(params, 1)
    assert len(first) == 10 + 2 * len(KINDS)
    assert [c[0] for c in first[:2]] == ["box_1:short", "box_1:long"]
    for (name, _, c1, c2), (same, _, d1, d2) in zip(first, again):
        assert name == same and (c1 == d1).all() and (c2 == d2).all()
    # each chord holds the object between its ends, across it
    for name, obj, c1, c2 in first[10:]:
        assert 0 < np.linalg.norm(c1 - c2) < np.ptp(obj.vertices, axis=0).max() + 1e-9, name


def test_compare_counts_the_bisection_steps_of_each_difference_and_the_time(tool):
    def runs(masses, seconds):
        return {"resolution": 0.015625, "grasps": {
            n: {"critical_mass": m, "seconds": s} for n, m, s in zip("abc", masses, seconds)}}

    out = tool.compare(runs([0.5, 0.25, 0.0], [2.0, 2.0, 4.0]),
                       runs([0.5, 0.25 + 2 * 0.015625, 0.046875], [1.0, 1.0, 1.0]))
    assert out == {"grasps": 3, "differ": 2, "steps": [2, 3], "median_time_ratio": 0.5,
                   "total_time_ratio": 3.0 / 8.0}
