"""Random streams derive from base.seed and names only."""

import numpy as np
import pytest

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
