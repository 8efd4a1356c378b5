"""benchmarks/probe_mass_scan.py: the stage's grasps rebuilt from grasps.csv for a mass scan."""

from __future__ import annotations

import numpy as np
import pytest

from helpers_scripts import load_script
from stablegrasp.errors import InputError
from stablegrasp.sim.experiments import FIG10


@pytest.fixture(scope="module")
def tool():
    return load_script("benchmarks/probe_mass_scan.py", "probe_mass_scan")


def row(group, kind, oid, feasible="True", held="True", p1="0.01 0 0.03", angle="1.5708"):
    return {"group": group, "kind": kind, "object": oid, "name": "n", "feasible": feasible,
            "held": held, "p1": p1, "p2": "-0.01 0 0.03", "angle": angle, "critical_mass": "0.5"}


def test_it_takes_the_held_validity_grasps_of_the_shapes_and_the_fig10_grasps_of_box(tool):
    rows = [row("validity", "sphere", "sphere_001"), row("grasp", "sphere", "sphere_001"),
            row("zero", "sphere", "sphere_001"), row("validity", "sphere", "sphere_001", held="False"),
            row("validity", "sphere", "sphere_001", feasible="False"),
            row("validity", "cylinder", "cylinder_001"), row("fig10", "box", "box_2")]
    assert tool.chosen_rows(rows, ["sphere"]) == [rows[0]]
    assert tool.chosen_rows(rows, ["sphere", "box"]) == [rows[0], rows[-1]]


def test_a_fig10_row_is_rebuilt_as_its_box_and_its_grasp_as_written(tool):
    index, size, _, _ = FIG10[1]
    rebuilt = tool.rebuilt_object(f"box_{index}", 700.0)
    # The box of that row's size, resting on the table, centred on the z axis, of that density.
    np.testing.assert_allclose(rebuilt.vertices.min(axis=0), [-size[0] / 2, -size[1] / 2, 0.0],
                               atol=1e-12)
    np.testing.assert_allclose(rebuilt.vertices.max(axis=0), [size[0] / 2, size[1] / 2, size[2]])
    assert rebuilt.mass == pytest.approx(700.0 * np.prod(size))
    np.testing.assert_allclose(rebuilt.center_of_mass, [0.0, 0.0, size[2] / 2], atol=1e-12)
    grasp = tool.rebuilt_grasp(row("fig10", "box", "box_2"))
    np.testing.assert_allclose(grasp.c1, [0.01, 0.0, 0.03])
    assert grasp.theta == pytest.approx(1.5708)


def test_an_unreadable_row_is_a_one_line_error_naming_the_file(tool):
    with pytest.raises(InputError, match=r"grasps.csv: row box_2 n: unreadable contacts or angle"):
        tool.rebuilt_grasp(row("fig10", "box", "box_2", p1="0.01 zero 0.03"))
