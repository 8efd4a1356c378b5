"""Atomic writes leave no partial file; readers never unpickle, and refuse files that do not fit."""

import numpy as np
import pytest

from stablegrasp.errors import InputError
from stablegrasp.storage import atomic_dir, atomic_path, load_json, load_npy, load_npz, save_json, save_npy, save_npz


def test_npy_round_trip(tmp_path):
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    save_npy(tmp_path / "a.npy", a)
    b = load_npy(tmp_path / "a.npy")
    assert b.dtype == np.float32 and np.array_equal(a, b)


def test_failed_write_keeps_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "x.json"
    save_json(target, {"v": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert load_json(target) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_atomic_dir_replaces_whole_directory(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "stale.txt").write_text("old")
    with atomic_dir(target) as tmp:
        (tmp / "fresh.txt").write_text("new")
    assert [p.name for p in target.iterdir()] == ["fresh.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_pickled_object_array_is_refused(tmp_path):
    path = tmp_path / "evil.npy"
    np.save(path, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match="evil.npy.*pickle"):
        load_npy(path)


def test_text_with_npy_extension_is_refused(tmp_path):
    path = tmp_path / "text.npy"
    path.write_text("1 2 3\n")
    # not taken for a pickle, as NumPy takes a file without the .npy header
    with pytest.raises(InputError, match=r"text.npy: not a NumPy .npy file \(no .npy header"):
        load_npy(path)
    path.write_bytes(b"")
    with pytest.raises(InputError, match="text.npy: the file is empty$"):
        load_npy(path)


def test_input_error_pickles_whole():
    """As joblib's worker processes send it back to the stage."""
    import pickle

    for err in (InputError("a.npy", "the file is empty"), InputError(None, "no file")):
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is InputError and str(back) == str(err)
        assert (back.source, back.problem) == (err.source, err.problem)


def test_npz_and_json_errors_name_the_file(tmp_path):
    save_npz(tmp_path / "ok.npz", S=np.eye(2))
    assert np.array_equal(load_npz(tmp_path / "ok.npz")["S"], np.eye(2))
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="bad.json"):
        load_json(tmp_path / "bad.json")
    with pytest.raises(InputError, match="missing.npz"):
        load_npz(tmp_path / "missing.npz")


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


@pytest.mark.parametrize("change, problem", [
    ({"inertia": None}, "needs inertia"),
    ({"inertia": [[1, 0, 0], [0, 1, 0]]}, "needs inertia"),
    ({"inertia": [[float("nan"), 0, 0], [0, 1, 0], [0, 0, 1]]}, "inertia must be finite"),
    ({"mass": None}, "needs center_of_mass"),
])
def test_a_simulated_object_needs_its_whole_record(tmp_path, change, problem):
    import trimesh

    from stablegrasp.sim.experiments import recorded_object

    mesh = trimesh.creation.box(extents=(0.04, 0.05, 0.06))
    meta = {"kind": "rectangular_prism", "mass": 0.1, "center_of_mass": [0.0, 0.0, 0.0],
            "inertia": np.eye(3).tolist()}
    save_json(tmp_path / "meta.json", meta)
    assert recorded_object(mesh, tmp_path / "meta.json").mass == pytest.approx(0.1)
    save_json(tmp_path / "meta.json", {k: v for k, v in {**meta, **change}.items() if v is not None})
    with pytest.raises(InputError, match=f"^{tmp_path / 'meta.json'}: {problem}"):
        recorded_object(mesh, tmp_path / "meta.json")
