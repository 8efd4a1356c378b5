"""Hardening: malformed files never crash the loaders or the ``predict``, ``label`` and
``critical-mass`` commands.

Hypothesis draws broken inputs (NaN and inf, wrong shapes, empty, too few points, absurd
coordinates, text with an array's extension, truncated or garbled ``.ply``/``.pcd``/meshes, bad
grasp JSON) and pickled object arrays whose loading would create a marker file. Each must end in
exactly one line on stderr naming the file, a non-zero exit code, nothing on stdout, no file
written (the working directory and the input's folder unchanged) and the marker never created.
The commands run in-process through :func:`stablegrasp.cli.main` (heavy imports stay cached), and
a few as real subprocesses of the installed ``stablegrasp`` to prove no traceback and no C-library
noise reaches the terminal.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from helpers_inference import SMALL_CONFIG, box_cloud, build_network, save_model
from stablegrasp.cli import main
from stablegrasp.errors import InputError
from stablegrasp.loader import MAX_EXTENT_M, MIN_EXTENT_M, MIN_POINTS, load_cloud, load_cloud_array
from stablegrasp.storage import load_json, load_npy, load_npz

#: Hypothesis settings of every fuzz test here: few examples, since a CLI call costs ~10-100 ms.
FUZZ = settings(max_examples=12, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
#: The installed command (the venv's console script beside the running interpreter).
STABLEGRASP = Path(sys.executable).with_name("stablegrasp")
CLOUD_COMMANDS = ("predict", "label")


class Booby:
    """Unpickling this creates ``marker``: proof that a reader did unpickle."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def good_cloud(count: int = 400) -> np.ndarray:
    """(count, 3) points on a small box, in metres: what the loader accepts."""
    return box_cloud(count)


def pickled_array(path: Path, marker: Path) -> Path:
    """A ``.npy`` holding an object array whose unpickling would create ``marker``."""
    np.save(path, np.array([Booby(marker), 1.0], dtype=object), allow_pickle=True)
    return path


def ply_bytes(points: np.ndarray, binary: bool) -> tuple[bytes, int]:
    """A valid PLY of (n, 3) points and the offset where the last data row starts."""
    fmt = "binary_little_endian" if binary else "ascii"
    head = (f"ply\nformat {fmt} 1.0\nelement vertex {len(points)}\nproperty float x\n"
            "property float y\nproperty float z\nend_header\n").encode()
    if binary:
        body = points.astype("<f4").tobytes()
        return head + body, len(head) + len(body) - 12
    rows = [" ".join(f"{v:.6f}" for v in p) + "\n" for p in points]
    return head + "".join(rows).encode(), len(head) + len("".join(rows[:-1]))


def pcd_bytes(points: np.ndarray, binary: bool) -> tuple[bytes, int]:
    """A valid PCD of (n, 3) points and the offset where the last data row starts."""
    n = len(points)
    head = (f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\n"
            f"HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
            f"DATA {'binary' if binary else 'ascii'}\n").encode()
    if binary:
        body = points.astype("<f4").tobytes()
        return head + body, len(head) + len(body) - 12
    rows = [" ".join(f"{v:.6f}" for v in p) + "\n" for p in points]
    return head + "".join(rows).encode(), len(head) + len("".join(rows[:-1]))


