"""Random streams derive from base.seed and names only; params.yaml is checked as it is read."""

import re
from fnmatch import fnmatchcase

import numpy as np
import pytest
import yaml

from stablegrasp.errors import InputError
from stablegrasp.params import (OPTIONAL, ORDERS, PARAMS_FILE, REQUIRED, REQUIRED_GROUPS,
                                RULES, STAGE_COUNTS, choice_rules, find_root, int_seed,
                                load_params, required_keys, rng, values_at)


def test_streams_are_repeatable_and_independent():
    a = rng(7, "generate", "sphere_000").random(5)
    assert np.array_equal(a, rng(7, "generate", "sphere_000").random(5))
    assert not np.array_equal(a, rng(7, "generate", "sphere_001").random(5))
    assert not np.array_equal(a, rng(8, "generate", "sphere_000").random(5))
    assert int_seed(7, "train") == int_seed(7, "train") != int_seed(7, "pretrain")
    assert 0 <= int_seed(7, "train") < 2**31


def test_repository_params_have_a_group_per_stage():
    params = load_params(PARAMS_FILE)
    assert isinstance(params["base"]["seed"], int)
    for group in ("generate", "keypoints", "label"):
        assert isinstance(params[group], dict)


def test_bad_params_file_is_one_line(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("base: [unclosed\n")
    with pytest.raises(InputError, match="params.yaml: not valid YAML") as err:
        load_params(path)
    assert "\n" not in str(err.value)
    path.write_text("- 1\n")
    with pytest.raises(InputError, match="'base' group"):
        load_params(path)


def test_root_is_the_checkout_of_the_working_directory(tmp_path, monkeypatch):
    copy = tmp_path / "workspace"
    (copy / "stages").mkdir(parents=True)
    (copy / "dvc.yaml").write_text("stages: {}\n")
    (copy / "params.yaml").write_text("base: {seed: 1}\n")
    monkeypatch.chdir(copy / "stages")
    assert find_root() == copy
    monkeypatch.chdir(tmp_path)
    assert (find_root() / "src" / "stablegrasp" / "params.py").is_file()


def _with(key: str, value) -> dict:
    """The repository's params with the dotted ``key`` set to ``value``."""
    params = load_params(PARAMS_FILE)
    *groups, name = key.split(".")
    group = params
    for part in groups:
        group = group[part]
    group[name] = value
    return params


@pytest.mark.parametrize("key, value, problem", [
    ("generate.n_jobs", "two", "generate.n_jobs must be an integer >= 1 and <= 1024 (or -1: every core), got 'two'"),
    ("generate.objects_per_shape", 0, "generate.objects_per_shape must be an integer >= 1, got 0"),
    ("generate.points", 2000.5, "generate.points must be an integer >= 1"),
    ("base.seed", -1, "base.seed must be an integer >= 0, got -1"),
    ("keypoints.count", True, "keypoints.count must be an integer >= 2, got True"),
    ("generate.density", 0, "generate.density must be a number > 0, got 0"),
    ("train.lr", "fast", "train.lr must be a number > 0, got 'fast'"),
    ("train.weight_decay", -1e-4, "train.weight_decay must be a number >= 0"),
    ("train.match_radius", ".inf", "train.match_radius must be a number >= 0"),
    ("label.n_jobs", None, "label.n_jobs must be an integer >= 1"),
    # joblib and torch tried to start them all (10^20: torch's overflow when train started)
    ("train.threads", 10**20, "train.threads must be an integer >= 0 and <= 1024, got 100000000000000000000"),
    ("train.num_workers", 4096, "train.num_workers must be an integer >= 0 and <= 1024, got 4096"),
    ("simulate.n_jobs", 1025,
     "simulate.n_jobs must be an integer >= 1 and <= 1024 (or -1: every core), got 1025"),
    # the stability model's numbers, which only label's own config had checked
    ("label.mu", None, "label.mu must be a number > 0, got None"),
    ("label.torsion_alpha", 0.5, "label.torsion_alpha must be a number >= 1, got 0.5"),
    ("label.torque_length", "span",
     "label.torque_length must be a number >= 1e-06 or one of object_radius, grasp_span, got 'span'"),
    ("label.torque_length", 0, "label.torque_length must be a number >= 1e-06 or one of"),
    # helper-38: a subnormal length overflowed the moments' scale (a LinAlgError in label)
    ("label.torque_length", 1e-310, "label.torque_length must be a number >= 1e-06 or one of"),
    ("label.n_directions", 8, "label.n_directions must be an integer >= 16 and <= 1048576, got 8"),
    ("label.mu", 10**400, "label.mu must be a number > 0, got 1000"),  # was an OverflowError
    ("label.backend", "ray", "label.backend must be one of loky, dask, got 'ray'"),
    # numpy's 48 GiB traceback for 2^30 directions; open3d's C++ error for a huge image
    ("label.n_directions", 2**20 + 1,
     "label.n_directions must be an integer >= 16 and <= 1048576, got 1048577"),
    ("generate.cameras.width", 240_000,
     "generate.cameras.width must be an integer >= 1 and <= 4096, got 240000"),
    # an address for a dask cluster, or nothing: a number or a list used to reach the handshake
    ("label.scheduler", 8786, "label.scheduler must be a string (empty: none), got 8786"),
    ("label.scheduler", ["tcp://a:8786"], "label.scheduler must be a string (empty: none)"),
    # open3d's normal estimation crashed the process on 0 neighbours
    ("generate.normal_neighbours", 0, "generate.normal_neighbours must be an integer >= 3, got 0"),
    ("generate.sizes.cylinder.height", [0.12, 0.04],
     "generate.sizes.cylinder.height must be two numbers [low, high], low <= high, > 0"),
    ("generate.sizes.sphere.radius", 0.02, "generate.sizes.sphere.radius must be two numbers"),
    ("generate.cameras.fov_deg", 180, "generate.cameras.fov_deg must be a number > 0 and < 180"),
    ("generate.cameras.elevation_deg", -10.0, "generate.cameras.elevation_deg must be a number > 0"),
    # text is not a flag: 'false' used to count as true
    ("label.gravity", "false", "label.gravity must be true or false, got 'false'"),
    ("predict.refine", "no way", "predict.refine must be true or false"),
    ("train.augment.rotate_z", 1, "train.augment.rotate_z must be true or false, got 1"),
    ("pretrain.scale", [0.8], "pretrain.scale must be two numbers [low, high]"),
    ("pretrain.crop", 1.0, "pretrain.crop must be a number >= 0 and < 1, got 1.0"),
    ("train.lr_gamma", "abc", "train.lr_gamma must be a number > 0 and <= 1, got 'abc'"),
    ("train.loss_weights.projection", float("nan"), "train.loss_weights.projection must be a number >= 0"),
    ("train.split.val", -0.1, "train.split.val must be a number >= 0 and <= 1"),
    ("train.registered_model", "", "train.registered_model must be a non-empty string, got ''"),
    ("evaluate.success_threshold", 90, "evaluate.success_threshold must be a number >= 0 and <= 1"),
    ("predict.coarse_directions", 0, "predict.coarse_directions must be an integer >= 1, got 0"),
    # speed.json used to get NaN and an empty table
    ("speed.source", "bogus", "speed.source must be one of sampled, stitched, got 'bogus'"),
    ("train.cloud_source", ["stitched"], "train.cloud_source must be one of sampled, stitched"),
    ("simulate.literal_measure", "yes", "simulate.literal_measure must be true or false, got 'yes'"),
    ("simulate.repeats", 0, "simulate.repeats must be an integer >= 1, got 0"),
    ("simulate.jitter_um", 0, "simulate.jitter_um must be a number > 0 and <= 1000"),
    ("simulate.jitter_um", 5000, "simulate.jitter_um must be a number > 0 and <= 1000"),
    # numpy's "Maximum allowed size exceeded" tracebacks when their stage started (and memory
    # far past a million faces a mesh)
    ("generate.mesh.sections", 4096, "generate.mesh.sections must be an integer >= 3 and <= 1024"),
    ("generate.mesh.sphere_subdivisions", 12,
     "generate.mesh.sphere_subdivisions must be an integer >= 1 and <= 8, got 12"),
    ("generate.cameras.count", 10**20, "generate.cameras.count must be an integer >= 1 and <= 64"),
    ("predict.centroid_lines", 10**20, "predict.centroid_lines must be an integer >= 0 and <= 3600"),
    ("predict.search_moves", 10**20, "predict.search_moves must be an integer >= 1 and <= 360"),
    # helper-43: a dome 10^-12 of the other overflowed trimesh's vertex merge (a leaking mesh)
    ("generate.sizes.two_hemispheres.radius_ratio", [1e-12, 2e-12],
     "generate.sizes.two_hemispheres.radius_ratio must be two numbers [low, high], low <= high, "
     ">= 0.01 and <= 1"),
])
def test_a_value_the_stages_read_unchecked_is_checked_when_read(tmp_path, key, value, problem):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(_with(key, value)))
    with pytest.raises(InputError) as err:
        load_params(path)
    assert str(err.value).startswith(f"{path}: {problem}")
    assert "\n" not in str(err.value)


