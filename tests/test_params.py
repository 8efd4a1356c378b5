"""Random streams derive from base.seed and names only."""

import numpy as np
import pytest
import yaml

from stablegrasp.errors import InputError
from stablegrasp.params import PARAMS_FILE, find_root, int_seed, load_params, rng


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


@pytest.mark.parametrize("group, key, value, problem", [
    ("generate", "n_jobs", "two", "generate.n_jobs must be an integer >= 1 (or -1: every core), got 'two'"),
    ("generate", "objects_per_shape", 0, "generate.objects_per_shape must be an integer >= 1, got 0"),
    ("generate", "points", 2000.5, "generate.points must be an integer >= 1"),
    ("base", "seed", -1, "base.seed must be an integer >= 0, got -1"),
    ("keypoints", "count", True, "keypoints.count must be an integer >= 2, got True"),
    ("generate", "density", 0, "generate.density must be a number > 0, got 0"),
    ("train", "lr", "fast", "train.lr must be a number > 0, got 'fast'"),
    ("train", "weight_decay", -1e-4, "train.weight_decay must be a number >= 0"),
    ("train", "match_radius", ".inf", "train.match_radius must be a number >= 0"),
    ("label", "n_jobs", None, "label.n_jobs must be an integer >= 1"),
])
def test_a_number_the_stages_read_unchecked_is_checked_when_read(tmp_path, group, key, value, problem):
    params = load_params(PARAMS_FILE)
    params[group][key] = value
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    with pytest.raises(InputError) as err:
        load_params(path)
    assert str(err.value).startswith(f"{path}: {problem}")
    assert "\n" not in str(err.value)


def test_numbers_as_float_reads_them_and_joblibs_minus_one_are_accepted(tmp_path):
    params = load_params(PARAMS_FILE)
    params["train"].update(lr="1e-3", match_radius=0)  # YAML 1.1 reads 1e-3 as text
    params["label"]["n_jobs"] = -1
    del params["generate"]["n_jobs"]  # absent: the stage's default
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    assert load_params(path)["train"]["lr"] == "1e-3"