def snapshot(*folders: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folders``: relative name -> (size, mtime in ns)."""
    seen = {}
    for folder in folders:
        for root, dirs, files in os.walk(folder):
            for name in dirs + files:
                p = Path(root) / name
                st_ = p.lstat()
                seen[str(p)] = (st_.st_size if p.is_file() else 0, st_.st_mtime_ns)
    return seen


def assert_rejected(argv: list[str], bad: Path, capfd, cwd: Path, marker: Path | None = None
                    ) -> str:
    """Run the CLI in-process on ``argv`` and check the hardening contract; returns the line."""
    before = snapshot(cwd, bad.parent)
    capfd.readouterr()
    code = main(argv)
    out, err = capfd.readouterr()
    assert code != 0, f"{argv} exited 0 on {bad.name}"
    assert out == "", f"stdout not empty: {out!r}"
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {err!r}"
    assert lines[0].startswith("stablegrasp: error: "), lines[0]
    assert bad.name in lines[0], f"the message does not name {bad.name}: {lines[0]}"
    assert "Traceback" not in err
    assert snapshot(cwd, bad.parent) == before, "a file was written or changed"
    if marker is not None:
        assert not marker.exists(), "the pickle was loaded"
    return lines[0]


@pytest.fixture(scope="module")
def model_path(tmp_path_factory) -> Path:
    """A small random network with its l2g.json (predict needs one to get past the cloud)."""
    return save_model(tmp_path_factory.mktemp("model"), build_network(), SMALL_CONFIG)


@pytest.fixture
def cwd(tmp_path, monkeypatch) -> Path:
    """An empty working directory the commands run in (it must stay empty)."""
    folder = tmp_path / "cwd"
    folder.mkdir()
    monkeypatch.chdir(folder)
    return folder


def cloud_argv(command: str, path: Path, model: Path) -> list[str]:
    """The command line of ``predict`` (with a plot that must not appear) or ``label``."""
    if command == "predict":
        return ["predict", str(path), "--model", str(model), "--json", "--plot", "grasps.png"]
    return ["label", str(path), "--json"]


# --- the loaders ------------------------------------------------------------------------------

@FUZZ
@given(array=hnp.arrays(dtype=st.one_of(hnp.floating_dtypes(), hnp.integer_dtypes(),
                                        hnp.boolean_dtypes(), hnp.complex_number_dtypes()),
                        shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=70)))
def test_load_cloud_array_accepts_only_valid_clouds(array):
    try:
        cloud = load_cloud_array(array, "fuzz.npy")
    except InputError as err:
        assert str(err).startswith("fuzz.npy: ") and "\n" not in str(err)
        return
    assert cloud.points.ndim == 2 and cloud.points.shape[1] == 3
    assert len(cloud) >= MIN_POINTS and np.isfinite(cloud.points).all()
    assert MIN_EXTENT_M <= np.ptp(cloud.points, axis=0).max() <= MAX_EXTENT_M


@FUZZ
@given(seed=st.integers(0, 2**32 - 1), count=st.integers(MIN_POINTS, 300),
       width=st.sampled_from([3, 6]), transposed=st.booleans(),
       dtype=st.sampled_from([np.float32, np.float64]),
       size=st.floats(2 * MIN_EXTENT_M, 1.0))
def test_load_cloud_array_accepts_valid_clouds_either_way_round(seed, count, width, transposed,
                                                                dtype, size):
    """The other half of the fuzz test above, whose random arrays are almost never clouds."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-size / 2, size / 2, size=(count, 3))
    normals = points - points.mean(axis=0) + rng.normal(scale=size / 10, size=(count, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    array = (points if width == 3 else np.hstack([points, normals])).astype(dtype)
    cloud = load_cloud_array(array.T if transposed else array, "valid.npy")
    assert cloud.points.shape == (count, 3) and cloud.points.dtype == np.float64
    np.testing.assert_allclose(cloud.points, points, rtol=1e-6, atol=1e-7)
    if width == 3:
        assert cloud.normals is None
    else:
        np.testing.assert_allclose(cloud.normals, normals, atol=1e-6)


@FUZZ
@given(data=st.binary(min_size=1, max_size=600),
       suffix=st.sampled_from([".npy", ".ply", ".pcd"]),
       header=st.sampled_from([b"", b"\x93NUMPY", b"ply\n", b"VERSION 0.7\n"]))
def test_loaders_raise_only_input_errors_on_random_bytes(tmp_path, data, suffix, header):
    with tempfile.TemporaryDirectory(dir=tmp_path) as folder:
        path = Path(folder) / f"fuzz{suffix}"
        path.write_bytes(header + data)
        for reader in ((load_cloud, load_npy) if suffix == ".npy" else (load_cloud,)):
            try:
                reader(path)
            except InputError as err:
                assert str(err).startswith(str(path)) and "\n" not in str(err)
        for reader in (load_npz, load_json):
            with pytest.raises(InputError):
                reader(path)


@pytest.mark.parametrize("reader, cut", [(load_npy, 0), (load_npz, 0), (load_npz, 100)])
def test_storage_readers_reject_empty_and_truncated_files(tmp_path, reader, cut):
    path = tmp_path / "labels.npz"
    np.savez(path, S=np.eye(20))
    path.write_bytes(path.read_bytes()[:cut])
    with pytest.raises(InputError):
        reader(path)


def test_pickled_object_array_is_never_unpickled(tmp_path):
    marker = tmp_path / "unpickled"
    path = pickled_array(tmp_path / "evil.npy", marker)
    with pytest.raises(InputError, match="pickle"):
        load_npy(path)
    with pytest.raises(InputError):
        load_cloud(path)
    assert not marker.exists()
    # The control: this file really is a booby trap, numpy's pickle loading would spring it.
    np.load(path, allow_pickle=True)
    assert marker.exists()


# --- predict and label on malformed clouds ----------------------------------------------------

@pytest.mark.parametrize("command", CLOUD_COMMANDS)
@FUZZ
@given(data=st.data())
def test_cloud_commands_reject_non_finite_and_badly_shaped_arrays(command, model_path, cwd,
                                                                  tmp_path, capfd, data):
    cloud = good_cloud()
    kind = data.draw(st.sampled_from(["nan", "inf", "shape", "few", "huge", "tiny", "empty"]))
    if kind in ("nan", "inf"):
        cells = data.draw(st.lists(st.tuples(st.integers(0, len(cloud) - 1), st.integers(0, 2)),
                                   min_size=1, max_size=5))
        for i, j in cells:
            cloud[i, j] = np.nan if kind == "nan" else data.draw(st.sampled_from([np.inf, -np.inf]))
    elif kind == "shape":
        shape = data.draw(st.sampled_from([(1200,), (4, 300), (300, 5), (2, 3, 200), (300, 2),
                                           (3, 6), (6, 6), (0,)]))
        cloud = np.resize(cloud, shape)
    elif kind == "few":
        cloud = cloud[:data.draw(st.integers(1, MIN_POINTS - 1))]
    elif kind == "huge":
        cloud = cloud * 10.0 ** data.draw(st.floats(2.0, 300.0))
    elif kind == "tiny":
        cloud = cloud * 10.0 ** -data.draw(st.floats(4.0, 300.0))
    else:
        cloud = np.zeros((0, 3))
    orient = data.draw(st.booleans())
    with tempfile.TemporaryDirectory(dir=tmp_path) as folder:
        bad = Path(folder) / f"{kind}.npy"
        np.save(bad, cloud.T if orient and cloud.ndim == 2 else cloud)
        assert_rejected(cloud_argv(command, bad, model_path), bad, capfd, cwd)


@pytest.mark.parametrize("command", CLOUD_COMMANDS)
@FUZZ
@given(text=st.text(min_size=0, max_size=200), suffix=st.sampled_from([".npy", ".ply", ".pcd"]))
def test_cloud_commands_reject_text_with_an_array_extension(command, model_path, cwd, tmp_path,
                                                           capfd, text, suffix):
    with tempfile.TemporaryDirectory(dir=tmp_path) as folder:
        bad = Path(folder) / f"notes{suffix}"
        bad.write_text(text, encoding="utf-8")
        assert_rejected(cloud_argv(command, bad, model_path), bad, capfd, cwd)


@pytest.mark.parametrize("command", CLOUD_COMMANDS)
@FUZZ
@given(fmt=st.sampled_from(["ply", "pcd"]), binary=st.booleans(), data=st.data())
def test_cloud_commands_reject_truncated_or_garbled_ply_and_pcd(command, model_path, cwd,
                                                                tmp_path, capfd, fmt, binary,
                                                                data):
    content, last_row = (ply_bytes if fmt == "ply" else pcd_bytes)(good_cloud(200), binary)
    how = data.draw(st.sampled_from(["truncate", "garble_header"]))
    if how == "truncate":
        # Cut before the last row starts, so at least one whole point is missing.
        content = content[:data.draw(st.integers(1, last_row - 1))]
    else:
        magic = b"ply" if fmt == "ply" else b"VERSION"
        content = data.draw(st.binary(min_size=1, max_size=8)) + content[len(magic):]
    with tempfile.TemporaryDirectory(dir=tmp_path) as folder:
        bad = Path(folder) / f"broken.{fmt}"
        bad.write_bytes(content)
        assert_rejected(cloud_argv(command, bad, model_path), bad, capfd, cwd)


@pytest.mark.parametrize("command", CLOUD_COMMANDS)
def test_cloud_commands_never_unpickle(command, model_path, cwd, tmp_path, capfd):
    marker = tmp_path / "unpickled"
    (tmp_path / "in").mkdir()
    bad = pickled_array(tmp_path / "in" / "evil.npy", marker)
    line = assert_rejected(cloud_argv(command, bad, model_path), bad, capfd, cwd, marker)
    assert "pickle" in line
    raw = tmp_path / "in" / "raw.npy"
    raw.write_bytes(pickle.dumps(Booby(marker)))
    assert_rejected(cloud_argv(command, raw, model_path), raw, capfd, cwd, marker)


@pytest.mark.parametrize("command", CLOUD_COMMANDS)
def test_cloud_commands_reject_empty_and_missing_files(command, model_path, cwd, tmp_path, capfd):
    (tmp_path / "in").mkdir()
    for name in ("empty.npy", "empty.ply", "empty.pcd"):
        bad = tmp_path / "in" / name
        bad.touch()
        assert "empty" in assert_rejected(cloud_argv(command, bad, model_path), bad, capfd, cwd)
    missing = tmp_path / "in" / "missing.npy"
    assert_rejected(cloud_argv(command, missing, model_path), missing, capfd, cwd)


def _flat_cloud(count: int = 500) -> np.ndarray:
    """``(count, 3)`` points of a square in the plane z = 1 cm: no 3-D hull, no orientable normals."""
    flat = np.random.default_rng(0).uniform(-0.02, 0.02, size=(count, 3))
    flat[:, 2] = 0.01
    return flat


@pytest.mark.filterwarnings("error::RuntimeWarning")  # a warning would reach stderr
def test_predict_rejects_a_flat_cloud_naming_its_file(model_path, cwd, tmp_path, capfd):
    bad = tmp_path / "flat.npy"
    np.save(bad, _flat_cloud())
    line = assert_rejected(cloud_argv("predict", bad, model_path), bad, capfd, cwd)
    assert "flat" in line


@pytest.mark.filterwarnings("error::RuntimeWarning")  # a warning would reach stderr
def test_label_rejects_a_flat_cloud_naming_its_file(cwd, tmp_path, capfd):
    flat = _flat_cloud()
    with_normals = tmp_path / "flat_normals.npy"
    np.save(with_normals, np.hstack([flat, np.tile([0.0, 0.0, 1.0], (len(flat), 1))]))
    assert "flat" in assert_rejected(cloud_argv("label", with_normals, None), with_normals, capfd, cwd)
    bare = tmp_path / "flat.npy"
    np.save(bare, flat)
    capfd.readouterr()
    assert main(cloud_argv("label", bare, None)) == 2
    out, err = capfd.readouterr()
    # The notice that normals are being estimated, then the one error line naming the file.
    lines = err.strip().splitlines()
    assert out == "" and "Traceback" not in err and len(lines) == 2
    assert lines[1].startswith(f"stablegrasp: error: {bare}: cannot estimate normals")


def test_about_names_the_file_only_where_an_error_names_none():
    from stablegrasp.errors import about

    with pytest.raises(InputError, match=r"^c\.npy: the cloud is empty$"):
        with about("c.npy"):
            raise InputError(None, "the cloud is empty")
    with pytest.raises(InputError, match=r"^m\.json: bad$"):
        with about("c.npy"):
            raise InputError("m.json", "bad")


def test_an_error_is_one_line_whatever_the_file_is_called():
    """For the stages as for the CLI: a name that would not print on one line is escaped in the
    message and kept as given in ``source``."""
    err = InputError("two\nlines\udcff.npy", "bad\n  input")
    assert str(err) == r"two\nlines\udcff.npy: bad input" and err.source == "two\nlines\udcff.npy"


def test_predict_rejects_a_pickled_model(cwd, tmp_path, capfd):
    marker = tmp_path / "unpickled"
    folder = tmp_path / "model"
    folder.mkdir()
    bad = folder / "l2g.pt"
    bad.write_bytes(pickle.dumps({"weight": Booby(marker)}))
    (folder / "l2g.json").write_text(json.dumps({"config": SMALL_CONFIG, "points": 256}))
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, good_cloud())
    assert_rejected(["predict", str(cloud), "--model", str(bad)], bad, capfd, cwd, marker)


# --- critical-mass on malformed meshes and grasps ---------------------------------------------

@pytest.fixture(scope="module")
def good_mesh(tmp_path_factory) -> Path:
    """A watertight 4 x 3 x 5 cm box resting on the table."""
    import trimesh

    mesh = trimesh.creation.box(extents=[0.04, 0.03, 0.05])
    mesh.apply_translation([0.0, 0.0, 0.025])
    path = tmp_path_factory.mktemp("mesh") / "box.obj"
    mesh.export(path)
    return path


GOOD_GRASP = {"c1": [0.02, 0.0, 0.025], "c2": [-0.02, 0.0, 0.025], "angle": 1.5707963}


@pytest.fixture(scope="module")
def good_grasp(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("grasp") / "grasp.json"
    path.write_text(json.dumps(GOOD_GRASP))
    return path


def broken_mesh_bytes(good: bytes, how: str, draw) -> bytes:
    """A mesh file broken in one of several ways (``draw`` is hypothesis's data.draw)."""
    if how == "text":
        return draw(st.text(min_size=1, max_size=200)).encode()
    if how == "bytes":
        return draw(st.binary(min_size=1, max_size=300))
    if how == "nan":
        return good.replace(b"v ", b"v nan ", 1)
    if how == "open":  # faces dropped: no longer watertight
        lines = good.decode().splitlines(keepends=True)
        faces = [i for i, ln in enumerate(lines) if ln.startswith("f ")]
        drop = set(draw(st.lists(st.sampled_from(faces), min_size=1, max_size=4)))
        return "".join(ln for i, ln in enumerate(lines) if i not in drop).encode()
    return good[:draw(st.integers(1, good.index(b"\nf ") - 1))]  # truncated before the faces


@FUZZ
@given(how=st.sampled_from(["text", "bytes", "nan", "open", "truncate"]),
       suffix=st.sampled_from([".obj", ".stl", ".ply", ".off"]), data=st.data())
def test_critical_mass_rejects_broken_meshes(good_mesh, good_grasp, cwd, tmp_path, capfd, how,
                                             suffix, data):
    content = broken_mesh_bytes(good_mesh.read_bytes(), how, data.draw)
    suffix = ".obj" if how in ("nan", "open", "truncate") else suffix
    with tempfile.TemporaryDirectory(dir=tmp_path) as folder:
        bad = Path(folder) / f"broken{suffix}"
        bad.write_bytes(content)
        assert_rejected(["critical-mass", str(bad), "--grasp", str(good_grasp), "--json"], bad,
                        capfd, cwd)


def bad_grasp_text(draw) -> str:
    """A grasp file's text that must be refused."""
    how = draw(st.sampled_from(["nan", "shape", "missing", "coincide", "not_object", "garbage"]))
    grasp = dict(GOOD_GRASP)
    if how == "nan":
        key = draw(st.sampled_from(["c1", "c2", "angle"]))
        value = draw(st.sampled_from([float("nan"), float("inf"), -float("inf")]))
        grasp[key] = value if key == "angle" else [value, 0.0, 0.02]
    elif how == "shape":
        grasp[draw(st.sampled_from(["c1", "c2"]))] = draw(st.sampled_from(
            [[], [0.0], [0.0, 0.0], [0.0] * 4, [[0.0, 0.0, 0.0]], "abc", None, {"x": 0}]))
    elif how == "missing":
        for key in draw(st.lists(st.sampled_from(["c1", "c2", "angle"]), min_size=1)):
            grasp.pop(key, None)
    elif how == "coincide":
        grasp["c2"] = list(grasp["c1"])
    elif how == "not_object":
        return json.dumps(draw(st.sampled_from([[1, 2, 3], 3.0, "grasp", None])))
    else:
        return draw(st.text(max_size=100).filter(lambda t: not _is_object_json(t)))
    return json.dumps(grasp)


def _is_object_json(text: str) -> bool:
    try:
        return isinstance(json.loads(text), dict)
    except ValueError:
        return False


@FUZZ
@given(data=st.data())
def test_critical_mass_rejects_malformed_grasps(good_mesh, cwd, tmp_path, capfd, data):
    with tempfile.TemporaryDirectory(dir=tmp_path) as folder:
        bad = Path(folder) / "grasp.json"
        bad.write_text(bad_grasp_text(data.draw), encoding="utf-8")
        assert_rejected(["critical-mass", str(good_mesh), "--grasp", str(bad)], bad, capfd, cwd)


def test_critical_mass_never_unpickles_and_rejects_bad_masses(good_mesh, good_grasp, cwd,
                                                               tmp_path, capfd):
    marker = tmp_path / "unpickled"
    bad = tmp_path / "in" / "grasp.json"
    bad.parent.mkdir()
    bad.write_bytes(pickle.dumps(Booby(marker)))
    assert_rejected(["critical-mass", str(good_mesh), "--grasp", str(bad)], bad, capfd, cwd,
                    marker)
    for mass in ("nan", "-1", "0", "inf"):
        argv = ["critical-mass", str(good_mesh), "--grasp", str(good_grasp), "--mass", mass]
        assert_rejected(argv, Path("--mass"), capfd, cwd)


# --- real subprocesses: no traceback, no C-library noise ----------------------------------------

def test_installed_command_prints_one_line_and_nothing_on_stdout(model_path, good_grasp,
                                                                  tmp_path):
    marker = tmp_path / "unpickled"
    evil = pickled_array(tmp_path / "evil.npy", marker)
    content, last_row = ply_bytes(good_cloud(200), binary=True)
    broken_ply = tmp_path / "broken.ply"
    broken_ply.write_bytes(content[:last_row - 100])
    broken_pcd = tmp_path / "broken.pcd"
    broken_pcd.write_bytes(pcd_bytes(good_cloud(200), binary=False)[0][:400])
    broken_obj = tmp_path / "broken.obj"
    broken_obj.write_text("v 0 0 0\nv 1 0\nf 1 2 3\n")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    runs = [(["predict", str(broken_ply), "--model", str(model_path), "--plot", "p.png"],
             broken_ply),
            (["label", str(evil)], evil),
            (["label", str(broken_pcd), "--json"], broken_pcd),
            (["critical-mass", str(broken_obj), "--grasp", str(good_grasp)], broken_obj)]
    for argv, bad in runs:
        done = subprocess.run([str(STABLEGRASP), *argv], cwd=cwd, capture_output=True,
                              timeout=120)
        assert done.returncode != 0, argv
        assert done.stdout == b"", f"{argv}: stdout {done.stdout!r}"
        err = done.stderr.decode()
        assert len(err.strip().splitlines()) == 1, f"{argv}: stderr {err!r}"
        assert bad.name in err and "Traceback" not in err
    assert list(cwd.iterdir()) == [] and not marker.exists()


def test_installed_critical_mass_prints_its_answer_alone(good_mesh, good_grasp, cwd):
    """A successful run: the answer on stdout, nothing on stderr (pybullet's import prints its
    build time there unless silenced)."""
    done = subprocess.run([str(STABLEGRASP), "critical-mass", str(good_mesh), "--grasp",
                           str(good_grasp)], cwd=cwd, capture_output=True, timeout=120)
    assert done.returncode == 0 and done.stderr == b"", done.stderr
    assert done.stdout.decode().startswith("critical mass: ")


def test_the_contract_checker_can_fail(cwd, tmp_path, capfd):
    """A valid call (``--help``) must fail :func:`assert_rejected`: the checks are not vacuous."""
    bad = tmp_path / "x.npy"
    bad.touch()
    with pytest.raises(AssertionError):
        assert_rejected(["label", "--help"], bad, capfd, cwd)


# --- the DVC stages: bad parameters are one line, exit 2, nothing written ------------------------

STAGES = Path(__file__).resolve().parents[1] / "stages"


def test_every_stage_runs_through_run_stage():
    """Each ``stages/*.py`` ends in ``run_stage(main)``, so none can print a traceback for bad input."""
    import ast

    for path in sorted(STAGES.glob("*.py")):
        last = ast.parse(path.read_text(encoding="utf-8")).body[-1]
        assert isinstance(last, ast.If) and ast.unparse(last.test) == "__name__ == '__main__'", path
        assert [ast.unparse(s) for s in last.body] == ["run_stage(main)"], path


@pytest.mark.parametrize("stage, params, problem", [
    ("generate", "base: {seed: 1\n", "params.yaml: not valid YAML"),
    ("report", "- 1\n", "params.yaml: expected a mapping with a 'base' group"),
    ("simulate", ("knock_side: away", "knock_side: left"),
     "params.yaml: simulate.knock_side must be one of away, near, got 'left'"),
    ("simulate", ("objects_per_shape: 8", "objects_per_shape: eight"),
     "params.yaml: simulate.objects_per_shape must be an integer >= 1, got 'eight'"),
    ("generate", ("ball_radius: 0.015", "ball_radius: -0.015"),  # every stage checks simulate's
     "params.yaml: simulate.ball_radius must be a number > 0, got -0.015"),
    ("generate", ("mu: 0.5", "mu: -0.5"),  # and the stability model's, before label runs
     "params.yaml: label.mu must be a number > 0, got -0.5"),
    ("simulate", ("literal_measure: false", "literal_measure: maybe"),
     "params.yaml: simulate.literal_measure must be true or false, got 'maybe'"),
    ("generate", ("n_jobs: 2                    # parallel workers", "n_jobs: two  # parallel workers"),
     "params.yaml: generate.n_jobs must be an integer >= 1 and <= 1024 (or -1: every core), got 'two'"),
])
def test_stage_with_bad_params_prints_one_line_and_writes_nothing(tmp_path, stage, params, problem):
    if isinstance(params, tuple):  # the project's own parameters with one value made bad
        good, bad = params
        params = (STAGES.parent / "params.yaml").read_text(encoding="utf-8").replace(good, bad)
        assert bad in params
    (tmp_path / "dvc.yaml").write_text("stages: {}\n", encoding="utf-8")
    (tmp_path / "params.yaml").write_text(params, encoding="utf-8")
    done = subprocess.run([sys.executable, str(STAGES / f"{stage}.py")], cwd=tmp_path,
                          capture_output=True, timeout=120)
    assert done.returncode == 2
    assert done.stdout == b""
    [line] = done.stderr.decode().splitlines()
    assert line.startswith(f"{stage}: error: {problem}")  # the file named as every later check names it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dvc.yaml", "params.yaml"]


# --- what a user's shell and file system can do ---------------------------------------------

def test_ctrl_c_is_one_line_and_exit_130(cwd, tmp_path, capfd, monkeypatch):
    """Typer hands an interrupt back as the code 130, which main had dropped (exit 0)."""
    import stablegrasp.labelling

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(stablegrasp.labelling, "label_user_cloud", interrupted)
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, good_cloud())
    capfd.readouterr()
    assert main(["label", str(cloud)]) == 130
    out, err = capfd.readouterr()
    assert out == "" and err.strip().splitlines()[-1] == "stablegrasp: interrupted"
    assert "Traceback" not in err


def test_running_out_of_memory_is_one_line(cwd, tmp_path, capfd, monkeypatch):
    """An allocation past the machine's memory (a count of params.yaml or an input too large
    for it) is one line and exit 1, in the CLI and in a stage, not numpy's traceback."""
    import stablegrasp.labelling
    from stablegrasp.errors import EXIT_OUT_OF_MEMORY, run_stage

    def too_large(*args, **kwargs):
        return np.empty((1 << 50, 6))  # 48 PiB: numpy's _ArrayMemoryError, a MemoryError

    monkeypatch.setattr(stablegrasp.labelling, "label_user_cloud", too_large)
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, good_cloud())
    capfd.readouterr()
    assert main(["label", str(cloud)]) == EXIT_OUT_OF_MEMORY == 1
    out, err = capfd.readouterr()
    last = err.splitlines()[-1]  # after the note that the cloud's normals are estimated
    assert out == "" and last.startswith("stablegrasp: error: out of memory: Unable to allocate ")
    assert last.endswith("; a value of params.yaml or an input is too large for this machine")
    assert "Traceback" not in err
    with pytest.raises(SystemExit) as done:
        run_stage(too_large)
    assert done.value.code == EXIT_OUT_OF_MEMORY
    [line] = capfd.readouterr().err.splitlines()
    assert ": error: out of memory: Unable to allocate " in line


def test_label_answers_for_the_cloud_whatever_its_name_or_place(cwd, tmp_path, capfd):
    """The same points under another name, in another layout of the same array, in another
    order, each listed twice, or moved half a metre, give the same keypoints and pairs (S to
    rounding), each with its width. The cloud has no normals, so open3d's estimate must follow
    neither the order nor the repeats."""
    points = good_cloud(300)
    first, other, moved = tmp_path / "a.npy", tmp_path / "sub" / "b.npy", tmp_path / "moved.npy"
    shuffled = tmp_path / "shuffled.npy"
    other.parent.mkdir()
    np.save(first, points)
    np.save(other, np.asfortranarray(points.T))
    np.save(moved, points + [0.5, 0.0, 0.0])
    order = np.random.default_rng(0).permutation(len(points))
    np.save(shuffled, points[order])
    doubled = tmp_path / "doubled.npy"
    np.save(doubled, np.vstack([points, points]))
    answers = []
    for path in (first, other, Path(os.path.relpath(first, cwd)), moved, shuffled, doubled):
        capfd.readouterr()
        assert main(["label", str(path), "--json"]) == 0
        answers.append(json.loads(capfd.readouterr().out)["pairs"])
    assert answers[0] == answers[1] == answers[2] == answers[5]  # every point twice: the first rows
    # In another order the indices name the shuffled file's rows: the same points.
    assert [[int(order[k]) for k in p.pop("indices")] for p in answers[4]] == [
        p["indices"] for p in answers[0]]
    assert answers[4] == [{k: v for k, v in p.items() if k != "indices"} for p in answers[0]]
    assert [p["keypoints"] for p in answers[3]] == [p["keypoints"] for p in answers[0]]
    assert [p["S"] for p in answers[3]] == pytest.approx([p["S"] for p in answers[0]], rel=1e-9)
    for pair in answers[0]:
        assert pair["width"] == pytest.approx(np.linalg.norm(np.subtract(pair["p1"], pair["p2"])))
        assert isinstance(pair["exact"], bool)


@pytest.mark.parametrize("command", ["label", "predict", "critical-mass"])
def test_help_flows_each_paragraph_to_the_terminal(command, capsys, monkeypatch):
    """``--help`` fills the terminal's width with each paragraph of the command's docstring;
    it does not keep the source's line breaks inside one (ragged lines at 80 columns)."""
    import inspect

    from stablegrasp import cli

    monkeypatch.setenv("COLUMNS", "2000")
    doc = inspect.cleandoc(getattr(cli, command.replace("-", "_")).__doc__)
    assert main([command, "--help"]) == 0
    lines = [line.strip() for line in capsys.readouterr().out.splitlines()]
    for paragraph in doc.split("\n\n"):
        assert " ".join(paragraph.split()) in lines


def test_file_names_that_do_not_print_stay_one_line(cwd, tmp_path, capfd, good_grasp):
    newline = tmp_path / "two\nlines.ply"
    newline.write_text("not a ply\n")
    capfd.readouterr()
    assert main(["label", str(newline)]) == 2
    err = capfd.readouterr().err
    assert len(err.strip().splitlines()) == 1 and r"two\nlines.ply" in err
    if sys.platform.startswith("linux"):  # a name that is no UTF-8 (Linux allows any bytes)
        mesh = Path(os.fsdecode(bytes(tmp_path) + b"/bad\xff.obj"))
        mesh.write_text("v 0 0 0\n")
        capfd.readouterr()
        assert main(["critical-mass", str(mesh), "--grasp", str(good_grasp)]) == 2
        err = capfd.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "not valid UTF-8" in err


def test_plot_is_refused_where_it_cannot_go_and_a_read_only_one_kept(model_path, cwd, tmp_path,
                                                                     capfd):
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, good_cloud())
    kept = tmp_path / "kept.png"
    kept.write_bytes(b"\x89PNG old")
    kept.chmod(0o444)
    blocker = tmp_path / "afile"
    blocker.write_text("")
    loop = tmp_path / "loop.png"  # a link to a link back to it: Path.resolve's RuntimeError
    loop.symlink_to(tmp_path / "back.png")
    (tmp_path / "back.png").symlink_to(loop)
    for plot, problem in ((kept, "read-only"), (blocker / "x.png", "is a file, not a folder"),
                          (loop, "cannot write the plot: Symlink loop"),
                          (tmp_path / f"{'a' * 260}.png", "cannot write the plot: File name too long")):
        capfd.readouterr()
        assert main(["predict", str(cloud), "--model", str(model_path), "--plot", str(plot)]) == 2
        err = capfd.readouterr().err
        assert len(err.strip().splitlines()) == 1 and problem in err, err
    assert kept.read_bytes() == b"\x89PNG old"