def test_values_that_must_come_in_order_are_checked_together(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(_with("train.negative_ratio", 0.95)))
    with pytest.raises(InputError) as err:
        load_params(path)
    assert str(err.value) == (f"{path}: train.negative_ratio (0.95) must not exceed "
                              "train.positive_ratio (0.9): a pair would be both a positive and a "
                              "negative")
    path.write_text(yaml.safe_dump(_with("train.negative_ratio", 0.9)))  # equal: disjoint
    assert load_params(path)["train"]["negative_ratio"] == 0.9


def test_the_depth_images_pixels_are_bounded_together(tmp_path):
    """Each side within MAX_IMAGE_SIDE and the count within MAX_CAMERAS, but 64 images of
    4096 x 4096 would want about 100 GB a generate worker (four took it to 6.9 GB)."""
    params = _with("generate.cameras.count", 64)
    params["generate"]["cameras"].update(width=4096, height=4096)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    with pytest.raises(InputError) as err:
        load_params(path)
    assert str(err.value) == (f"{path}: generate.cameras asks for 1073741824 pixels in all (count "
                              "x width x height), over 67108864: four images of 4096 x 4096, "
                              "which take a generate worker to about 7 GB")
    params["generate"]["cameras"]["count"] = 4  # the four of the widest: taken
    path.write_text(yaml.safe_dump(params))
    assert load_params(path)["generate"]["cameras"]["width"] == 4096


