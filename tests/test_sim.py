"""The knock experiment: hand frame, physical sense, determinism, feasibility, inputs, CLI, stage."""

from __future__ import annotations

import csv
import io
import json
import re
import warnings
from types import SimpleNamespace

import numpy as np
import pybullet as p
import pytest
import trimesh
import yaml

from helpers_sim import BOX, box, centre_grasp, coarse, write_dataset, write_grasp
from stablegrasp.cli import main
from stablegrasp.errors import InputError
from stablegrasp.params import PARAMS_FILE, RULES, load_params
from stablegrasp.sim import FAILURES, robot, scene
from stablegrasp.sim import grasps as grasp_sets
from stablegrasp.sim.critical_mass import critical_mass, median_run, moved_contacts
from stablegrasp.sim.inputs import grasp_from_json, load_mesh, object_mass
from stablegrasp.sim.scene import (FINGER_JOINTS, FINGER_OPEN, GRASP_LINK, KNOCK_SIDES, SimConfig,
                                   SimObject, build_world)
from stablegrasp.sim.trial import (ContactRecord, carry_goal, failure_mode, grasp_and_carry,
                                   object_in_hand, pose_change, run_trial)
from stablegrasp.storage import save_json


#: ``panda_hand``'s link index in pybullet_data's Panda (the palm; the fingers' links follow it).
PANDA_HAND_LINK = 8


@pytest.mark.parametrize("theta", [np.pi / 2, np.pi / 3])
def test_panda_hand_closes_along_grasp_axis_with_palm_towards_approach(theta):
    obj = box()
    grasp = centre_grasp(theta=theta, height=0.05)
    world = build_world(obj, SimConfig())
    try:
        plan = robot.plan_grasp(world, grasp.center, grasp.rotation, grasp.width,
                                carry_goal(obj, SimConfig()), SimConfig())
        assert plan is not None
        robot.set_arm(world, plan.q_grasp, FINGER_OPEN)
        left, right, hand, target = (
            np.asarray(p.getLinkState(world.robot, k, computeForwardKinematics=True,
                                      physicsClientId=world.client)[4])
            for k in (*FINGER_JOINTS, PANDA_HAND_LINK, GRASP_LINK))
    finally:
        world.close()
    x_axis, approach = grasp.rotation[:, 0], grasp.rotation[:, 2]
    closing = (left - right) / np.linalg.norm(left - right)
    assert abs(np.dot(closing, x_axis)) > 0.999
    palm = (hand - target) / np.linalg.norm(hand - target)
    assert np.dot(palm, approach) > 0.999
    assert np.linalg.norm(target - (grasp.center + plan.retreat * approach)) < 2e-3


def test_held_with_friction_dropped_without():
    grasp = centre_grasp()
    assert run_trial(box(), grasp, None, SimConfig()).held
    slippery = run_trial(box(), grasp, None, SimConfig(mu=1e-3))
    assert slippery.feasible and not slippery.held


def test_larger_gripping_force_raises_critical_mass():
    grasp = centre_grasp()
    weak = critical_mass(box(), grasp, coarse(n_max=5.0))
    strong = critical_mass(box(), grasp, coarse(n_max=40.0))
    assert weak.held and strong.held
    assert strong.critical_mass > weak.critical_mass


def test_same_inputs_same_trial_and_critical_mass():
    grasp = centre_grasp()
    first = run_trial(box(), grasp, 0.3, SimConfig())
    assert first.impacted
    assert run_trial(box(), grasp, 0.3, SimConfig()) == first
    # the ball strikes the +y face (it travels along -y here) where it was aimed, in the box's
    # starting frame: aim_along_axis along x, aim_below under the grasp line (within Bullet's
    # 1 mm convex margin, the ball's penetration and the grip's settling in the carry)
    config = SimConfig()
    assert np.dot(first.impact_normal, [0.0, 1.0, 0.0]) > 0.95
    expected = [config.aim_along_axis, BOX[1] / 2, BOX[2] / 2 - config.aim_below]
    assert np.allclose(first.impact_point, expected, atol=3e-3)
    # the pads hold the two x faces, normals outward, each centre of pressure on the pad's 18 mm
    # of height about the planned contact (pybullet puts most of the force near the fingertips)
    pads, normals = np.asarray(first.pad_points), np.asarray(first.pad_normals)
    order = np.argsort(pads[:, 0])[::-1]
    assert np.allclose(pads[order, 0], [BOX[0] / 2, -BOX[0] / 2], atol=2e-3)
    assert np.all(np.abs(pads[:, 1]) < 5e-3) and np.all(np.abs(pads[:, 2] - grasp.c1[2]) < 9e-3)
    assert np.allclose(normals[order], [[1, 0, 0], [-1, 0, 0]], atol=0.05)
    assert len(first.pad_point_counts) == 2 and min(first.pad_point_counts) >= 1
    config = coarse()
    assert critical_mass(box(), grasp, config) == critical_mass(box(), grasp, config)


def test_a_knock_does_not_depend_on_the_knocks_before_it():
    """Every knock of one carried grasp is a fresh world restored to the same held state: a ball
    gives the trial it gives alone (``run_trial``, one carry for one knock), in any order."""
    from stablegrasp.sim.trial import carried

    grasp, config, masses = centre_grasp(), SimConfig(), (2.0, 0.3, 0.05, 1.0, 0.3)
    with carried(box(), grasp, config) as knock:
        results = [knock(m) for m in masses]
    assert results[1] == results[4] and len({r.survived for r in results}) == 2
    assert results[1] == run_trial(box(), grasp, 0.3, config)
    with carried(box(), grasp, config) as knock:
        assert [knock(m) for m in reversed(masses)] == results[::-1]


def test_film_strip_renders_the_same_trial(tmp_path):
    from stablegrasp.plots.sim import PHASES, FilmStrip, film_strip

    grasp = centre_grasp()
    strip = FilmStrip()
    filmed = run_trial(box(), grasp, 0.3, SimConfig(), snapshot=strip)
    assert filmed == run_trial(box(), grasp, 0.3, SimConfig())
    assert set(strip.frames) == set(PHASES)
    assert strip.frames["before"].shape == (240, 320, 3) and strip.frames["before"].std() > 0
    assert film_strip(strip.frames, "box", tmp_path / "strip.png").stat().st_size > 0


@pytest.mark.parametrize("size, axis, side", [((0.05, 0.07, 0.06), 0, "away"),
                                              ((0.05, 0.07, 0.06), 1, "away"),
                                              ((0.05, 0.01, 0.06), 1, "away"),
                                              ((0.05, 0.07, 0.06), 1, "near")])
def test_ramp_and_ball_touch_nothing_but_each_other_before_the_roll(size, axis, side):
    touching = {}

    def hook(world, phase, ball):
        if phase == "before":
            p.performCollisionDetection(physicsClientId=world.client)
            touching["object"] = {c[2] for c in p.getContactPoints(bodyA=world.obj,
                                                                   physicsClientId=world.client)}
            touching["ramp"] = {c[2] for c in p.getContactPoints(bodyA=ball - 1,
                                                                 physicsClientId=world.client)}
            touching["ids"] = world.robot, ball

    result = run_trial(box(size, 0.1), centre_grasp(size, axis), 0.05, SimConfig(knock_side=side),
                       snapshot=hook)
    robot_id, ball = touching["ids"]
    assert result.impacted
    assert touching["object"] == {robot_id}
    assert touching["ramp"] == {ball}


def test_ball_meets_the_object_at_the_fixed_offset_from_the_grasp_line():
    size = (0.03, 0.02, 0.06)
    height = 0.045  # the grasp line 15 mm above the centre of mass
    seen = {}

    def hook(world, phase, ball):
        if phase == "impact":
            seen["ball"] = np.array(p.getBasePositionAndOrientation(ball, physicsClientId=world.client)[0])
            seen["com"] = world.object_pose()[:3, 3]
            seen["line_z"] = robot.grasp_frame(world)[0][2]

    config = SimConfig()
    assert run_trial(box(size, 0.1), centre_grasp(size, 0, height=height), 0.05, config,
                     snapshot=hook).impacted
    # Along the grasp axis (x here): aim_along_axis from the centre of mass; vertically:
    # aim_below under the grasp line, not under the centre of mass.
    assert abs(seen["ball"][0] - seen["com"][0]) == pytest.approx(config.aim_along_axis, abs=2e-3)
    assert seen["line_z"] - seen["ball"][2] == pytest.approx(config.aim_below, abs=2e-3)