def test_a_title_in_a_script_the_font_lacks_saves_without_a_warning(tmp_path):
    """A cloud named in Chinese put matplotlib's two-line glyph warning on stderr."""
    import warnings

    import matplotlib.pyplot as plt

    from stablegrasp.plots.common import save_figure

    fig, ax = plt.subplots()
    ax.set_title("雲.npy")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        save_figure(fig, tmp_path / "x.png")
    assert (tmp_path / "x.png").stat().st_size > 0
    assert not [w for w in caught if "Glyph" in str(w.message)]


def test_closed_stdout_is_an_error_not_a_lost_answer(tmp_path):
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, good_cloud())
    done = subprocess.run(f"'{STABLEGRASP}' label '{cloud}' >&-", shell=True, capture_output=True,
                          timeout=120)
    assert done.returncode == 2 and b"standard output is closed" in done.stderr


def test_an_answer_that_standard_output_cannot_take_is_one_line(tmp_path):
    """A full disk (/dev/full) used to end in the OSError's traceback, and a second one when
    Python flushed what was left at exit; a reader that has gone ends the command quietly."""
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, good_cloud())
    done = subprocess.run(f"'{STABLEGRASP}' label '{cloud}' --json > /dev/full", shell=True,
                          capture_output=True, timeout=120)
    [line] = done.stderr.decode().strip().splitlines()[-1:]
    assert done.returncode == 2 and "Traceback" not in done.stderr.decode()
    assert line == ("stablegrasp: error: standard output: cannot write the answer: "
                    "No space left on device")
    done = subprocess.run(f"'{STABLEGRASP}' label '{cloud}' --top 1000 --json | head -c 1",
                          shell=True, capture_output=True, timeout=120)
    assert done.stdout == b"{" and b"Traceback" not in done.stderr and b"Error" not in done.stderr