@pytest.mark.parametrize("key, value, problem", [
    # helper-34: each was taken, and quietly gave another result
    ("simulate.observe_time", 0.002, "simulate.time_step (0.004166666666666667) must not exceed "
     "simulate.observe_time (0.002): the watch after the impact would last no step"),
    ("simulate.roll_timeout", 0.002, "must not exceed simulate.roll_timeout (0.002)"),
    ("simulate.tolerance", 2.0, "simulate.tolerance (2.0) must be under the width of "
     "simulate.mass_bounds ([0.0, 2.0]): the bisection would take no step"),
])
def test_values_that_must_come_in_order_quietly_changed_results(tmp_path, key, value, problem):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(_with(key, value)))
    with pytest.raises(InputError, match=re.escape(problem)):
        load_params(path)


@pytest.mark.parametrize("objects, fractions, empty", [
    (8, None, "val"), (2, None, "test"), (1, None, "val and test"),
    (100, {"train": 0.8, "val": 0.2, "test": 0.0}, "test"),
])
def test_a_split_that_leaves_a_part_empty_is_refused_before_generate(tmp_path, objects,
                                                                      fractions, empty):
    """helper-34: with 8 objects a shape, train ran its ten epochs and crashed on no validation."""
    params = _with("generate.objects_per_shape", objects)
    if fractions:
        params["train"]["split"] = fractions
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    with pytest.raises(InputError, match=f"train.split gives {empty} no object of a shape at "
                                         f"generate.objects_per_shape = {objects} "):
        load_params(path)
    path.write_text(yaml.safe_dump(_with("generate.objects_per_shape", 10)))  # the ablations'
    assert load_params(path)["generate"]["objects_per_shape"] == 10


def test_every_rule_names_a_key_of_the_project_params():
    """A rule whose key is misspelt would check nothing: each matches a value of params.yaml."""
    params = load_params(PARAMS_FILE)
    for pattern in [*RULES, *choice_rules(), *(key for pair in ORDERS for key in pair)]:
        assert list(values_at(params, pattern.split("."))), pattern


def test_numbers_as_text_joblibs_minus_one_and_values_at_a_rules_edge_are_accepted(tmp_path):
    params = load_params(PARAMS_FILE)
    params["train"].update(lr="1e-3", match_radius=0)  # YAML 1.1 reads 1e-3 as text
    params["label"].update(n_jobs=-1, n_directions=2**20, scheduler=None)  # None: a local cluster
    del params["generate"]["n_jobs"]  # absent: the stage's default
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    assert load_params(path)["train"]["lr"] == 1e-3  # as a float: every stage reads a number