@pytest.mark.parametrize("side", KNOCK_SIDES)
def test_knock_side_starts_the_ball_away_from_or_near_the_robot(side):
    """From straight above across y (the knock then runs along x, the robot's direction), "away"
    starts the ball on the far side of the object from the robot, "near" on the robot's side,
    and the ball hits either way (that the ramp is clear of the robot from both sides is
    ``test_ramp_and_ball_touch_nothing_but_each_other_before_the_roll``)."""
    seen = {}

    def hook(world, phase, ball):
        if phase == "before":
            start = np.array(p.getBasePositionAndOrientation(ball, physicsClientId=world.client)[0])
            com = world.object_pose()[:3, 3]
            seen["outwards"] = float(np.dot((start - com)[:2], (com - world.base)[:2]))

    result = run_trial(box(), centre_grasp(axis=1), 0.05, SimConfig(knock_side=side), snapshot=hook)
    assert result.impacted
    assert (seen["outwards"] > 0) == (side == "away")


@pytest.mark.parametrize("group, value, problem", [
    ("simulate", {"knock_side": "left"}, "simulate.knock_side must be one of away, near, got 'left'"),
    ("simulate", {"time_step": 0}, "simulate.time_step must be a number > 0, got 0"),
    ("simulate", {"observe_time": "half a second"}, "simulate.observe_time must be a number > 0"),
    ("simulate", {"tolerance": float("nan")}, "simulate.tolerance must be a number > 0"),
    ("simulate", {"ramp_gap": -0.001}, "simulate.ramp_gap must be a number >= 0"),
    ("simulate", {"aim_below": None}, "simulate.aim_below must be a number, got None"),
    ("simulate", {"incline_deg": 90}, "simulate.incline_deg must be a number > 0 and < 90, got 90"),
    ("simulate", {"cone_friction": "yes"}, "simulate.cone_friction must be true or false"),
    ("simulate", {"robot_offset": [0.5]}, "simulate.robot_offset must be two numbers, got [0.5]"),
    ("simulate", {"robot_offset": ["x", 0]}, "simulate.robot_offset must be two numbers"),
    ("simulate", {"mass_bounds": [2.0, 0.0]},
     "simulate.mass_bounds must be two numbers [low, high], low < high, >= 0, got [2.0, 0.0]"),
    ("simulate", {"mass_bounds": [1.0, 1.0]}, "simulate.mass_bounds must be two numbers [low, high], low < high"),
    ("simulate", {"mass_bounds": [-1.0, 1.0]}, "simulate.mass_bounds must be two numbers [low, high], low < high, >= 0"),
    ("simulate", {"mass_bounds": 2.0}, "simulate.mass_bounds must be two numbers [low, high]"),
    ("label", {"mu": -0.5}, "label.mu must be a number > 0, got -0.5"),
])
def test_bad_scene_parameter_is_a_one_line_params_error(group, value, problem):
    with pytest.raises(InputError) as caught:
        SimConfig.from_params({group: value})
    assert str(caught.value).startswith(f"params.yaml: {problem}")
    assert "\n" not in str(caught.value)


def test_every_scene_value_has_its_params_rule_and_params_yaml_is_refused_before_any_stage(tmp_path):
    """SimConfig checks its simulate fields by params.RULES, so load_params (which every stage
    calls first) refuses a bad scene value before a stage starts work, not only simulate."""
    scene = {name for name in SimConfig.__dataclass_fields__} - {"mu", "torsion_k", "n_max"}
    assert {f"simulate.{name}" for name in scene} <= set(RULES)
    params = load_params()
    params["simulate"]["ball_radius"] = -0.015
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    with pytest.raises(InputError, match=r": simulate.ball_radius must be a number > 0, got -0.015$"):
        load_params(path)


def test_scene_parameters_of_the_project_are_accepted_as_the_labels_read_them():
    params = load_params()
    config = SimConfig.from_params(params)
    assert (config.mu, config.torsion_k, config.n_max) == tuple(
        float(params["label"][k]) for k in ("mu", "torsion_k", "n_max"))
    assert config.time_step == params["simulate"]["time_step"]


def test_numbers_yaml_reads_as_text_are_the_numbers_they_spell(tmp_path):
    """YAML 1.1 reads ``1e-3`` (no dot) as a string; the scene takes it as ``train.lr`` and the
    labels' ``torsion_k`` do, and still refuses text that spells no number."""
    path = tmp_path / "params.yaml"
    text = PARAMS_FILE.read_text()  # the repository's, these three lines spelt as YAML 1.1 text
    for key, value in (("time_step", "4e-3"), ("mass_bounds", "[0, 2e0]"), ("torsion_k", "1e4")):
        text, count = re.subn(rf"(?m)^(  {key}:).*$", rf"\g<1> {value}", text)
        assert count == 1, key
    path.write_text(text)
    params = load_params(path)
    assert params["simulate"]["time_step"] == 0.004  # load_params reads the text as a number
    config = SimConfig.from_params(params)
    assert (config.time_step, config.mass_bounds, config.torsion_k) == (0.004, (0.0, 2.0), 1e4)
    with pytest.raises(InputError, match="simulate.time_step must be a number > 0, got '4 ms'"):
        SimConfig.from_params({"simulate": {"time_step": "4 ms"}})


def test_a_config_built_in_python_keeps_its_values_in_order():
    """The orders of params.ORDERS hold for SimConfig itself (its values' rules do already)."""
    with pytest.raises(InputError, match=r"simulate.time_step \(0.01\) must not exceed "
                                         r"simulate.observe_time \(0.005\)"):
        SimConfig(time_step=0.01, observe_time=0.005)
    with pytest.raises(InputError, match=r"simulate.tolerance \(0.5\) must be under the width"):
        SimConfig(mass_bounds=(0.5, 1.0), tolerance=0.5)


def test_heavier_ball_fails_where_lighter_survives():
    grasp = centre_grasp()
    light = run_trial(box(), grasp, 0.02, SimConfig())
    assert light.survived and light.failure is None
    heavy = run_trial(box(), grasp, 2.0, SimConfig())
    assert not heavy.survived and heavy.failure in FAILURES
    # the bisection reports how the lightest ball that broke the grasp did it; a grasp that
    # survives the heaviest ball has no failure
    assert critical_mass(box(), grasp, coarse(mass_bounds=(0.0, 2.0))).failure in FAILURES
    light_only = coarse(mass_bounds=(0.0, 0.02), tolerance=0.005)
    assert critical_mass(box(), grasp, light_only).failure is None