def test_a_model_path_that_is_no_model_says_what_it_is(tmp_path, capfd):
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, good_cloud())
    for model, named, problem in (
            (tmp_path, tmp_path, "is not a file: a model is the .pt file `train` writes"),
            (cloud, tmp_path / "cloud.json", "no such file: a model (cloud.npy here) needs its "
                                             "settings beside it (`train` writes both)")):
        capfd.readouterr()
        assert main(["predict", str(cloud), "--model", str(model)]) == 2
        assert capfd.readouterr().err == f"stablegrasp: error: {named}: {problem}\n"


def test_a_bare_pickle_as_the_model_is_one_line_without_torchs_warning(tmp_path):
    """torch.load(weights_only=True) warns of a pickle's protocol before it refuses it."""
    folder = tmp_path / "model"
    folder.mkdir()
    marker = tmp_path / "unpickled"
    (folder / "l2g.pt").write_bytes(pickle.dumps({"weight": Booby(marker)}, protocol=4))
    (folder / "l2g.json").write_text(json.dumps({"config": SMALL_CONFIG, "points": 256}))
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, good_cloud())
    done = subprocess.run([str(STABLEGRASP), "predict", str(cloud), "--model",
                           str(folder / "l2g.pt")], capture_output=True, timeout=120)
    err = done.stderr.decode()
    assert done.returncode == 2 and len(err.strip().splitlines()) == 1, err
    assert "l2g.pt" in err and not marker.exists()


def test_predict_says_when_no_grasp_it_found_holds(model_path, cwd, tmp_path, capfd, monkeypatch):
    """Grasps that the physics check found do not hold (S = 0) are printed, and stderr says so;
    unchecked ones (S NaN, --no-refine) are not judged."""
    from stablegrasp.grasp import Grasp
    from stablegrasp.inference import Predictor

    cloud = tmp_path / "cloud.npy"
    np.save(cloud, good_cloud())
    for stability, said in ((0.0, True), (float("nan"), False), (12.5, False)):
        grasp = Grasp(np.array([0.02, 0.0, 0.03]), np.array([-0.02, 0.0, 0.03]), 1.57,
                      score=0.5, stability=stability)
        monkeypatch.setattr(Predictor, "predict", lambda self, *a, g=grasp, **k: [g])
        capfd.readouterr()
        assert main(["predict", str(cloud), "--model", str(model_path)]) == 0
        out, err = capfd.readouterr()
        assert len(out.strip().splitlines()) == 2
        assert ("holds the object by S (every S is 0)" in err) == said, err
