"""Atomic writes leave no partial file; readers never unpickle."""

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
