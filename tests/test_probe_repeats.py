"""benchmarks/probe_repeats.py: the stage's grasps moved by micrometres, and the median run."""

from __future__ import annotations

import numpy as np
import pytest

from helpers_scripts import load_script
from stablegrasp.sim.experiments import Job


@pytest.fixture(scope="module")
def tool():
    return load_script("benchmarks/probe_repeats.py", "probe_repeats")


def job(name: str) -> Job:
    normal = np.array([1.0, 0.0, 0.0])
    return Job("validity", "sphere", name, "sphere_001", 0, np.array([0.02, 0.0, 0.03]), normal,
               np.array([-0.02, 0.0, 0.03]), -normal, (np.pi / 2,), 0.03, 50.0, 0.1)


def test_jittered_moves_only_the_contacts_and_by_the_distance(tool):
    jobs = [job("a"), job("b")]
    moved = tool.jittered(jobs, 1e-6, np.random.default_rng(0))
    for before, after in zip(jobs, moved):
        for field in ("p1", "p2"):
            step = getattr(after, field) - getattr(before, field)
            assert np.linalg.norm(step) == pytest.approx(1e-6)
        assert (after.name, after.S, after.angles) == (before.name, before.S, before.angles)
        np.testing.assert_array_equal(after.o1, before.o1)
    assert not np.array_equal(moved[0].p1, moved[1].p1)  # each grasp its own draw


def test_the_median_results_take_each_grasps_median_run_whole(tool):
    runs = [[{"critical_mass": 0.5, "failure": "slip"}, {"critical_mass": 0.1, "failure": "a"}],
            [{"critical_mass": 0.3, "failure": "spin"}, {"critical_mass": 0.2, "failure": "b"}],
            [{"critical_mass": 0.4, "failure": "tilt"}, {"critical_mass": 0.3, "failure": "c"}]]
    assert tool.median_results(runs) == [runs[2][0], runs[1][1]]


def test_between_and_spread_take_the_grasps_executed_in_every_run(tool):
    jobs = [job("a"), job("b"), job("c"), job("d")]
    runs = [[{"critical_mass": m, "feasible": f} for m, f in zip(masses, feasible)]
            for masses, feasible in (([0.1, 0.2, 0.3, 0.0], [True] * 3 + [False]),
                                     ([0.1, 0.3, 0.2, 0.9], [True] * 4))]
    assert tool.executed(jobs, runs, "sphere") == [0, 1, 2]
    assert tool.between(jobs, runs, "sphere") == pytest.approx(0.5)
    assert tool.spread(jobs, runs, "sphere") == pytest.approx(0.05)
    assert tool.between(jobs, runs, "cylinder") is None
    assert tool.spread(jobs, runs, "cylinder") is None