def _in_hand(rotvec=(0.0, 0.0, 0.0), move=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A pose (4, 4) of the object in the hand frame: turned by ``rotvec`` (rad, hand axes) and
    moved by ``move`` (m) from the identity."""
    from scipy.spatial.transform import Rotation

    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = Rotation.from_rotvec(rotvec).as_matrix(), move
    return pose


def test_failure_mode_names_the_motion_past_its_tolerance():
    """In ``panda_grasptarget``'s frame the hand closes along y: a turn about y spins the object
    about the grasp axis, one about x or z tilts it; whichever of move and turn is further past
    its tolerance names the failure. The reference need not be the identity."""
    config = SimConfig(slip_tolerance=0.01, turn_tolerance_deg=10.0)
    ten = np.radians(10.0)
    start = _in_hand((0.1, -0.2, 0.3), (0.01, 0.0, -0.02))
    for rotvec, move, mode in [((0, 1.2 * ten, 0), (0, 0, 0), "spin"),
                               ((1.2 * ten, 0, 0), (0, 0, 0), "tilt"),
                               ((0, 0, -1.2 * ten), (0, 0, 0), "tilt"),
                               ((0.5 * ten, 1.1 * ten, 0), (0, 0, 0), "spin"),
                               ((1.1 * ten, 0.5 * ten, 0), (0, 0, 0), "tilt"),
                               ((0, 1.2 * ten, 0), (0, 0, 0.013), "slip"),
                               ((0, 1.2 * ten, 0), (0, 0, 0.011), "spin")]:
        turned = _in_hand(rotvec) @ start
        turned[:3, 3] = start[:3, 3] + move
        assert failure_mode(start, turned, config) == mode, (rotvec, move)


def test_too_wide_and_palm_collisions_are_never_executed():
    wide = (0.09, 0.02, 0.05)
    result = critical_mass(box(wide), centre_grasp(wide), SimConfig())
    assert not result.feasible and result.critical_mass == 0.0 and result.trials == 1
    tall = (0.03, 0.02, 0.15)
    assert not run_trial(box(tall), centre_grasp(tall), None, SimConfig()).feasible
    # 10 cm box through its centre: the palm would touch, the hand backs off along the approach.
    box5 = (0.03, 0.02, 0.10)
    backed = run_trial(box(box5), centre_grasp(box5), None, SimConfig())
    assert backed.feasible and backed.retreat > 0


def test_non_convex_object_is_decomposed():
    big = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    small = trimesh.creation.icosphere(subdivisions=2, radius=0.015).apply_translation([0, 0, 0.035])
    union = trimesh.boolean.union([big, small])
    assert len(SimObject.from_mesh(union, 0.1).hulls) > 1
    assert len(box().hulls) == 1


def test_friction_follows_the_stability_model():
    config = SimConfig.from_params({"label": {"mu": 0.4, "torsion_k": "1.0e4", "n_max": 15},
                                    "simulate": {"mass_bounds": [0.0, 3.0], "n_jobs": 2}})
    assert config.mu == 0.4 and config.n_max == 15.0 and config.mass_bounds == (0.0, 3.0)
    assert config.pad_spinning == pytest.approx(0.4 / 100.0)


def test_load_mesh_rejects_bad_files(tmp_path):
    with pytest.raises(InputError, match="no such"):
        load_mesh(tmp_path / "missing.obj")
    broken = tmp_path / "broken.stl"
    broken.write_bytes(b"\x00garbage")
    with pytest.raises(InputError):
        load_mesh(broken)
    open_box = trimesh.creation.box(extents=[0.03, 0.03, 0.03])
    open_box.update_faces(np.arange(len(open_box.faces) - 2))
    open_box.export(tmp_path / "open.obj")
    with pytest.raises(InputError, match="watertight"):
        load_mesh(tmp_path / "open.obj")
    mixed = trimesh.creation.box(extents=[0.03, 0.03, 0.03])
    mixed.faces[:6] = mixed.faces[:6, ::-1]  # closed, but half its faces turned inside out
    mixed.export(tmp_path / "mixed.obj")
    with pytest.raises(InputError, match="mixed.obj: has faces wound both ways"):
        load_mesh(tmp_path / "mixed.obj")
    pair = trimesh.util.concatenate([trimesh.creation.box(extents=[0.03] * 3),
                                     trimesh.creation.box(extents=[0.03] * 3).apply_translation([0.1, 0, 0])])
    pair.export(tmp_path / "pair.obj")
    with pytest.raises(InputError, match="pair.obj: holds 2 separate bodies"):
        load_mesh(tmp_path / "pair.obj")
    box_text = trimesh.creation.box(extents=[0.03] * 3).export(file_type="obj")
    first_vertex = next(line for line in box_text.splitlines() if line.startswith("v "))
    (tmp_path / "nan.obj").write_text(box_text.replace(first_vertex, "v 0.015 0.015 nan", 1))
    with pytest.raises(InputError, match="nan.obj: has non-finite vertex coordinates"):
        load_mesh(tmp_path / "nan.obj")
    (tmp_path / "folder.obj").mkdir()
    with pytest.raises(InputError, match=r"folder.obj: not a regular file \(a folder\)"):
        load_mesh(tmp_path / "folder.obj")
    (tmp_path / "noext").write_text(box_text)
    with pytest.raises(InputError, match="noext: has no file extension"):
        load_mesh(tmp_path / "noext")
    (tmp_path / "cloud.xyz").write_text("0 0\n")  # two columns: trimesh says so
    with pytest.raises(InputError, match=r"cloud.xyz: not a readable mesh \(\w+: .+\)"):
        load_mesh(tmp_path / "cloud.xyz")


def test_a_closed_mesh_with_a_zero_area_or_repeated_triangle_is_closed(tmp_path):
    """A triangle over three copies of one vertex, or a triangle listed twice, made a closed
    box read as "not watertight"."""
    box_mesh = trimesh.creation.box(extents=[0.04, 0.03, 0.06])
    zero = trimesh.Trimesh(np.vstack([box_mesh.vertices, box_mesh.vertices[[0, 0, 0]]]),
                           np.vstack([box_mesh.faces, [[8, 9, 10]]]), process=False)
    twice = trimesh.Trimesh(box_mesh.vertices, np.vstack([box_mesh.faces, box_mesh.faces[:1]]),
                            process=False)
    for name, mesh in (("zero.obj", zero), ("twice.obj", twice)):
        mesh.export(tmp_path / name)
        loaded = load_mesh(tmp_path / name)
        assert len(loaded.faces) == 12 and len(loaded.vertices) == 8, name
        assert loaded.volume == pytest.approx(0.04 * 0.03 * 0.06)


def test_a_convex_hull_pybullet_cannot_take_is_one_line(monkeypatch):
    """pybullet's createCollisionShape takes at most MAX_SHAPE_VERTICES vertices in one list,
    and one more fails with no reason given."""
    client = p.connect(p.DIRECT)
    try:
        ring = np.column_stack([np.cos(np.arange(scene.MAX_SHAPE_VERTICES + 1)),
                                np.sin(np.arange(scene.MAX_SHAPE_VERTICES + 1)),
                                np.zeros(scene.MAX_SHAPE_VERTICES + 1)]) * 0.04
        assert p.createCollisionShape(p.GEOM_MESH, vertices=ring[:-1].tolist(),
                                      physicsClientId=client) >= 0
        with pytest.raises(p.error):
            p.createCollisionShape(p.GEOM_MESH, vertices=ring.tolist(), physicsClientId=client)
    finally:
        p.disconnect(client)
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.03)  # 642 vertices, all on the hull
    monkeypatch.setattr(scene, "MAX_SHAPE_VERTICES", 600)
    with pytest.raises(InputError, match="its convex hull has 642 vertices, more than the 600"):
        SimObject.from_mesh(ball, 0.1)


def test_object_masses_outside_what_the_simulation_resolves_are_refused():
    box = trimesh.creation.box(extents=[0.05, 0.05, 0.05])  # 125 cm^3
    assert object_mass(None, box, 700.0, "box.obj") == pytest.approx(0.0875)
    assert object_mass(0.2, box, 700.0, "box.obj") == 0.2
    for mass in (0.003, 1e308, -1.0, 0.0, float("nan")):
        with pytest.raises(InputError, match="^--mass: must be a mass in kg from 0.01 to 1000"):
            object_mass(mass, box, 700.0, "box.obj")
    with pytest.raises(InputError, match=r"^box.obj: weighs 0.00035 kg at generate.density 2.8"):
        object_mass(None, box, 2.8, "box.obj")


@pytest.mark.parametrize("data, problem", [
    ([1, 2], "JSON object"),
    ({"c1": [0, 0, 0], "c2": [1, 0, 0]}, "lacks angle"),
    ({"c1": [0, 0], "c2": [1, 0, 0], "angle": 1.0}, "three numbers"),
    ({"c1": [0, 0, float("nan")], "c2": [1, 0, 0], "angle": 1.0}, "non-finite"),
    ({"c1": [0, 0, 0], "c2": [0, 0, 0], "angle": 1.0}, "coincide"),
    ({"c1": "abc", "c2": [1, 0, 0], "angle": 1.0}, "three numbers"),
    ({"c1": [0, 0, 0], "c2": [1, 0, 0], "angle": True}, "angle must be a number, got true"),
    ({"c1": [0, False, 0], "c2": [1, 0, 0], "angle": 1.0}, "c1 must be a list of three numbers"),
    ({"c1": [0, 0, 0], "c2": ["1", 0, 0], "angle": 1.0}, r'c2 must .* got \["1", 0, 0\]'),
    ({"c1": [0, 0, 0], "c2": [1, 0, 0], "angle": 10**400}, "too large for a float"),
])
def test_grasp_json_is_validated(data, problem):
    with pytest.raises(InputError, match=problem):
        grasp_from_json(data, "g.json")


def test_cli_prints_clean_json(tmp_path, capsys):
    trimesh.creation.box(extents=BOX).apply_translation([0, 0, BOX[2] / 2]).export(tmp_path / "box.obj")
    grasp = write_grasp(tmp_path / "g.json", centre_grasp())
    assert main(["critical-mass", str(tmp_path / "box.obj"), "--grasp", str(grasp), "--json",
                 "--mass", "0.025"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["held"] is True and 0.0 < out["critical_mass"] <= 2.0
    assert out["object_mass"] == 0.025
    assert len(out["pad_offsets"]) == 2 and all(0 <= d < 0.01 for d in out["pad_offsets"])
    # the order: the bisection's own fields first, then the contacts and the failure
    assert list(out)[:2] == ["critical_mass", "held"]
    assert list(out).index("trials") < list(out).index("impact_point") < list(out).index("failure")



def test_cli_repeats_report_the_median_run_and_every_run(tmp_path, capsys):
    trimesh.creation.box(extents=BOX).apply_translation([0, 0, BOX[2] / 2]).export(tmp_path / "box.obj")
    argv = ["critical-mass", str(tmp_path / "box.obj"), "--grasp",
            str(write_grasp(tmp_path / "g.json", centre_grasp())), "--json", "--mass", "0.025"]
    assert main(argv) == 0
    single = json.loads(capsys.readouterr().out)
    assert main([*argv, "--repeats", "3"]) == 0
    out = json.loads(capsys.readouterr().out)
    masses = out["critical_masses"]
    assert len(masses) == 3 and masses[0] == single["critical_mass"]  # the first: as given
    assert out["critical_mass"] == sorted(masses)[1] and out["jitter"] == 1e-6
    assert "critical_masses" not in single
    assert main([*argv[:-3], "--repeats", "2", "--jitter-um", "100"]) == 0
    text = capsys.readouterr().out
    assert "the median of 2 runs" in text and "moved by 100 um" in text
    assert main([*argv, "--repeats", "2", "--jitter-um", "100"]) == 0
    assert json.loads(capsys.readouterr().out)["jitter"] == 1e-4  # not 9.999999999999999e-05


def test_the_median_run_is_one_that_happened():
    assert median_run([0.3, 0.1, 0.2]) == 2
    assert median_run([0.1, 0.2, 0.3, 0.4]) == 1  # the lower of the middle two
    assert median_run([0.2, 0.2, 0.1]) == 0  # the first of a tie
    assert median_run([0.5]) == 0


def test_moved_contacts_move_each_by_the_distance_in_its_own_seeded_direction():
    c1, c2 = np.array([0.02, 0.0, 0.03]), np.array([-0.02, 0.0, 0.03])
    m1, m2 = moved_contacts(c1, c2, 1e-6, np.random.default_rng(3))
    np.testing.assert_array_equal(np.stack([m1, m2]),
                                  np.stack(moved_contacts(c1, c2, 1e-6, np.random.default_rng(3))))
    assert np.linalg.norm(m1 - c1) == pytest.approx(1e-6)
    assert np.linalg.norm(m2 - c2) == pytest.approx(1e-6)
    assert np.linalg.norm((m1 - c1) - (m2 - c2)) > 1e-7  # not one shift of the whole grasp


def _validity_job(name: str, oid: str = "sphere_001"):
    from stablegrasp.sim.experiments import Job

    normal = np.array([1.0, 0.0, 0.0])
    return Job("validity", "sphere", name, oid, 0, np.array([0.02, 0.0, 0.03]), normal,
               np.array([-0.02, 0.0, 0.03]), -normal, (np.pi / 2,), 0.03, 50.0, 0.1)


def test_jittered_moves_only_the_contacts_and_by_the_distance():
    from stablegrasp.sim.experiments import jittered

    jobs = [_validity_job("a"), _validity_job("b")]
    moved = jittered(jobs, 1e-6, np.random.default_rng(0))
    for before, after in zip(jobs, moved):
        for field in ("p1", "p2"):
            step = getattr(after, field) - getattr(before, field)
            assert np.linalg.norm(step) == pytest.approx(1e-6)
        assert (after.name, after.S, after.angles) == (before.name, before.S, before.angles)
        np.testing.assert_array_equal(after.o1, before.o1)
    assert not np.array_equal(moved[0].p1, moved[1].p1)  # each grasp its own draw


def test_repeated_runs_bisect_every_plan_in_one_pass_the_first_as_planned(monkeypatch):
    from stablegrasp.sim import experiments

    passes = []

    def run_jobs(jobs, objects, config, n_jobs):
        passes.append(len(jobs))
        return [{"name": j.name, "p1": j.p1} for j in jobs]

    monkeypatch.setattr(experiments, "run_jobs", run_jobs)
    monkeypatch.setattr(experiments, "add_measures", lambda builder, jobs, results: results)
    jobs = [_validity_job(name) for name in "abc"]
    builder = SimpleNamespace(objects=[None])
    runs = experiments.repeated_runs(builder, jobs, SimConfig(), 2, 3, 1e-6, np.random.default_rng(1))
    assert passes == [9] and len(runs) == 3
    for k, run in enumerate(runs):
        assert [r["name"] for r in run] == ["a", "b", "c"]
        for job, r in zip(jobs, run):
            moved = np.linalg.norm(r["p1"] - job.p1)
            assert moved == 0 if k == 0 else moved == pytest.approx(1e-6)
    assert not np.array_equal(runs[1][0]["p1"], runs[2][0]["p1"])  # each run its own draws


def test_the_median_results_take_each_grasps_median_run_whole_with_every_runs_mass():
    from stablegrasp.sim.experiments import median_results

    runs = [[{"critical_mass": 0.5, "failure": "slip", "feasible": True},
             {"critical_mass": 0.1, "failure": "a", "feasible": True}],
            [{"critical_mass": 0.3, "failure": "spin", "feasible": True},
             {"critical_mass": 0.2, "failure": "b", "feasible": False}],
            [{"critical_mass": 0.4, "failure": "tilt", "feasible": True},
             {"critical_mass": 0.3, "failure": "c", "feasible": True}]]
    merged = median_results(runs)
    assert merged[0] == {**runs[2][0], "critical_masses": [0.5, 0.3, 0.4],
                         "executed_in_every_run": True}
    assert merged[1] == {**runs[1][1], "critical_masses": [0.1, 0.2, 0.3],
                         "executed_in_every_run": False}
    assert median_results(runs[:1])[0]["critical_masses"] == [0.5]


def test_between_runs_takes_the_validity_grasps_executed_in_every_run():
    from stablegrasp.sim.experiments import between_runs

    jobs = [_validity_job(name) for name in "abcd"]
    masses = ([0.1, 0.1], [0.2, 0.3], [0.3, 0.2], [0.0, 0.9])
    rows = [(j, {"critical_masses": list(m), "executed_in_every_run": k < 3})
            for k, (j, m) in enumerate(zip(jobs, masses))]
    rho, sd = between_runs(rows)
    assert rho == pytest.approx(0.5) and sd == pytest.approx(0.05)
    # the fourth grasp, not executed in every run, would have moved both
    assert between_runs([(j, {**r, "executed_in_every_run": True}) for j, r in rows]) != (rho, sd)
    assert between_runs([(j, {**r, "critical_masses": r["critical_masses"][:1]})
                         for j, r in rows]) == (None, None)
    assert between_runs([(j, {**r, "executed_in_every_run": False}) for j, r in rows]) == (None, None)


def test_pad_offsets_are_from_c1_then_c2_whichever_way_the_hand_closed():
    c1, c2 = np.array([0.02, 0.0, 0.03]), np.array([-0.02, 0.0, 0.03])
    near_c1, near_c2 = [0.02, 0.003, 0.03], [-0.02, 0.0, 0.0345]
    for pads in ([near_c1, near_c2], [near_c2, near_c1]):
        assert ContactRecord(pad_points=pads).pad_offsets(c1, c2) == pytest.approx([0.003, 0.0045])
    assert ContactRecord().pad_offsets(c1, c2) is None

def test_cli_bad_input_is_one_line_and_no_stdout(tmp_path, capsys):
    trimesh.creation.box(extents=BOX).export(tmp_path / "box.obj")
    (tmp_path / "bad.json").write_text("{not json", encoding="utf-8")
    grasp = write_grasp(tmp_path / "g.json", centre_grasp())
    for argv in (["critical-mass", str(tmp_path / "none.obj"), "--grasp", str(grasp)],
                 ["critical-mass", str(tmp_path / "box.obj"), "--grasp", str(tmp_path / "bad.json")],
                 ["critical-mass", str(tmp_path / "box.obj"), "--grasp", str(grasp), "--mass", "nan"],
                 ["critical-mass", str(tmp_path / "box.obj"), "--grasp", str(grasp),
                  "--jitter-um", "0"],
                 ["critical-mass", str(tmp_path / "box.obj"), "--grasp", str(grasp),
                  "--jitter-um", "100"],  # without --repeats it would change nothing
                 ["critical-mass", str(tmp_path / "box.obj"), "--grasp", str(grasp),
                  "--repeats", "0"]):
        assert main(argv) == 2
        captured = capsys.readouterr()
        assert captured.out == ""
        assert len(captured.err.strip().splitlines()) == 1


def test_cli_says_when_a_grasp_is_wider_than_the_hand(tmp_path, capsys):
    """No approach angle can help a grasp wider than the Panda opens, so the answer says so
    instead of naming the angles it tried."""
    trimesh.creation.box(extents=[0.1, 0.1, 0.1]).export(tmp_path / "box.obj")
    grasp = tmp_path / "g.json"
    grasp.write_text(json.dumps({"c1": [0.05, 0, 0], "c2": [-0.05, 0, 0], "angle": np.pi / 2}))
    assert main(["critical-mass", str(tmp_path / "box.obj"), "--grasp", str(grasp)]) == 0
    assert ("critical mass: 0.000 kg (held before the ball: no (infeasible for the Panda: the "
            "contacts are 100.0 mm apart, and the hand opens 80 mm))") in capsys.readouterr().out
    assert main(["critical-mass", str(tmp_path / "box.obj"), "--grasp", str(grasp), "--json"]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["held"] is False and answer["feasible_angle"] is None


def test_intuitive_grasp_is_the_narrowest_chord_through_the_centre():
    mesh = trimesh.creation.box(extents=[0.05, 0.02, 0.06])
    mesh.apply_transform(trimesh.transformations.rotation_matrix(0.3, [0, 0, 1]))
    c1, c2 = grasp_sets.intuitive_pair(mesh, np.zeros(3))
    assert np.linalg.norm(c1 - c2) == pytest.approx(0.02, abs=2e-4)
    assert np.allclose((c1 + c2) / 2, 0.0, atol=1e-3)


def test_validity_candidates_span_the_range_of_S_and_fall_back_to_near_ranks():
    rng = np.random.default_rng(0)
    S = rng.random((12, 12))
    S = np.triu(S, 1) + np.triu(S, 1).T
    S[0, 1] = S[1, 0] = 0.0
    points = rng.random((12, 3)) * 0.05
    candidates = grasp_sets.validity_candidates(S, points, 5, tries=4)
    positive = np.sort(S[np.triu_indices(12, 1)])
    positive = positive[positive > 0]
    firsts = [S[ranked[0]] for ranked in candidates]
    assert len(candidates) == 5 and firsts == sorted(firsts)
    assert firsts[0] == positive.min() and firsts[-1] == positive.max()
    # each rank's fallbacks are the nearest ranks of its own share: no pair twice
    every = [pair for ranked in candidates for pair in ranked]
    assert len(set(every)) == len(every) and all(1 <= len(r) <= 4 for r in candidates)
    rank = {value: k for k, value in enumerate(positive)}
    for ranked in candidates:
        distance = [abs(rank[S[pair]] - rank[S[ranked[0]]]) for pair in ranked]
        assert distance == sorted(distance)
    # every fitting pair is someone's candidate when the tries allow
    assert sum(map(len, grasp_sets.validity_candidates(S, points, 5, tries=100))) == len(positive)


def test_validity_grasps_are_executable(monkeypatch):
    """A rank whose pair the Panda cannot execute is taken by the nearest one it can."""
    from stablegrasp.sim import trial

    reachable, worlds = {(1.0, 0.7)}, []

    class FakeWorld:
        def close(self):
            worlds.append("closed")

    monkeypatch.setattr(trial, "build_world", lambda obj, config: FakeWorld())
    monkeypatch.setattr(trial, "carry_goal", lambda obj, config: np.zeros(3))
    # the fake grasp passes its angle on as its rotation, for the fake planner to check
    monkeypatch.setattr(trial, "Grasp", lambda c1, c2, theta: SimpleNamespace(
        center=(c1 + c2) / 2, rotation=theta, width=float(np.linalg.norm(c2 - c1))))
    monkeypatch.setattr(trial.robot, "plan_grasp", lambda world, center, rotation, width, goal,
                        config: (center[0], rotation) in reachable)
    pairs = [(np.array([float(k), 0.02, 0.0]), np.array([float(k), -0.02, 0.0])) for k in range(3)]
    assert trial.first_feasible(None, pairs, (0.5, 0.7), SimConfig()) == (1, 0.7)
    reachable.clear()
    assert trial.first_feasible(None, pairs, (0.5, 0.7), SimConfig()) is None
    assert worlds == ["closed", "closed"]  # one world per call, whatever it tries


def test_validity_grasps_go_to_the_first_objects():
    from stablegrasp.sim.experiments import validity_shares

    assert validity_shares(30, 5, 1) == [30, 0, 0, 0, 0]
    assert validity_shares(30, 4, 4) == [8, 8, 7, 7]
    assert validity_shares(7, 2, 9) == [4, 3]
    assert validity_shares(5, 0, 1) == []


def test_stage_counts_are_integers_and_a_bad_one_is_named():
    from stablegrasp.sim.experiments import STAGE_COUNTS, stage_counts

    sim = load_params()["simulate"]
    assert stage_counts(sim) == {name: sim[name] for name in STAGE_COUNTS}
    assert stage_counts({**sim, "n_jobs": -1, "zero_grasps": 0})["n_jobs"] == -1
    for name, value in (("objects_per_shape", 0), ("validity_grasps", 2.5), ("n_jobs", 0),
                        ("approach_angles", True), ("zero_grasps", -1), ("validity_objects", None)):
        with pytest.raises(InputError, match=rf"^params.yaml: simulate.{name} must be an integer"):
            stage_counts({**sim, name: value})


def test_validity_rho_ranks_within_each_object_with_a_seeded_interval():
    """rho is scipy's Spearman within one object; over several objects the mean of theirs
    weighted by their grasps, never one ranking across objects (a heavier object's grasps all
    hold heavier balls); its bootstrap interval holds it, is repeatable from its seed, and
    narrows with more grasps."""
    from scipy.stats import spearmanr

    from stablegrasp.sim.experiments import pooled_spearman, pooled_spearman_interval

    gen = np.random.default_rng(5)
    x = gen.random(40)
    y = x + gen.normal(0.0, 0.3, 40)
    one = ["a"] * 40
    assert pooled_spearman(list(x), list(y), one) == pytest.approx(spearmanr(x, y).statistic,
                                                                   abs=1e-12)
    # Two objects, each ranked perfectly, the second's masses all below the first's.
    xs, ys = [1.0, 2.0, 3.0, 1.5, 2.5, 3.5], [0.5, 0.6, 0.7, 0.1, 0.2, 0.3]
    objects = ["a"] * 3 + ["b"] * 3
    assert pooled_spearman(xs, ys, objects) == pytest.approx(1.0)
    assert spearmanr(xs, ys).statistic < 0.5
    assert pooled_spearman([1.0, 2.0], [1.0, 2.0], ["a", "a"]) is None  # too few to rank
    # Six grasps ranked perfectly and three ranked backwards: (6 * 1 + 3 * -1) / 9.
    assert pooled_spearman([*range(6), 1.0, 2.0, 3.0], [*range(6), 3.0, 2.0, 1.0],
                           ["a"] * 6 + ["b"] * 3) == pytest.approx(1 / 3)
    assert pooled_spearman([1.0, 2.0, 3.0], [1.0, 1.0, 1.0], ["a"] * 3) is None  # masses all tied
    low, high = pooled_spearman_interval(list(x), list(y), one, np.random.default_rng(1))
    assert low < pooled_spearman(list(x), list(y), one) < high and -1 <= low and high <= 1
    assert pooled_spearman_interval(list(x), list(y), one, np.random.default_rng(1)) == [low, high]
    x4 = gen.random(640)
    low4, high4 = pooled_spearman_interval(list(x4), list(x4 + gen.normal(0.0, 0.3, 640)),
                                           ["a"] * 640, np.random.default_rng(1))
    assert high4 - low4 < (high - low) / 2
    ranked = np.arange(10.0)
    both = pooled_spearman_interval([*ranked, *ranked], [*ranked, *(ranked - 20)],
                                    ["a"] * 10 + ["b"] * 10, np.random.default_rng(1))
    assert both == pytest.approx([1.0, 1.0])
    assert pooled_spearman_interval([1.0, 2.0], [1.0, 2.0], ["a", "a"],
                                    np.random.default_rng(1)) is None


def test_claims_are_checked_on_the_figures_with_the_bisections_resolution():
    from stablegrasp.sim.critical_mass import resolution
    from stablegrasp.sim.experiments import claims

    assert resolution(SimConfig(mass_bounds=(0.0, 2.0), tolerance=0.02)) == 2.0 / 128
    assert resolution(SimConfig(mass_bounds=(0.0, 1.0), tolerance=0.25)) == 0.25

    def shape(network, best, intuitive, rho, interval):
        return {"network": network, "analytic_best": best, "intuitive": intuitive,
                "spearman": rho, "spearman_interval": interval}

    metrics = {"sphere": shape(0.75, 0.70, 0.72, 0.72, [0.5, 0.9]),
               "cylinder": shape(0.40, 0.42, 0.40, 0.40, [0.1, 0.65]),  # ties the intuitive
               "triangular_prism": shape(0.30, 0.60, 0.10, None, None),  # far below the best
               "fig10": [{"longer_holds_more": True, "S_agrees": True},
                         {"longer_holds_more": False, "S_agrees": True}]}
    checked = claims(metrics, 0.015625)
    assert checked["fig10"] == {"boxes": 2, "longer_holds_more": 1, "S_agrees": 2}
    assert checked["spearman"]["met"] == ["sphere"]
    assert checked["spearman"]["interval_below"] == ["cylinder"]
    assert checked["network"]["met"] == ["sphere"]
    assert checked["network"]["within_resolution"] == ["cylinder"]


def test_random_antipodal_pair_is_seeded_and_antipodal():
    from helpers_sim import box_keypoints

    keypoints = box_keypoints()
    points, normals = keypoints[:3].T, keypoints[3:].T
    a = grasp_sets.random_antipodal_pair(points, normals, 0.5, np.random.default_rng(3))
    assert a == grasp_sets.random_antipodal_pair(points, normals, 0.5, np.random.default_rng(3))
    assert np.dot(normals[a[0]], normals[a[1]]) < -0.99


def test_measures_at_the_pads_are_the_model_at_the_contacts_the_hand_made():
    """S and the knock capacity at the pads are the model's at the pads' contacts: the planned S
    where the pads held the planned contacts, lower where they held off the centre of mass, and
    none where nothing was held or struck."""
    from stablegrasp.mechanics import StabilityConfig, pair_labels
    from stablegrasp.sim import experiments

    obj, stability, grasp = box(), StabilityConfig(), centre_grasp()
    normals = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]
    radius = float(np.linalg.norm(BOX) / 2)
    S, eps, _ = pair_labels(grasp.c1, normals[0], grasp.c2, normals[1], center=obj.center_of_mass,
                            mass=obj.mass, config=stability, radius=radius)
    job = experiments.Job("validity", "rectangular_prism", "0-1", "box", 0, grasp.c1,
                          np.asarray(normals[0]), grasp.c2, np.asarray(normals[1]), (np.pi / 2,),
                          radius, S, eps)
    push = {"impact_point": [0.0, BOX[1] / 2, BOX[2] / 2 - 0.01], "impact_normal": [0.0, 1.0, 0.0]}
    held = {**push, "pad_points": [grasp.c1.tolist(), grasp.c2.tolist()], "pad_normals": normals}
    assert experiments.gripped_stability(job, held, obj, stability) == pytest.approx(S)
    assert (experiments.knock_capacity(job, held, obj, stability, gripped=True)
            == pytest.approx(experiments.knock_capacity(job, held, obj, stability)))
    low = {**held, "pad_points": [(grasp.c1 - [0, 0, 0.02]).tolist(),
                                  (grasp.c2 - [0, 0, 0.02]).tolist()]}
    assert 0 < experiments.gripped_stability(job, low, obj, stability) < S
    dropped = {**push, "pad_points": None, "pad_normals": None}
    assert experiments.gripped_stability(job, dropped, obj, stability) is None
    assert experiments.knock_capacity(job, dropped, obj, stability, gripped=True) is None
    assert experiments.knock_capacity(job, {**held, "impact_point": None}, obj, stability) is None
    # the box's centre of mass is on the centred grasp line; contacts 2 and 1 cm higher leave it
    # hanging, 13.5 mm below the tilted line along its perpendicular (offset (-15, 0, -20) mm,
    # 0.65 of the axis (-30, 0, -10) mm off it)
    assert experiments.hang_depth(job, obj) == pytest.approx(0.0, abs=1e-12)
    high = experiments.Job(**{**job.__dict__, "p1": grasp.c1 + [0, 0, 0.02],
                              "p2": grasp.c2 + [0, 0, 0.01]})
    assert experiments.hang_depth(high, obj) == pytest.approx(0.0135)
    assert experiments.hang_depth(job, box(BOX * [1, 1, 2])) == pytest.approx(-BOX[2] / 2)
    # about the centred grasp line (the x axis through the centre) the box's inertia is
    # m (ly^2 + lz^2) / 12; a parallel line 10 mm across and 20 mm above it adds m d^2
    along_x = obj.mass * (BOX[1] ** 2 + BOX[2] ** 2) / 12
    assert experiments.spin_inertia(job, obj) == pytest.approx(along_x)
    shifted = experiments.Job(**{**job.__dict__, "p1": grasp.c1 + [0, 0.01, 0.02],
                                 "p2": grasp.c2 + [0, 0.01, 0.02]})
    assert experiments.spin_inertia(shifted, obj) == pytest.approx(
        along_x + obj.mass * (0.01 ** 2 + 0.02 ** 2))


@pytest.mark.slow
def test_stage_writes_metrics_deterministically(tmp_path, monkeypatch):
    from stablegrasp.params import load_params
    from stablegrasp.sim import experiments

    class StubPredictor:
        def predict(self, points, top):
            assert points.shape[1] == 3 and top == 1
            return [centre_grasp(theta=1.4)]

    monkeypatch.setattr(experiments, "FIG10", experiments.FIG10[1:2])
    monkeypatch.setattr(experiments, "_load_predictor", lambda paths, seed: StubPredictor())
    params = load_params()
    params["simulate"].update(objects_per_shape=1, validity_grasps=3, zero_grasps=1,
                              mass_bounds=[0.0, 1.0], tolerance=0.25, approach_angles=3,
                              literal_measure=True, repeats=2)
    texts = []
    for run in ("a", "b"):
        paths = experiments.Paths.under(write_dataset(tmp_path / run))
        metrics = experiments.simulate(params, paths)
        texts.append(paths.metrics.read_text())
        assert (paths.figures / "film_strip.png").is_file()
        assert (paths.figures / "critical_mass.png").is_file()
        rows = list(csv.DictReader(io.StringIO((paths.figures / "grasps.csv").read_text())))
        assert len(rows) == 4 + 3 + 1 + 2
        # the paper's literal measure, asked for, is taken of the validity pairs and only of them
        assert all((row["literal"] != "") == (row["group"] == "validity") for row in rows)
        # two runs of every grasp, the row's critical mass the median (the lower) one's
        for row in rows:
            masses = [float(m) for m in row["critical_masses"].split()]
            assert len(masses) == 2 and float(row["critical_mass"]) == pytest.approx(min(masses))
    assert texts[0] == texts[1]
    entry = metrics["rectangular_prism"]
    assert entry["network"] > 0 and entry["analytic_best"] is not None
    assert entry["analytic_best_S"] > 0 and "intuitive_S" in entry
    assert entry["validity_grasps"] == 3 and entry["zero_grasps"] == 1
    assert 0 <= entry["zero_held"] <= 1 and "spearman_with_zero" in entry
    assert {"spearman", "spearman_interval", "spearman_epsilon", "spearman_literal",
            "spearman_gripped", "spearman_knock", "spearman_knock_gripped",
            "spearman_hang", "spearman_spin_inertia"} <= set(entry)
    assert set(entry["validity_failures"]) == set(FAILURES)
    assert sum(entry["validity_failures"].values()) <= entry["validity_feasible"]
    assert [row["index"] for row in metrics["fig10"]] == [2]
    assert set(metrics["fig10"][0]) >= {"short", "long", "paper", "size"}
    assert all(metrics["fig10"][0][span]["failure"] in (None, *FAILURES) for span in ("short", "long"))
    assert metrics["fig10"][0]["long"]["spin_inertia"] > 0
    assert len(metrics["fig10"][0]["long"]["pad_point_counts"]) == 2
    assert len(metrics["fig10"][0]["long"]["critical_masses"]) == 2
    assert metrics["runs"] == {"repeats": 2, "jitter": 1e-6}
    assert {"spearman_between_runs", "critical_mass_sd"} <= set(entry)


def test_stage_takes_no_literal_measure_when_the_flag_is_absent(tmp_path, monkeypatch):
    """``simulate.literal_measure`` left out of the params means off: the jobs reach the
    simulation without the paper's literal measure, which is never computed."""
    from stablegrasp.sim import experiments

    class Reached(Exception):
        pass

    def run_jobs(jobs, *args):
        assert jobs and all(j.literal is None for j in jobs)
        raise Reached

    monkeypatch.setattr(experiments, "FIG10", experiments.FIG10[1:2])
    centred = SimpleNamespace(predict=lambda points, top: [centre_grasp()])
    monkeypatch.setattr(experiments, "_load_predictor", lambda paths, seed: centred)
    monkeypatch.setattr(experiments, "literal_measures", lambda *args: pytest.fail("taken"))
    monkeypatch.setattr(experiments, "run_jobs", run_jobs)
    params = load_params()
    params["simulate"].update(objects_per_shape=1, validity_grasps=3, zero_grasps=1,
                              approach_angles=3)
    del params["simulate"]["literal_measure"]
    with pytest.raises(Reached):
        experiments.simulate(params, experiments.Paths.under(write_dataset(tmp_path)))


def test_cli_reads_predict_output_and_stands_the_mesh_on_the_table(tmp_path, capsys):
    """predict's whole --json output is accepted (its top grasp), and a mesh anywhere (here
    centred at the origin, in the table, and 150 m away) is moved with its grasp to stand on the
    table at the origin, the shift reported and the points given back in the mesh's frame."""
    results = []
    for where in ([0.0, 0.0, 0.0], [150.0, -40.0, 0.0]):
        trimesh.creation.box(extents=BOX).apply_translation(where).export(tmp_path / "box.obj")
        top = {"c1": [where[0] + BOX[0] / 2, where[1], 0.0],
               "c2": [where[0] - BOX[0] / 2, where[1], 0.0], "angle": np.pi / 2}
        far = {**top, "c1": [where[0] + 0.3, where[1], 0.0]}
        (tmp_path / "pred.json").write_text(json.dumps({"grasps": [top, far]}), encoding="utf-8")
        argv = ["critical-mass", str(tmp_path / "box.obj"), "--grasp", str(tmp_path / "pred.json"),
                "--json", "--mass", "0.025"]
        assert main(argv) == 0
        out = json.loads(capsys.readouterr().out)
        np.testing.assert_allclose(out["table_shift"], [-where[0], -where[1], BOX[2] / 2], atol=1e-9)
        if not any(where):
            assert not np.signbit(out["table_shift"]).any()  # printed as 0.0, not -0.0
        # points come back in the user's frame: the box spans z in [-3, 3] cm, pads at x = +-1.5 cm
        assert abs(out["impact_point"][2]) < BOX[2] / 2
        assert all(abs(z) < BOX[2] / 2 and abs(abs(x - where[0]) - BOX[0] / 2) < 2e-3
                   for x, _, z in out["pad_points"])
        assert out["held"] is True and out["critical_mass"] > 0.0
        results.append(out["critical_mass"])
    assert results[0] == results[1]


@pytest.mark.parametrize("grasp, problem", [
    ({"c1": [0.3, 0.0, 0.0], "c2": [-BOX[0] / 2, 0.0, 0.0], "angle": 1.5}, "c1 lies 2.. mm from"),
    ({"c1": [BOX[0] / 2, 0.0, 0.0], "c2": [-BOX[0] / 2, 0.0, 0.0], "angle": 4.0}, r"angle must be in \[0, pi\]"),
    ({"grasps": []}, "non-empty list"),
    ({"c1": [1e308, 0.0, 0.0], "c2": [-BOX[0] / 2, 0.0, 0.0], "angle": 1.5},
     "c1 lies more than 1000 km from"),
])
def test_cli_refuses_grasps_off_the_mesh_or_from_below(tmp_path, capsys, grasp, problem):
    trimesh.creation.box(extents=BOX).export(tmp_path / "box.obj")
    (tmp_path / "g.json").write_text(json.dumps(grasp), encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning would be a second line on stderr
        assert main(["critical-mass", str(tmp_path / "box.obj"), "--grasp", str(tmp_path / "g.json")]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and re.search(problem, captured.err)


def test_mesh_in_millimetres_is_refused(tmp_path):
    trimesh.creation.box(extents=np.asarray(BOX) * 1000).export(tmp_path / "mm.obj")
    with pytest.raises(InputError, match="millimetres"):
        load_mesh(tmp_path / "mm.obj")


def test_torsion_probe_finds_where_the_pinch_gives_way():
    """More pad spinning friction (smaller k) resists more torque about the grasp axis; a grasp
    wider than the hand cannot be probed."""
    from stablegrasp.sim.probe import torsion_capacity

    size = np.array([0.06, 0.04, 0.06])
    grasp = centre_grasp(size, axis=1)
    weak = torsion_capacity(box(size, 0.1), grasp, SimConfig(torsion_k=1.0e6), max_torque=1.0)
    strong = torsion_capacity(box(size, 0.1), grasp, SimConfig(torsion_k=1.0e4), max_torque=1.0)
    assert weak is not None and strong is not None and 0 < weak < strong < 1.0
    with pytest.raises(ValueError, match="infeasible"):
        torsion_capacity(box([0.09, 0.02, 0.06]), centre_grasp([0.09, 0.02, 0.06]), SimConfig())


def test_a_hull_reaches_pybullet_as_one_list_however_many_worlds(monkeypatch):
    """pybullet keeps a reference to the vertex list of every collision shape after its world is
    closed, so each world of the same object must get the same list (one leak per hull and
    process, not one per trial) with the same vertices."""
    given = []
    create = p.createCollisionShape

    def recording(*args, **kwargs):
        if "vertices" in kwargs:
            given.append(kwargs["vertices"])
        return create(*args, **kwargs)

    monkeypatch.setattr(p, "createCollisionShape", recording)
    obj = box(BOX)
    for _ in range(3):
        build_world(obj, SimConfig()).close()
    assert len(given) == 3 and given[0] is given[1] is given[2]
    assert np.array_equal(given[0], obj.hulls[0] - obj.center_of_mass)
    other = box(BOX * 2)
    build_world(other, SimConfig()).close()
    assert given[3] is not given[0] and len(given[3]) == len(other.hulls[0])


def test_cone_friction_switch_reaches_pybullet():
    """pybullet's cone friction (the default) locks a light pinch against torsion (a 25 g box of
    Fig. 10 holds 1 N m, documented in ``scene``); with ``cone_friction`` off it gives way."""
    from stablegrasp.sim.probe import torsion_capacity

    size = np.array([0.03, 0.02, 0.06])
    grasp = centre_grasp(size, axis=1)
    light = box(size, 0.0252)
    assert torsion_capacity(light, grasp, SimConfig(), max_torque=1.0) is None
    unlocked = torsion_capacity(light, grasp, SimConfig(cone_friction=False), max_torque=1.0)
    assert unlocked is not None and unlocked < 0.5


def test_zero_candidates_draw_disjoint_pairs_the_model_says_cannot_hold():
    """Only pairs with S = 0 that fit the hand and are two-contact wide, each used once, in a
    seeded order."""
    from stablegrasp.params import rng

    gen = np.random.default_rng(0)
    points = gen.uniform(-0.05, 0.05, size=(12, 3))
    S = gen.uniform(0, 1, size=(12, 12)) * (gen.uniform(size=(12, 12)) < 0.3)
    S = np.triu(S, 1) + np.triu(S, 1).T
    lists = grasp_sets.zero_candidates(S, points, 4, 3, rng(1, "zero"))
    pairs = [pair for ranked in lists for pair in ranked]
    assert len(lists) == 4 and all(len(ranked) == 3 for ranked in lists)
    assert len(set(pairs)) == len(pairs)
    for i, j in pairs:
        width = np.linalg.norm(points[i] - points[j])
        assert S[i, j] == 0 and grasp_sets.ZERO_MIN_WIDTH <= width <= grasp_sets.MAX_WIDTH
    assert lists == grasp_sets.zero_candidates(S, points, 4, 3, rng(1, "zero"))
    qualifying = sum(1 for i in range(12) for j in range(i + 1, 12) if S[i, j] == 0
                     and grasp_sets.ZERO_MIN_WIDTH <= np.linalg.norm(points[i] - points[j])
                     <= grasp_sets.MAX_WIDTH)
    assert sum(map(len, grasp_sets.zero_candidates(S, points, 100, 3, rng(1, "zero")))) == qualifying


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.17, 1.0, 3.1, np.pi])
def test_pose_change_is_scipys_angle_and_the_distance(angle):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(7)
    a, b = np.eye(4), np.eye(4)
    a[:3, :3] = Rotation.random(random_state=1).as_matrix()
    b[:3, :3] = a[:3, :3] @ Rotation.from_rotvec(angle * np.array([0.6, 0.0, 0.8])).as_matrix()
    a[:3, 3], b[:3, 3] = rng.normal(size=3), rng.normal(size=3)
    moved, turned = pose_change(a, b)
    assert moved == pytest.approx(np.linalg.norm(b[:3, 3] - a[:3, 3]), rel=1e-15)
    assert turned == pytest.approx(angle, rel=1e-6, abs=1e-15)


def test_object_in_hand_is_the_hand_frame_inverse_times_the_object_pose():
    from scipy.spatial.transform import Rotation

    obj, config = box(), SimConfig()
    world = build_world(obj, config)
    try:
        grasp_and_carry(world, obj, centre_grasp(BOX), config)
        pos, quat = p.getLinkState(world.robot, robot.GRASP_LINK, computeForwardKinematics=True,
                                   physicsClientId=world.client)[4:6]
        hand = np.eye(4)
        hand[:3, :3], hand[:3, 3] = Rotation.from_quat(quat).as_matrix(), pos
        np.testing.assert_allclose(object_in_hand(world), np.linalg.inv(hand) @ world.object_pose(),
                                   atol=1e-12)
    finally:
        world.close()


@pytest.mark.parametrize("change, problem", [
    ({"inertia": None}, "needs inertia"),
    ({"inertia": [[1, 0, 0], [0, 1, 0]]}, "needs inertia"),
    ({"inertia": [[float("nan"), 0, 0], [0, 1, 0], [0, 0, 1]]}, "inertia must be finite"),
    ({"mass": None}, "needs center_of_mass"),
])
def test_a_simulated_object_needs_its_whole_record(tmp_path, change, problem):
    from stablegrasp.sim.experiments import recorded_object

    mesh = trimesh.creation.box(extents=(0.04, 0.05, 0.06))
    meta = {"kind": "rectangular_prism", "mass": 0.1, "center_of_mass": [0.0, 0.0, 0.0],
            "inertia": np.eye(3).tolist()}
    save_json(tmp_path / "meta.json", meta)
    assert recorded_object(mesh, tmp_path / "meta.json").mass == pytest.approx(0.1)
    save_json(tmp_path / "meta.json", {k: v for k, v in {**meta, **change}.items() if v is not None})
    with pytest.raises(InputError, match=f"^{tmp_path / 'meta.json'}: {problem}"):
        recorded_object(mesh, tmp_path / "meta.json")


def test_simulate_runs_without_a_model_but_not_with_a_broken_one(tmp_path):
    from stablegrasp.sim.experiments import Paths, _load_predictor

    paths = Paths.under(tmp_path)
    assert _load_predictor(paths, load_params()) is None
    paths.models.mkdir(parents=True)
    (paths.models / "l2g.pt").write_bytes(b"not a model")
    with pytest.raises(InputError, match=r"models/l2g\.json: no such file"):
        _load_predictor(paths, load_params())


def test_cli_names_an_angle_at_which_an_infeasible_grasp_is_feasible(tmp_path, capsys):
    """From straight above, the hand cannot reach the middle of a 25 cm rod (it would meet the
    rod's top); from the side it can. The answer says so, and at that angle the rod is held."""
    trimesh.creation.cylinder(radius=0.008, height=0.25).export(tmp_path / "rod.obj")
    grasp = {"c1": [0.008, 0.0, 0.0], "c2": [-0.008, 0.0, 0.0], "angle": np.pi / 2}
    (tmp_path / "g.json").write_text(json.dumps(grasp), encoding="utf-8")
    argv = ["critical-mass", str(tmp_path / "rod.obj"), "--grasp", str(tmp_path / "g.json"),
            "--mass", "0.05"]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["feasible"] is False and out["held"] is False and out["critical_mass"] == 0.0
    theta = out["feasible_angle"]
    assert theta is not None and abs(theta - np.pi / 2) > 0.1
    assert main(argv) == 0
    assert f"feasible at angle {theta:.4f}" in capsys.readouterr().out
    (tmp_path / "g.json").write_text(json.dumps({**grasp, "angle": theta}), encoding="utf-8")
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["feasible"] is True and out["held"] is True and "feasible_angle" not in out
