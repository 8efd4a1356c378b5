"""The readers of the files more than one stage reads refuse what does not fit, in one line
naming the file."""

import numpy as np
import pytest

from stablegrasp.errors import InputError
from stablegrasp.storage import save_json, save_npz


@pytest.mark.parametrize("arrays, problem", [
    ({"epsilon": np.zeros((3, 3))}, "lacks S and best_pair"),
    ({"S": np.zeros((2, 2)), "best_pair": np.array([0, 1])}, r"S must be \(3, 3\) for its 3 keypoints, got \(2, 2\)"),
    ({"S": np.zeros((3, 3)), "best_pair": np.array([0, 3])}, "best_pair must be two keypoint indices below 3"),
    ({"S": np.zeros((3, 3)), "best_pair": np.array([0.0, 1.0])}, "best_pair must be two keypoint indices"),
])
def test_a_labels_file_that_does_not_fit_its_keypoints_is_refused(tmp_path, arrays, problem):
    from stablegrasp.layout import read_labels

    save_npz(tmp_path / "stitched.npz", **arrays)
    with pytest.raises(InputError, match=f"^{tmp_path / 'stitched.npz'}: {problem}"):
        read_labels(tmp_path / "stitched.npz", 3)
    save_npz(tmp_path / "good.npz", S=np.eye(3), best_pair=np.array([2, 0]))
    assert read_labels(tmp_path / "good.npz", 3)["S"].shape == (3, 3)


@pytest.mark.parametrize("split, problem", [
    ({"test": 5}, r"expected lists of object ids by part \(train, val, test\)"),
    (["a"], r"expected lists of object ids"),
    ({"train": ["a"], "test": []}, "no 'test' list of object ids"),
    ({"test": ["a", "x1", "x2", "x3", "x4"]}, "test ids not among the objects: x1, x2, x3 and 1 more$"),
])
def test_a_split_that_lists_no_known_test_objects_is_refused(tmp_path, split, problem):
    from stablegrasp.layout import read_split

    save_json(tmp_path / "split.json", split)
    with pytest.raises(InputError, match=f"^{tmp_path / 'split.json'}: {problem}"):
        read_split(tmp_path / "split.json", known={"a", "b"})
    save_json(tmp_path / "split.json", {"train": ["b"], "test": ["a"]})
    assert read_split(tmp_path / "split.json", known={"a", "b"})["test"] == ["a"]


@pytest.mark.parametrize("index, problem", [
    ([{"id": "a", "kind": "sphere"}], r'expected \{"objects": \[\{"id": \.\.\., "kind": \.\.\.\}, \.\.\.\]\}'),
    ({"objects": 5}, r'expected \{"objects"'),
    ({"objects": [{"id": 3, "kind": "sphere"}]}, r'expected \{"objects"'),
    ({"objects": [{"id": "a"}]}, r'expected \{"objects"'),
    ({"objects": [{"id": "../a", "kind": "sphere"}]}, r"object id '\.\./a' is not a plain folder name"),
    ({"objects": [{"id": "..", "kind": "sphere"}]}, r"object id '\.\.' is not a plain folder name"),
    ({"objects": [{"id": "a", "kind": "cube"}]}, "unknown kind 'cube' \\(the shapes: sphere, "),
    ({"objects": [{"id": "a", "kind": "sphere"}, {"id": "a", "kind": "cylinder"}]},
     "object id 'a' is listed more than once"),
])
def test_an_index_that_is_not_a_list_of_objects_of_known_shapes_is_refused(tmp_path, index, problem):
    from stablegrasp.layout import read_index

    save_json(tmp_path / "index.json", index)
    with pytest.raises(InputError, match=f"^{tmp_path / 'index.json'}: {problem}"):
        read_index(tmp_path / "index.json")
    good = [{"id": "sphere_000", "kind": "sphere"}, {"id": "cylinder_000", "kind": "cylinder"}]
    save_json(tmp_path / "index.json", {"objects": good})
    assert read_index(tmp_path / "index.json") == good