def test_numbers_as_text_reach_the_stages_as_floats_in_lists_too(tmp_path):
    """helper-34: `voxel_size: 1e-3` passed the rules but was divided as text in generate."""
    params = load_params(PARAMS_FILE)
    params["generate"]["voxel_size"] = "1e-3"
    params["pretrain"]["scale"] = ["8e-1", 1.2]
    params["label"]["torque_length"] = "object_radius"  # a choice, not a number: kept
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    loaded = load_params(path)
    assert loaded["generate"]["voxel_size"] == 1e-3 and loaded["pretrain"]["scale"] == [0.8, 1.2]
    assert loaded["label"]["torque_length"] == "object_radius"
    assert load_params(PARAMS_FILE)["label"]["torsion_k"] == 1e4  # the file's own "1.0e4"


def test_numbers_as_text_under_keys_that_are_no_plain_names_are_read_in_place(tmp_path):
    """helper-35: the conversion split the dotted key again: an int key was a KeyError (the
    size names are generate's to check, ``shapes.check_size_ranges``)."""
    params = load_params(PARAMS_FILE)
    params["generate"]["sizes"]["sphere"][5] = ["1e-2", 0.02]
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    sphere = load_params(path)["generate"]["sizes"]["sphere"]
    assert sphere[5] == [0.01, 0.02] and "5" not in sphere


@pytest.mark.parametrize("key, value, problem", [
    # a misspelt optional key had been read with its default, the value written ignored
    ("label.muu", 0.3, "label.muu is not a key the pipeline reads (did you mean label.mu?)"),
    ("simulate.time_stepp", 1e-3, "(did you mean simulate.time_step?)"),
    ("train.augment.jiter", 0.002, "(did you mean train.augment.jitter?)"),
    ("predict.max_widht", 0.05, "(did you mean predict.max_width?)"),
    ("train.loss_weights.projektion", 1.0, "(did you mean train.loss_weights.projection?)"),
    ("labell", {"mu": 0.3}, "labell is not a key the pipeline reads (did you mean label?)"),
    ("train.lrr", 1e-3, "(did you mean train.lr?)"),
    ("notes", "tried mu 0.3", "notes is not a key the pipeline reads: its value would be ignored"),
    ("label.mu", {"value": 0.3}, "label.mu must be a number > 0, got {'value': 0.3}"),  # its rule's
    # helper-37: a guess of the same name elsewhere had come before a near one beside it
    ("train.epochs", 5, "(did you mean train.max_epochs?)"),
    ("simulate.jitter", 5, "(did you mean simulate.jitter_um?)"),
    ("seed", 5, "(did you mean base.seed?)"),
    ("label.Mu", 0.3, "(did you mean label.mu?)"),
    ("simulate.split", {"train": 0.8}, "(did you mean train.split?)"),
    ("label.mu ", 0.3, "label.'mu ' is not a key the pipeline reads (did you mean label.mu?)"),
    # helper-37: the shared keys, read from train and predict, had been taken here too
    ("evaluate.positive_ratio", 0.7, "(did you mean train.positive_ratio?)"),
])
def test_a_key_the_pipeline_does_not_read_is_refused_with_the_nearest_it_does(tmp_path, key,
                                                                            value, problem):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(_with(key, value)))
    with pytest.raises(InputError) as err:
        load_params(path)
    assert str(err.value).startswith(f"{path}: ") and problem in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("group, name, value, problem", [
    # helper-37: a name with dots had matched as the nested key, and its value was ignored
    (None, "label.mu", 0.3, "the key 'label.mu' has a dot in its name, which no stage reads: "
                            "nest its group (label: and mu: under it)"),
    ("train", "loss_weights.projection", 5, "the key 'loss_weights.projection' in train has a "
                                            "dot in its name"),
    # helper-37: a group that was no mapping had passed, then was a TypeError in its config
    (None, "predict", 0.05, "predict must be a group of keys (such as predict.refine), got 0.05"),
    (None, "evaluate", [1], "evaluate must be a group of keys (such as evaluate.top), got [1]"),
])
def test_a_key_written_so_that_no_stage_would_read_it_is_refused(tmp_path, group, name, value,
                                                                 problem):
    params = load_params(PARAMS_FILE)
    (params if group is None else params[group])[name] = value
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    with pytest.raises(InputError) as err:
        load_params(path)
    assert str(err.value).startswith(f"{path}: {problem}") and "\n" not in str(err.value)


