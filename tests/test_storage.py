"""Atomic writes leave no partial file; readers never unpickle."""

import os

import numpy as np
import pytest

from stablegrasp.errors import InputError
from stablegrasp.storage import (atomic_dir, atomic_path, load_json, load_npy, load_npz, regular_file,
                                 save_json, save_npy, save_npz)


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


def test_json_with_an_integer_python_will_not_read_is_one_line(tmp_path):
    (tmp_path / "big.json").write_text('{"mass": ' + "9" * 5000 + "}")
    with pytest.raises(InputError, match=r"big.json: not valid JSON \(Exceeds the limit \(4300 "
                                         r"digits\) for integer string conversion[^;]*\)$"):
        load_json(tmp_path / "big.json")


@pytest.mark.parametrize("reader", [load_json, load_npy, load_npz])
def test_readers_take_only_regular_files(tmp_path, reader):
    """A folder, a pipe (which may never answer) or a device (/dev/zero never ends) is refused
    before it is read."""
    os.mkfifo(tmp_path / "pipe.json")
    (tmp_path / "folder.json").mkdir()
    for path, what in ((tmp_path / "pipe.json", "a device, a pipe or a socket"),
                       ("/dev/zero", "a device, a pipe or a socket"),
                       (tmp_path / "folder.json", "a folder")):
        with pytest.raises(InputError, match=f"not a regular file \\({what}\\)$"):
            reader(path)
    with pytest.raises(InputError, match="missing.json: no such file$"):
        reader(tmp_path / "missing.json")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    with pytest.raises(InputError, match="loop: cannot read: Too many levels of symbolic links"):
        reader(tmp_path / "loop")
    (tmp_path / "ok.json").write_text("{}")
    assert regular_file(tmp_path / "ok.json") == 2


def test_a_forged_npy_shape_is_refused_before_it_is_allocated(tmp_path):
    path = tmp_path / "forged.npy"
    with open(path, "wb") as fh:  # a header for 10**14 points (2.4 PB) before 400 points' bytes
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False,
                                                  "shape": (10**14, 3)})
        fh.write(np.zeros((400, 3)).tobytes())
    with pytest.raises(InputError, match=r"forged.npy: truncated .npy file: its header promises "
                                         r"2400000000000128 bytes \(shape \(100000000000000, 3\)\)"):
        load_npy(path)
    np.save(path, np.zeros((400, 3)))
    path.write_bytes(path.read_bytes()[:-8])  # one float short
    with pytest.raises(InputError, match="truncated .npy file: its header promises 9728 bytes"):
        load_npy(path)


def test_bytes_after_the_array_are_refused_not_ignored(tmp_path):
    """NumPy reads the first array and ignores what follows: a second array saved into the same
    file, say."""
    path = tmp_path / "two.npy"
    with open(path, "wb") as fh:
        np.save(fh, np.zeros((400, 3)))
        np.save(fh, np.ones((400, 3)))
    with pytest.raises(InputError, match=r"two.npy: 9728 bytes follow its array of shape \(400, 3\)"):
        load_npy(path)
    np.save(path, np.zeros((400, 3)))
    assert load_npy(path).shape == (400, 3)


def test_json_nested_too_deeply_is_one_line(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match="deep.json: not valid JSON here \\(nested too deeply\\)$"):
        load_json(path)
