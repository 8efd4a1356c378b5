"""The network's parts, its losses, the ground truth, the split, and the weights' round trip."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch

from helpers_model import TINY_MODEL, box_cloud, whole_config, write_dataset
from stablegrasp.errors import InputError
from stablegrasp.grasp import grasp_rotation
from stablegrasp.model import L2G, denormalise, normalise, resample, split_objects
from stablegrasp.model.deco import DeCoEncoder, GraphConv, gather, inference_kernels, knn
from stablegrasp.model.losses import (hand_frames, prediction_loss, rotation_angle,
                                      simplification_loss)
from stablegrasp.model.targets import approach_angle, grasp_targets
from stablegrasp.model.weights import (build_l2g, load_l2g, load_pretrained_encoder, load_state,
                                      save_state)

#: The tiny network's whole config (build_l2g takes no other).
TINY = whole_config(TINY_MODEL)


def unit_cloud(b: int, n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, n, 3, generator=g)
    return x / x.norm(dim=-1).amax(dim=1, keepdim=True)[..., None]


def test_knn_sorted_and_excludes_self_even_with_repeats():
    x = unit_cloud(2, 50)
    x[:, 1] = x[:, 0]
    idx = knn(x, 5, exclude_self=True)
    assert idx.shape == (2, 50, 5)
    assert not (idx == torch.arange(50)[None, :, None]).any()
    assert (idx[:, 0, 0] == 1).all()
    d = (gather(x, idx) - x[:, :, None]).norm(dim=-1)
    assert (d[..., 1:] >= d[..., :-1] - 1e-6).all()
    brute = torch.cdist(x, x) + torch.eye(50) * 1e9
    assert torch.allclose(d[..., 0], brute.min(-1).values, atol=1e-5)


def test_inference_kernels_give_the_dense_neighbours_and_leave_training_alone():
    x = unit_cloud(2, 300, seed=3)
    x[:, 1] = x[:, 0]  # a repeated point: the other copy is its nearest, never itself
    dense = knn(x, 8, exclude_self=True)
    with inference_kernels():
        tree = knn(x, 8, exclude_self=True)
        assert not (tree == torch.arange(300)[None, :, None]).any()
        assert (tree[:, 0, 0] == 1).all()
        d_tree = (gather(x, tree) - x[:, :, None]).norm(dim=-1)
        d_dense = (gather(x, dense) - x[:, :, None]).norm(dim=-1)
        assert torch.allclose(d_tree, d_dense, atol=1e-6)  # the same neighbours up to ties
        # With autograd on a tensor that needs it (training), the dense path, bit for bit.
        y = x.clone().requires_grad_(True)
        assert torch.equal(knn(y, 8, exclude_self=True), dense)
    net = L2G(**TINY).eval()
    with torch.inference_mode():
        plain = net(x)
        with inference_kernels():
            fast = net(x)
    assert torch.equal(plain["c1_index"], fast["c1_index"])
    assert torch.allclose(plain["score"], fast["score"], atol=1e-5)


def test_compiled_graph_conv_is_the_dense_one_and_only_without_autograd():
    torch.manual_seed(0)
    layer = GraphConv(24, 6)
    h = torch.randn(2, 120, 24)
    idx = knn(h, 8, exclude_self=True)
    with torch.no_grad():
        dense = layer(h, idx)
        with inference_kernels():
            fast = layer(h, idx)
    assert fast.shape == (2, 120, 24) and fast.dtype == torch.float32
    assert torch.allclose(fast, dense, atol=1e-5, rtol=1e-5)
    with torch.no_grad():  # the messages matter: without them the output moves well past 1e-5
        layer.u.weight.zero_()
        assert (layer(h, idx) - dense).abs().max() > 1e-2
    # Where autograd records (training), the block changes nothing, bit for bit.
    layer = GraphConv(24, 6)
    with inference_kernels():
        trained = layer(h, idx)
    assert trained.requires_grad and torch.equal(trained.detach(), layer(h, idx).detach())


@pytest.mark.parametrize("graph", ["static", "dynamic"])
def test_encoder_shapes(graph):
    enc = DeCoEncoder(feature_dim=32, local_widths=(8, 16, 24), local_rank=6,
                      global_widths=(16, 16, 32, 32), global_k=8, global_dim=64, graph=graph)
    f, g = enc(unit_cloud(2, 200))
    assert f.shape == (2, 200, 32) and g.shape == (2, 64)
    assert enc.local(unit_cloud(2, 200)).shape == (2, 200, 24)


def test_parts_and_forward_shapes():
    net = L2G(**TINY)
    points = unit_cloud(3, 300)
    f, g, generated = net.encode(points)
    assert f.shape == (3, 300, 128) and g.shape == (3, 64) and generated.shape == (3, 12, 3)
    projected = net.sampler.project(generated, points)
    assert projected.shape == (3, 12, 3)
    nbr = net.neighbourhood(projected, points, f)
    assert nbr.shape == (3, 12, 6, 128)
    c2, cos = net.regressor(nbr, projected)
    assert c2.shape == (3, 12, 3) and cos.shape == (3, 12) and cos.abs().max() <= 1
    assert net.score(projected, c2, cos, points, f).shape == (3, 12)
    out = net.train()(points)
    assert {k: tuple(v.shape) for k, v in out.items()} == {
        "generated": (3, 12, 3), "c1": (3, 12, 3), "c2": (3, 12, 3), "cos_theta": (3, 12),
        "score": (3, 12)}
    with torch.no_grad():
        out = net.eval()(points)
    assert ((out["score"] >= 0) & (out["score"] <= 1)).all()
    snapped = torch.gather(points, 1, out["c1_index"][..., None].expand(-1, -1, 3))
    assert torch.equal(out["c1"], snapped)


def test_hand_frames_match_grasp_module():
    rng = np.random.default_rng(3)
    c1, c2 = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    theta = rng.uniform(0, np.pi, 20)
    frames = hand_frames(torch.tensor(c1), torch.tensor(c2), torch.tensor(np.cos(theta)))
    expected = np.stack([grasp_rotation(a, b, t) for a, b, t in zip(c1, c2, theta)])
    assert np.allclose(frames.numpy(), expected, atol=1e-5)


def test_rotation_angle_respects_the_half_turn():
    r = torch.tensor(grasp_rotation(np.array([0.0, 0, 1]), np.array([1.0, 0, 0]), 0.7))
    half = r * torch.tensor([-1.0, -1.0, 1.0])
    assert float(rotation_angle(r, half)) < 1e-2
    quarter = r @ torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=r.dtype)
    assert abs(float(rotation_angle(r, quarter)) - np.pi / 2) < 1e-2


def test_losses_vanish_at_the_target_and_not_elsewhere():
    points = unit_cloud(1, 100)
    region = torch.zeros(1, 100, dtype=torch.bool)
    region[0, :5] = True
    assert float(simplification_loss(points[:, :5], points, region)) < 1e-9
    assert float(simplification_loss(points[:, 50:55], points, region)) > 1e-3
    g1, g2 = points[:, :2], points[:, 2:4]
    cos = torch.tensor([[0.3, -0.2]])
    mask = torch.ones(1, 2, dtype=torch.bool)
    # predictions in either contact order match their positive exactly
    c1, c2 = torch.cat([g1, g2[:, :1]], 1), torch.cat([g2, g1[:, :1]], 1)
    exact = prediction_loss(c1, c2, torch.tensor([[0.3, -0.2, 0.3]]), g1, g2, cos, mask, 0.1)
    assert float(exact) < 1e-2
    assert float(prediction_loss(c1, c1 * 0, cos[:, [0, 1, 0]], g1, g2, cos, mask, 0.1)) > 0.1


def test_approach_angle_straight_down_unless_blocked():
    rng = np.random.default_rng(0)
    pts, _ = box_cloud(np.array([0.04, 0.04, 0.06]), 2000, rng)
    c1, c2 = np.array([0.02, 0.0, 0.03]), np.array([-0.02, 0.0, 0.03])
    theta, free = approach_angle(c1, c2, pts)
    assert free and theta == pytest.approx(np.pi / 2)
    # contacts at mid-height of a tall box: from above, the palm would hit its top
    tall, _ = box_cloud(np.array([0.04, 0.04, 0.2]), 2000, rng)
    theta, free = approach_angle(np.array([0.02, 0, 0.1]), np.array([-0.02, 0, 0.1]), tall)
    assert free and abs(theta - np.pi / 2) > 0.5


def test_grasp_targets_thresholds():
    S = np.array([[0, 10, 9.5, 1], [10, 0, 4, 0], [9.5, 4, 0, 6], [1, 0, 6, 0]], dtype=float)
    kp = np.array([[0.02, 0, 0.03], [-0.02, 0, 0.03], [0, 0.02, 0.03], [0, -0.02, 0.03]])
    t = grasp_targets(S, kp, kp, 0.9, 0.5, 10, np.random.default_rng(0))
    assert t.s_max == 10
    assert t.positives.tolist() == [[0, 1], [0, 2]]
    assert t.negatives.tolist() == [[0, 3], [1, 2], [1, 3]]
    assert t.positive_theta.shape == (2,) and t.negative_theta.shape == (3,)


def test_split_is_stratified_seeded_and_disjoint():
    index = {"objects": [{"id": f"{k}_{i:03d}", "kind": k} for k in ("a", "b") for i in range(10)]}
    s = split_objects(index, {"train": 0.7, "val": 0.1, "test": 0.2}, seed=5)
    assert [len(s[n]) for n in ("train", "val", "test")] == [14, 2, 4]
    for name in s:
        assert sum(i.startswith("a_") for i in s[name]) == len(s[name]) // 2
    assert sorted(sum(s.values(), [])) == sorted(o["id"] for o in index["objects"])
    assert s == split_objects(index, {"train": 0.7, "val": 0.1, "test": 0.2}, seed=5)
    assert s != split_objects(index, {"train": 0.7, "val": 0.1, "test": 0.2}, seed=6)
    only_a = {"objects": index["objects"][:10]}
    assert split_objects(only_a, {"train": 0.7, "val": 0.1, "test": 0.2}, 5)["test"] == [
        i for i in s["test"] if i.startswith("a_")]


@pytest.mark.parametrize("fractions", [{"train": 0.7, "val": 0.1, "test": 0.3},
                                       {"train": 0.9, "test": 0.1}])
def test_split_that_does_not_add_up_is_a_params_error(fractions):
    index = {"objects": [{"id": "a_000", "kind": "a"}]}
    with pytest.raises(InputError, match="^params.yaml: train.split must be the fractions train, "
                                         "val, test adding up to 1"):
        split_objects(index, fractions, 5)


@pytest.mark.parametrize("config, problem", [
    ({**TINY, "graph": "bogus"}, "train.model is not a valid network config: graph must be one of"),
    ({**TINY, "wings": 2}, "train.model is not a valid network config: "),
    # L2G's default (24) would have been taken without a word, a graph unlike the file's
    ({k: v for k, v in TINY.items() if k != "global_k"},
     "train.model.global_k is missing (the network is built from train.model alone, not from "
     "L2G's defaults)"),
    ({k: v for k, v in TINY.items() if k not in ("graph", "global_points")},
     "train.model.graph, train.model.global_points are missing (the network is built from "
     "train.model alone"),
    ([128], "train.model must be a mapping of L2G's arguments, got [128]"),
])
def test_a_network_config_it_cannot_build_is_one_line_naming_its_file(config, problem):
    with pytest.raises(InputError) as err:
        build_l2g(config, "params.yaml", "train.model")
    assert str(err.value).startswith(f"params.yaml: {problem}") and "\n" not in str(err.value)


@pytest.mark.parametrize("change, problem", [
    ({"feature_dim": 0}, "feature_dim must be an integer >= 1, got 0"),
    ({"candidates": True}, "candidates must be an integer >= 1, got True"),
    ({"local_k": 2.5}, "local_k must be an integer >= 1, got 2.5"),
    ({"local_blocks": 0}, "local_blocks must be an integer >= 1, got 0"),
    ({"local_widths": []}, "local_widths must be a non-empty list of integers >= 1, got []"),
    ({"global_widths": [16, -3]}, "global_widths must be a non-empty list of integers >= 1, "
                                  "got [16, -3]"),
    ({"sampler_hidden": "64"}, "sampler_hidden must be a non-empty list of integers >= 1, got '64'"),
    ({"initial_temperature": float("nan")}, "initial_temperature must be a finite number, got nan"),
    ({"global_points": -1}, "global_points must be an integer >= 0, got -1"),
    ({"global_points": 8}, "global_points (8) must be 0 (all) or more than global_k (8)"),
])
def test_the_network_refuses_sizes_it_would_build_wrong_or_fail_on_later(change, problem):
    """Each of these built a network before (a zero-width layer, a NaN temperature) or failed
    only in its first forward pass."""
    with pytest.raises(ValueError) as err:
        L2G(**{**TINY, **change})
    assert str(err.value) == problem
    with pytest.raises(InputError, match=f"^params.yaml: train.model is not a valid network "
                                         f"config: {re.escape(problem)}$"):
        build_l2g({**TINY, **change}, "params.yaml", "train.model")


def test_a_network_for_more_points_than_the_clouds_have_is_one_line():
    net = L2G(**{**TINY, "projection_neighbours": 7})
    fewest = TINY["global_k"] + 1  # k neighbours besides the point; more than the others
    assert net.fewest_points == fewest == 9
    for mode in (net.train, net.eval):  # training projects onto 7 points, inference snaps to 1
        mode()
        assert net(unit_cloud(2, fewest))["c1"].shape == (2, TINY["candidates"], 3)
        # On k points a point would be its own k-th neighbour without a word; on fewer, torch fails.
        with pytest.raises(RuntimeError, match="selected index k out of range"):
            net(unit_cloud(2, TINY["global_k"] - 1))
    config = {**TINY, "projection_neighbours": 12}
    assert build_l2g(config, "params.yaml", "train.model", 12).fewest_points == 12
    with pytest.raises(InputError, match="^params.yaml: train.model needs clouds of at least 12 "
                                         "points \\(its neighbour counts\\); these have 11$"):
        build_l2g(config, "params.yaml", "train.model", 11)


def test_normalise_resample_round_trip():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(500, 3)) * 0.02 + [0.3, -0.1, 0.05]
    norm, centre, scale = normalise(pts)
    assert norm.dtype == np.float32 and np.isclose(np.linalg.norm(norm, axis=1).max(), 1, atol=1e-6)
    assert np.allclose(denormalise(norm, centre, scale), pts, atol=1e-6)
    padded = resample(len(pts), 2000, rng)
    assert padded.shape == (2000,) and set(padded[:500]) == set(range(500))
    few = resample(len(pts), 100, rng)
    assert len(np.unique(few)) == 100 and np.all(np.diff(few) > 0) and few.max() < 500


def test_weights_round_trip(tmp_path):
    net = L2G(**TINY).eval()
    save_state(net.state_dict(), tmp_path / "l2g.pt")
    (tmp_path / "l2g.json").write_text(json.dumps({"config": TINY, "points": 300}))
    loaded, info = load_l2g(tmp_path / "l2g.pt", tmp_path / "l2g.json")
    points = unit_cloud(2, 300)
    with torch.no_grad():
        a, b = net(points), loaded(points)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert info["points"] == 300
    save_state(net.state_dict(), tmp_path / "again.pt")
    assert (tmp_path / "again.pt").read_bytes() == (tmp_path / "l2g.pt").read_bytes()


def test_weights_refuse_pickles_and_mismatches(tmp_path):
    import pickle
    (tmp_path / "evil.pt").write_bytes(pickle.dumps({"a": object()}))
    with pytest.raises(InputError, match="evil.pt"):
        load_state(tmp_path / "evil.pt")
    other = L2G(**{**TINY, "global_dim": 32})
    save_state({k: v for k, v in other.encoder.state_dict().items()
                if not k.startswith("fuse_")}, tmp_path / "deco.pt")
    with pytest.raises(InputError, match="deco.pt"):
        load_pretrained_encoder(L2G(**TINY), tmp_path / "deco.pt")


def _model(tmp_path, state=None, points=300, config=TINY) -> tuple:
    """``(l2g.pt, l2g.json)`` of ``state`` (default: a tiny network's) under ``tmp_path``."""
    torch.save(L2G(**TINY).state_dict() if state is None else state, tmp_path / "l2g.pt")
    (tmp_path / "l2g.json").write_text(json.dumps({"config": config, "points": points}))
    return tmp_path / "l2g.pt", tmp_path / "l2g.json"


@pytest.mark.parametrize("change, problem", [
    (lambda s: {**s, 1: s["sampler.temperature"]}, "expected a mapping of names to tensors"),
    (lambda s: {**s, "sampler.temperature": s["sampler.temperature"].to(torch.complex64)},
     r"sampler.temperature is complex \(torch.complex64\)"),
    (lambda s: {**s, "sampler.temperature": s["sampler.temperature"].to("meta")},
     "sampler.temperature is a meta tensor"),
    (lambda s: {**s, "regressor.cos.0.weight": s["regressor.cos.0.weight"].to_sparse()},
     r"regressor.cos.0.weight is not dense \(torch.sparse_coo\)"),
    (lambda s: {k: (v.to(torch.int32) if v.is_floating_point() else v) for k, v in s.items()},
     "is torch.int32, the network's torch.float32"),
    (lambda s: {k: (v.bool() if v.is_floating_point() else v) for k, v in s.items()},
     "is torch.bool, the network's torch.float32"),
    (lambda s: {k[len("encoder."):]: v for k, v in s.items()},
     r"does not match the network of l2g.json: \d+ tensors missing \(first: encoder\.[^)]*\), "
     r"\d+ tensors unexpected \(first: [^)]*\)$"),
    (lambda s: {k: v for k, v in s.items() if k != "regressor.cos.0.weight"},
     r": 1 tensor missing \(first: regressor.cos.0.weight\)$"),
    (lambda s: {**s, "regressor.cos.0.weight": s["regressor.cos.0.weight"].T},
     r"regressor.cos.0.weight has shape \(\d+, \d+\), the network's \(\d+, \d+\)"),
])
def test_a_weights_file_of_other_tensors_is_one_line_naming_it(tmp_path, change, problem):
    weights, meta = _model(tmp_path, change(L2G(**TINY).state_dict()))
    with pytest.raises(InputError, match=problem) as err:
        load_l2g(weights, meta)
    assert str(err.value).startswith(str(weights)) and "\n" not in str(err.value)


def test_the_pretrained_encoder_given_as_the_model_is_named(tmp_path):
    net = L2G(**TINY)
    weights, meta = _model(tmp_path, {k: v for k, v in net.encoder.state_dict().items()
                                      if not k.startswith("fuse_")})
    with pytest.raises(InputError, match=r"deco_pretrained.pt\?\)$"):
        load_l2g(weights, meta)


def test_float_weights_of_another_precision_load_by_cast(tmp_path):
    net = L2G(**TINY).eval()
    weights, meta = _model(tmp_path, {k: (v.double() if v.is_floating_point() else v)
                                      for k, v in net.state_dict().items()})
    loaded, _ = load_l2g(weights, meta)
    assert all(v.dtype == net.state_dict()[k].dtype for k, v in loaded.state_dict().items())


def _repacked(weights, path, bomb: bool):
    """``weights`` (torch.save's archive) deflated into ``path``, with one entry of 10^8 zero
    bytes in place of its data if ``bomb``."""
    import zipfile
    with zipfile.ZipFile(weights) as plain, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for entry in plain.infolist():
            bombed = bomb and entry.filename.endswith("/0")
            z.writestr(entry.filename, bytes(10 ** 8) if bombed else plain.read(entry))
    return path


def test_a_compressed_weights_archive_unpacking_past_the_network_is_refused(tmp_path):
    """A bomb a tenth the size it unpacks to; a merely deflated model still loads."""
    weights, meta = _model(tmp_path)
    bomb = _repacked(weights, tmp_path / "bomb.pt", bomb=True)
    assert bomb.stat().st_size < 10 ** 7  # a tenth of what it unpacks to
    bomb.with_suffix(".json").write_text(meta.read_text())
    with pytest.raises(InputError, match=r"bomb.pt: its entries unpack to [\d,]+ bytes, more "
                                         r"than the [\d,]+ its network's weights take"):
        load_l2g(bomb, bomb.with_suffix(".json"))
    deflated = _repacked(weights, tmp_path / "deflated.pt", bomb=False)
    net, _ = load_l2g(deflated, meta)
    assert all(torch.equal(v, w) for v, w in zip(net.state_dict().values(),
                                                  torch.load(weights).values()))


def test_batchnorm_counters_of_another_kind_or_missing_load_as_batchnorm_takes_them(tmp_path):
    """helper-35: a user's float64 copy of every tensor, or one without num_batches_tracked."""
    state = L2G(**TINY).state_dict()
    for variant in ({k: v.double() for k, v in state.items()},
                    {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")},
                    {k: (v.int() if k.endswith("num_batches_tracked") else v)
                     for k, v in state.items()}):
        weights, meta = _model(tmp_path, variant)
        load_l2g(weights, meta)


def test_a_config_of_a_billion_layers_is_refused_before_it_builds_one(tmp_path):
    """helper-35: the meta device allocates nothing but still builds each block's module."""
    for key, value in (("local_blocks", 10 ** 9), ("sampler_hidden", [8] * 10 ** 4)):
        weights, meta = _model(tmp_path, config={**TINY, key: value})
        with pytest.raises(InputError, match=f"l2g.json: config.{key} asks for more than 64 "
                                             "layers"):
            load_l2g(weights, meta)


@pytest.mark.parametrize("points", [10 ** 7, 10 ** 30])
def test_a_model_asking_for_too_many_points_is_refused(tmp_path, points):
    weights, meta = _model(tmp_path, points=points)
    with pytest.raises(InputError, match=r"l2g.json: 'points' must be an integer from 1 to "
                                         r"1,000,000"):
        load_l2g(weights, meta)


@pytest.mark.parametrize("key", ["neighbours", "local_k", "feature_dim"])
def test_a_config_size_of_a_billion_is_refused_before_it_allocates(tmp_path, key):
    """Built on the meta device first: 10^9 neighbours had taken 8 GB before the refusal."""
    import resource
    weights, meta = _model(tmp_path, config={**TINY, key: 10 ** 9})
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(InputError, match=r"l2g.json: config (needs clouds of at least 1\d{9} "
                                         r"points|makes a network of)"):
        load_l2g(weights, meta)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000  # KiB


def test_building_a_network_draws_the_random_stream_once(tmp_path):
    """The meta build of build_l2g leaves torch's stream to the real one, as L2G() alone."""
    torch.manual_seed(3)
    direct = L2G(**TINY).state_dict()
    torch.manual_seed(3)
    built = build_l2g(TINY, tmp_path, "config", 300).state_dict()
    assert all(torch.equal(direct[k], built[k]) for k in direct)


def test_synthetic_dataset_follows_the_contract(tmp_path):
    paths = write_dataset(tmp_path, per_kind=1, points=200, keypoints=10)
    cloud = np.load(paths.objects / "sphere_000" / "stitched.npy")
    kp = np.load(paths.keypoints / "sphere_000" / "stitched.npy")
    idx = np.load(paths.keypoints / "sphere_000" / "stitched_index.npy")
    assert cloud.shape == (3, 200) and kp.shape == (6, 10) and np.allclose(cloud[:, idx], kp[:3])
    with np.load(paths.labels / "sphere_000" / "stitched.npz") as f:
        S = f["S"]
    assert S.shape == (10, 10) and np.allclose(S, S.T) and S.max() > 0