def test_a_key_written_twice_is_refused_but_a_merge_may_be_overridden(tmp_path):
    """helper-37: the second of two label groups had replaced the first in silence."""
    path = tmp_path / "params.yaml"
    text = PARAMS_FILE.read_text(encoding="utf-8")
    path.write_text(text + "label:\n  g: 9.81\n", encoding="utf-8")
    with pytest.raises(InputError) as err:
        load_params(path)
    assert str(err.value) == (f"{path}: not valid YAML: the key 'label' is written twice (lines "
                              f"{text.splitlines().index('label:') + 1} and "
                              f"{len(text.splitlines()) + 1}): the second would replace the first")
    path.write_text(text.replace("\nevaluate:", "\nevaluate:\n  <<: {top: 7}", 1), encoding="utf-8")
    assert load_params(path)["evaluate"]["top"] == load_params(PARAMS_FILE)["evaluate"]["top"]


def test_yaml_nested_too_deeply_is_one_line(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(PARAMS_FILE.read_text(encoding="utf-8") + "notes: " + "[" * 2000
                    + "]" * 2000 + "\n", encoding="utf-8")
    with pytest.raises(InputError) as err:
        load_params(path)
    assert str(err.value) == f"{path}: not valid YAML: nested too deeply"


def test_an_empty_group_holds_no_value_to_ignore(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({**load_params(PARAMS_FILE), "report": {}}))
    assert load_params(path)["report"] == {}


def _without(key: str) -> dict:
    """The repository's params without the dotted ``key``."""
    params = load_params(PARAMS_FILE)
    *groups, name = key.split(".")
    group = params
    for part in groups:
        group = group[part]
    del group[name]
    return params


def test_a_key_the_stages_read_as_it_is_must_be_there(tmp_path):
    """Each was a traceback where a stage read it (generate.points a KeyError, an empty base
    group a TypeError), or a refusal only when its own stage started, after the others' work."""
    path = tmp_path / "params.yaml"
    required = required_keys()
    assert {"base.seed", "generate.points", "keypoints.normal_weight", "simulate.objects_per_shape",
            "speed.source", "train.loss_weights.projection"} <= set(required)
    for key in (*REQUIRED_GROUPS, *required):
        path.write_text(yaml.safe_dump(_without(key)))
        with pytest.raises(InputError) as err:
            load_params(path)
        assert str(err.value) == f"{path}: {key} is missing (the pipeline reads it)"
    for key in REQUIRED_GROUPS:
        path.write_text(yaml.safe_dump(_with(key, None)))
        with pytest.raises(InputError) as err:
            load_params(path)
        assert str(err.value) == f"{path}: {key} must be a group of keys, got null"
    path.write_text(yaml.safe_dump({**load_params(PARAMS_FILE), "base": None}))
    with pytest.raises(InputError) as err:
        load_params(path)
    assert str(err.value) == f"{path}: base must be a group of keys (such as base.seed), got null"


def test_a_key_read_with_a_default_may_be_left_out(tmp_path):
    """The optional keys fall back to their configs' defaults (and the stages' own)."""
    from stablegrasp.evaluation import EvaluationConfig
    from stablegrasp.mechanics.config import StabilityConfig
    from stablegrasp.refinement import RefinementConfig
    from stablegrasp.sim.experiments import repeat_jitter, stage_counts
    from stablegrasp.sim.scene import SimConfig

    params = load_params(PARAMS_FILE)
    params.update(label={}, predict=None, evaluate=None)
    params["simulate"] = {name: params["simulate"][name] for name in STAGE_COUNTS}
    del params["generate"]["n_jobs"]
    params["train"]["augment"] = {}
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    loaded = load_params(path)
    assert StabilityConfig.from_params(loaded["label"]) == StabilityConfig()
    assert SimConfig.from_params(loaded) == SimConfig()
    assert RefinementConfig.from_params(loaded).max_width == RefinementConfig().max_width
    assert EvaluationConfig.from_params(loaded).top == EvaluationConfig().top
    assert stage_counts(loaded["simulate"]) == params["simulate"]
    assert repeat_jitter(loaded["simulate"]) > 0
    assert not any(fnmatchcase(key, pattern) for key in REQUIRED for pattern in OPTIONAL
                   if not key.startswith("simulate."))
