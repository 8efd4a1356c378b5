"""The predictor: loading a model file, predicting in the input's frame, and the ``predict`` CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from helpers_data import on_a_table
from helpers_inference import TEST_POINTS, box_cloud, saved_model  # noqa: F401
from stablegrasp.errors import InputError
from stablegrasp.inference import Predictor, metadata_path, validate_cloud
from stablegrasp.loader import stray_points

GRASP_KEYS = {"c1", "c2", "angle", "width", "score", "stability", "position", "quaternion"}


def test_round_trip_predicts_sorted_distinct_grasps_from_the_cloud(saved_model):
    predictor = Predictor.load(saved_model, seed=1)
    assert predictor.points == TEST_POINTS
    cloud = box_cloud()
    grasps = predictor.predict(cloud, top=None, refine=False)
    assert len(grasps) >= 2
    scores = [g.score for g in grasps]
    assert scores == sorted(scores, reverse=True)
    c1 = np.array([g.c1 for g in grasps])
    assert len(np.unique(c1, axis=0)) == len(c1), "duplicate first contacts survived"
    # Snapped c1 are points of the user's cloud, in its units.
    assert np.min(np.linalg.norm(c1[:, None] - cloud[None], axis=2), axis=1).max() < 1e-12
    assert all(0.0 <= g.theta <= np.pi for g in grasps)
    assert len(predictor.predict(cloud, top=3, refine=False)) == min(3, len(grasps))


def test_prediction_is_deterministic_and_follows_the_input_frame(saved_model):
    predictor = Predictor.load(saved_model, seed=1)
    cloud = box_cloud()
    first = predictor.predict(cloud, top=4, refine=False)
    again = predictor.predict(cloud, top=4, refine=False)
    assert len(first) == len(again) == 4
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a.c1, b.c1)
        np.testing.assert_array_equal(a.c2, b.c2)
        assert a.score == b.score and a.theta == b.theta
    shift = np.array([1.0, -2.0, 0.5])
    moved = predictor.predict(cloud + shift, top=4, refine=False)
    # The network is scale-free; the physics check is not (S needs metres), so it is off here.
    millimetres = predictor.predict(cloud * 1000.0, top=4, refine=False)
    assert len(moved) == len(millimetres) == 4
    for a, b, c in zip(first, moved, millimetres):
        np.testing.assert_allclose(b.c1, a.c1 + shift, atol=1e-9)
        np.testing.assert_allclose(b.c2, a.c2 + shift, atol=1e-5)
        np.testing.assert_allclose(c.c2, a.c2 * 1000.0, rtol=1e-4, atol=1e-3)
        assert b.theta == pytest.approx(a.theta, abs=1e-4)


@pytest.mark.parametrize("count", [30, TEST_POINTS, 5000])
def test_any_cloud_size(saved_model, count):
    predictor = Predictor.load(saved_model, seed=1)
    assert 1 <= len(predictor.predict(box_cloud(count), top=2)) <= 2
    c1 = np.array([g.c1 for g in predictor.predict(box_cloud(count), top=None, refine=False)])
    assert len(np.unique(c1, axis=0)) == len(c1)
    checked = predictor.predict(box_cloud(count), top=None, refine=True)
    pairs = {tuple(sorted((tuple(g.c1), tuple(g.c2)))) for g in checked}
    assert len(pairs) == len(checked), "a pair came back twice"


@pytest.mark.parametrize("count", [60, TEST_POINTS, 600])
def test_the_same_points_in_any_order_give_the_same_grasps(saved_model, count):
    """Neither the resampled subset (more points than the network's N), the network's strided
    global subset nor the physics check's ties follow the order the points come in, or a point
    listed twice; nor does a cloud smaller than N, padded with repeats, repeat a grasp."""
    from helpers_inference import SMALL_CONFIG, build_network, save_model

    config = dict(SMALL_CONFIG, global_points=TEST_POINTS // 4)
    model = save_model(saved_model.parent.parent / "strided", build_network(config), config)
    predictor = Predictor.load(model, seed=1)
    cloud = box_cloud(count)
    gen = np.random.default_rng(2)
    for refine in (False, True):
        first = predictor.predict(cloud, top=None, refine=refine)
        assert len({(tuple(g.c1), tuple(g.c2)) for g in first}) == len(first)
        for other in (cloud[gen.permutation(count)], np.vstack([cloud, cloud[::-3]])):
            again = predictor.predict(other[gen.permutation(len(other))], top=None, refine=refine)
            # (assert_equal: the unchecked candidates' S is NaN in both)
            np.testing.assert_equal(
                [(g.c1, g.c2, g.theta, g.score, g.stability) for g in again],
                [(g.c1, g.c2, g.theta, g.score, g.stability) for g in first])


def test_the_model_weights_decide_the_grasps(saved_model, tmp_path):
    """Other weights give other grasps, and a reloaded model predicts what its network predicts
    (the state dict round trip)."""
    from helpers_inference import build_network, save_model, SMALL_CONFIG

    net = build_network()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(torch.randn_like(p) * 0.5)
    path = save_model(tmp_path / "other", net, SMALL_CONFIG)
    direct = Predictor(net=net, points=TEST_POINTS, seed=1).predict(box_cloud(), top=3, refine=False)
    loaded = Predictor.load(path, seed=1).predict(box_cloud(), top=3, refine=False)
    original = Predictor.load(saved_model, seed=1).predict(box_cloud(), top=3, refine=False)
    assert len(direct) == len(loaded) == len(original) == 3
    for a, b in zip(direct, loaded):
        np.testing.assert_array_equal(a.c1, b.c1)
        np.testing.assert_allclose(a.c2, b.c2, atol=1e-6)
        assert a.score == pytest.approx(b.score, abs=1e-6)
    assert not all(np.allclose(a.c2, o.c2) and a.score == pytest.approx(o.score)
                   for a, o in zip(direct, original))


def _corrupt(path):
    path.write_bytes(b"not a zip archive at all")


def _pickle_object(path):
    import argparse

    torch.save({"weights": argparse.Namespace(code="not a tensor")}, path)


def _wrong_keys(path):
    torch.save({"unrelated.weight": torch.zeros(2, 2)}, path)


def _nan_weights(path):
    state = torch.load(path, weights_only=True)
    torch.save({k: v * float("nan") if v.is_floating_point() else v for k, v in state.items()}, path)


def _pickled_module(path):
    torch.save(torch.nn.Linear(2, 2), path)


def _no_metadata(path):
    metadata_path(path).unlink()


def _bad_metadata(path):
    metadata_path(path).write_text('{"points": 10}')


def _too_few_points(path):
    meta = json.loads(metadata_path(path).read_text())
    metadata_path(path).write_text(json.dumps({**meta, "points": 3}))


def _no_points(path):
    meta = json.loads(metadata_path(path).read_text())
    metadata_path(path).write_text(json.dumps({"config": meta["config"]}))


def _partial_config(path):
    """A config that leaves a size to L2G's default: the weights would still load."""
    meta = json.loads(metadata_path(path).read_text())
    del meta["config"]["global_k"]
    metadata_path(path).write_text(json.dumps(meta))


@pytest.mark.parametrize("spoil, needle", [
    (_corrupt, "state_dict"), (_pickle_object, "state_dict"), (_wrong_keys, "does not match"),
    (_nan_weights, "tensors hold NaN or infinite weights (first: "),
    (_pickled_module, "not a PyTorch state_dict: a pickle of something other than tensors"),
    (_no_metadata, "l2g.json"), (_bad_metadata, "config"),
    (_too_few_points, "config needs clouds of at least"), (_no_points, "'points' must be"),
    (_partial_config, "l2g.json: config.global_k is missing (the network is built from config "
                      "alone"),
])
def test_bad_model_files_are_one_line_input_errors(saved_model, spoil, needle):
    spoil(saved_model)
    with pytest.raises(InputError) as err:
        Predictor.load(saved_model, seed=1)
    assert needle in str(err.value) and "\n" not in str(err.value)
    assert "weights_only" not in str(err.value)  # torch's advice to unpickle it anyway


def test_missing_model_file(tmp_path):
    with pytest.raises(InputError, match="no such model file"):
        Predictor.load(tmp_path / "none.pt", seed=1)


@pytest.mark.parametrize("points, reason", [
    (np.zeros((5, 2)), "must be an \\(n, 3\\) array"), (np.zeros((0, 3)), "is empty"),
    (np.full((4, 3), np.nan), "NaN or infinite"), (np.ones((10, 3)), "all coincide")])
def test_bad_clouds_are_rejected(points, reason):
    with pytest.raises(InputError, match=reason):
        validate_cloud(points)


# --- the command line -------------------------------------------------------------------------

def _run(capsys, *args):
    from stablegrasp.cli import main

    code = main([*map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


def _write_ply(path, points):
    header = ("ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\n"
              "property float z\nend_header\n").format(len(points))
    path.write_text(header + "\n".join(" ".join(f"{v:.6f}" for v in p) for p in points) + "\n")


@pytest.mark.parametrize("fmt", ["npy_3xn", "npy_nx3", "ply"])
def test_cli_predict_json(saved_model, tmp_path, capsys, fmt):
    cloud = box_cloud(400)
    path = tmp_path / ("cloud.ply" if fmt == "ply" else "cloud.npy")
    if fmt == "ply":
        _write_ply(path, cloud)
    else:
        np.save(path, cloud.T if fmt == "npy_3xn" else cloud)
    code, out, err = _run(capsys, "predict", path, "--model", saved_model, "--top", 3, "--json")
    assert code == 0, err
    payload = json.loads(out)
    assert set(payload) == {"grasps", "warnings", "table_crop"} and 1 <= len(payload["grasps"]) <= 3
    assert payload["warnings"] == [] and payload["table_crop"] is None
    for g in payload["grasps"]:
        assert set(g) == GRASP_KEYS
        assert len(g["c1"]) == len(g["c2"]) == len(g["position"]) == 3 and len(g["quaternion"]) == 4
        assert np.linalg.norm(g["quaternion"]) == pytest.approx(1.0)
        assert g["width"] == pytest.approx(np.linalg.norm(np.subtract(g["c1"], g["c2"])))
        assert np.min(np.linalg.norm(cloud - np.array(g["c1"]), axis=1)) < 1e-5
    stability = [g["stability"] for g in payload["grasps"] if g["stability"] is not None]
    assert stability and stability == sorted(stability, reverse=True)
    code, out, err = _run(capsys, "predict", path, "--model", saved_model, "--top", 3, "--json",
                          "--no-refine")
    plain = json.loads(out)["grasps"]
    assert code == 0 and all(g["stability"] is None for g in plain)
    scores = [g["score"] for g in plain]
    assert scores == sorted(scores, reverse=True)


def test_cli_predict_text_and_plot(saved_model, tmp_path, capsys):
    path = tmp_path / "cloud.npy"
    np.save(path, box_cloud(300))
    png = tmp_path / "out" / "grasps.png"
    code, out, err = _run(capsys, "predict", path, "--model", saved_model, "--top", 2, "--plot", png)
    assert code == 0, err
    assert len(out.strip().splitlines()) in (2, 3) and "score" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_plot_writes_only_a_png_and_through_a_link(saved_model, tmp_path, capsys):
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, box_cloud(300))
    before = cloud.read_bytes()
    (tmp_path / "folder.png").mkdir()
    png_only = "--plot writes a PNG: give a file name that ends in .png"
    for target, problem in ((cloud, png_only), (tmp_path / "grasps.jpg", png_only),
                            (tmp_path / "folder.png", "is there and is not a regular file; "
                                                      "--plot does not replace it")):
        code, out, err = _run(capsys, "predict", cloud, "--model", saved_model, "--plot", target)
        assert code == 2 and out == "" and err == f"stablegrasp: error: {target}: {problem}\n"
    assert cloud.read_bytes() == before and not (tmp_path / "grasps.jpg").exists()
    (tmp_path / "link.png").symlink_to(tmp_path / "real.png")
    code, _, err = _run(capsys, "predict", cloud, "--model", saved_model, "--plot", tmp_path / "link.png")
    assert code == 0, err
    assert (tmp_path / "link.png").is_symlink()
    assert (tmp_path / "real.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("case", ["missing_cloud", "text_as_npy", "missing_model", "bad_top"])
def test_cli_predict_bad_input(saved_model, tmp_path, capsys, case):
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, box_cloud(300))
    args = ["predict", cloud, "--model", saved_model, "--json"]
    if case == "missing_cloud":
        args[1] = tmp_path / "nothing.npy"
    elif case == "text_as_npy":
        (tmp_path / "text.npy").write_text("hello")
        args[1] = tmp_path / "text.npy"
    elif case == "missing_model":
        args[3] = tmp_path / "nothing.pt"
    else:
        args += ["--top", "0"]
    code, out, err = _run(capsys, *args)
    assert code != 0
    assert out == ""
    assert len(err.strip().splitlines()) == 1 and err.startswith("stablegrasp: error:")


def test_cli_bad_model_in_a_fresh_process_prints_nothing_on_stdout(saved_model, tmp_path):
    """torch and the model package are imported for real here: nothing of theirs reaches stdout."""
    import subprocess
    import sys

    cloud = tmp_path / "cloud.npy"
    np.save(cloud, box_cloud(300))
    saved_model.write_bytes(b"garbage")
    run = subprocess.run([sys.executable, "-m", "stablegrasp.cli", "predict", str(cloud), "--model",
                          str(saved_model), "--json"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert run.stdout == ""
    assert run.stderr.count("\n") == 1 and "state_dict" in run.stderr


def test_default_model_is_this_checkouts(saved_model, tmp_path, monkeypatch):
    import stablegrasp.inference as inference

    monkeypatch.setattr(inference, "DEFAULT_MODEL", tmp_path / "models" / "l2g.pt")
    with pytest.raises(InputError, match="dvc repro train"):
        Predictor.load()
    monkeypatch.setattr(inference, "DEFAULT_MODEL", saved_model)
    predictor = Predictor.load()
    from stablegrasp.params import load_params

    assert predictor.seed == load_params()["base"]["seed"]


class _EveryPoint(torch.nn.Module):
    """A fake network: every cloud point is a candidate, scored by its order, c2 its mirror."""

    def forward(self, points):
        n = points.shape[1]
        return {"c1_index": torch.arange(n)[None], "c2": -points, "cos_theta": torch.zeros(1, n),
                "score": torch.linspace(1.0, 0.0, n)[None]}


def test_repeated_points_of_a_small_cloud_give_one_grasp_each():
    cloud = box_cloud(30)
    grasps = Predictor(net=_EveryPoint(), points=64, seed=1).predict(cloud, top=None)
    assert len(grasps) == 30
    assert all(g.theta == pytest.approx(np.pi / 2) for g in grasps)


def test_one_core_limits_torch_and_blas_and_restores_them():
    from threadpoolctl import threadpool_info

    from stablegrasp.inference import one_core

    torch.set_num_threads(2)
    before = [pool["num_threads"] for pool in threadpool_info()]
    with one_core():
        assert torch.get_num_threads() == 1
        assert all(pool["num_threads"] == 1 for pool in threadpool_info())
    assert torch.get_num_threads() == 2
    assert [pool["num_threads"] for pool in threadpool_info()] == before


def test_cli_predict_names_a_table_beside_the_object(saved_model, tmp_path, capsys):
    """The network takes a table the scan took in as the object's: the JSON and stderr say so,
    after the answer."""
    points, on_table = on_a_table(0.3)
    cloud = tmp_path / "on_table.npy"
    np.save(cloud, points)
    code, out, err = _run(capsys, "predict", cloud, "--model", saved_model, "--json")
    [warning] = json.loads(out)["warnings"]
    assert code == 0 and warning["kind"] == "table_plane"
    assert on_table <= warning["points"] < on_table + 60 and abs(warning["normal"][2]) > 0.999
    assert err.splitlines()[-1] == f"stablegrasp: {cloud}: {warning['message']}"
    code, out, err = _run(capsys, "predict", cloud, "--model", saved_model, "--json",
                          "--crop-table", "--plot", tmp_path / "cropped.png")
    answer = json.loads(out)
    assert code == 0 and answer["warnings"] == [] and answer["grasps"]
    assert on_table <= answer["table_crop"]["points"] < on_table + 60
    assert err.splitlines()[-1] == f"stablegrasp: {cloud}: {answer['table_crop']['message']}"
    for grasp in answer["grasps"]:  # on the box, off the table
        assert min(grasp["c1"][2], grasp["c2"][2]) > answer["table_crop"]["tolerance"] - 1e-3


def test_cli_predict_reads_only_the_points_and_names_strays(saved_model, tmp_path, capsys):
    """The network reads the points alone: a file's normals, inward ones too, change nothing. A
    point apart from the rest is taken as the object's, and stderr says so."""
    cloud = box_cloud(300)
    plain, inward = tmp_path / "plain.npy", tmp_path / "inward.npy"
    np.save(plain, cloud)
    towards = cloud.mean(axis=0) - cloud
    np.save(inward, np.hstack([cloud, towards / np.linalg.norm(towards, axis=1, keepdims=True)]))
    runs = [_run(capsys, "predict", path, "--model", saved_model, "--json")
            for path in (plain, inward)]
    assert [code for code, _, _ in runs] == [0, 0] and [err for _, _, err in runs] == ["", ""]
    assert runs[0][1] == runs[1][1]
    stray = tmp_path / "stray.npy"
    np.save(stray, np.vstack([cloud, cloud.mean(axis=0) + [0.5, 0.0, 0.0]]))
    code, out, err = _run(capsys, "predict", stray, "--model", saved_model, "--json")
    assert code == 0 and json.loads(out)["grasps"]
    [warning] = json.loads(out)["warnings"]  # the JSON carries what stderr says
    assert warning["kind"] == "points_apart" and warning["points"] == 1
    assert warning["link"] == stray_points(np.load(stray)).link
    link = stray_points(np.load(stray)).link * 1000
    assert err.splitlines()[-1] == (  # after what the answer says of itself (none holds)
        f"stablegrasp: {stray}: 1 of its 301 points lies apart from the rest (over {link:.1f} mm "
        "from them, 15 times their usual spacing); it counts in the object's hull, mass and "
        "grasps: remove it if it is noise")
    np.save(stray, np.vstack([cloud, np.repeat(cloud.mean(axis=0) + [[0.5, 0.0, 0.0],
                                                                     [0.0, 0.6, 0.0]], 2, axis=0)]))
    code, out, err = _run(capsys, "predict", stray, "--model", saved_model, "--json")
    warning = err.splitlines()[-1]
    assert code == 0 and warning.startswith(f"stablegrasp: {stray}: 2 of its 302 distinct points "
                                            "lie apart from the rest (over ")
    assert warning.endswith("they count in the object's hull, mass and grasps: remove them if "
                            "they are noise")
    code, out, err = _run(capsys, "predict", stray, "--model", tmp_path / "nothing.pt")
    assert code == 2 and err.count("\n") == 1 and "apart" not in err  # an error comes alone


def test_weights_that_make_the_network_answer_nan_are_named(tmp_path, saved_model):
    """Finite weights, but a negative BatchNorm variance: NaN on every cloud, in both orders."""
    state = torch.load(saved_model, weights_only=True)
    name = next(k for k in state if k.endswith("running_var"))
    state[name] = -torch.ones_like(state[name])
    torch.save(state, tmp_path / "l2g.pt")
    metadata_path(tmp_path / "l2g.pt").write_text(metadata_path(saved_model).read_text())
    predictor = Predictor.load(tmp_path / "l2g.pt", seed=1)
    for refine in (True, False):
        with pytest.raises(InputError, match=r"l2g.pt: the network's outputs are NaN or infinite"):
            predictor.predict(box_cloud(), refine=refine)


def test_a_model_path_through_a_loop_of_links_says_so(tmp_path):
    (tmp_path / "loop.pt").symlink_to(tmp_path / "loop.pt")
    with pytest.raises(InputError, match="loop.pt: cannot read: Too many levels of symbolic links"):
        Predictor.load(tmp_path / "loop.pt")
