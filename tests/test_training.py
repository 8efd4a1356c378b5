"""Training end to end on tiny synthetic data: Lightning, MLflow, export, pretraining, overfitting."""

from __future__ import annotations

import http.server
import json
import logging
import os
import socket
import threading

import lightning as L
import numpy as np
import pytest
import torch

from helpers_model import TINY_MODEL, tiny_params, write_dataset
from stablegrasp.errors import InputError
from stablegrasp.model import L2G
from stablegrasp.model.data import GraspDataModule, GraspDataset, collate, load_object
from stablegrasp.model.module import L2GModule, top_grasp_quality
from stablegrasp.model.pretraining import MKL_CBWR, pretrain, reproducible_mkl
from stablegrasp.model import training
from stablegrasp.model.training import TrainPaths, require_server, train
from stablegrasp.model.weights import encoder_branches, load_l2g, load_pretrained_encoder, load_state


def module_for(params: dict) -> L2GModule:
    tp = params["train"]
    return L2GModule(L2G(**tp["model"]), tp["lr"], tp["weight_decay"], tp["lr_step_epochs"],
                     tp["lr_gamma"], tp["loss_weights"], tp["rotation_weight"],
                     tp["match_radius"])


def test_fast_dev_run(tmp_path):
    paths = write_dataset(tmp_path / "data", per_kind=2, points=200, keypoints=12)
    params = tiny_params(tmp_path)
    torch.set_num_threads(1)
    trainer = L.Trainer(fast_dev_run=True, accelerator="cpu", deterministic=True,
                        enable_progress_bar=False, enable_model_summary=False)
    trainer.fit(module_for(params), datamodule=GraspDataModule(params, paths))
    assert np.isfinite(float(trainer.callback_metrics["train/loss"]))
    assert "val/stability_ratio" in trainer.callback_metrics


def test_batches_hold_the_ground_truth(tmp_path):
    paths = write_dataset(tmp_path, per_kind=1, points=200, keypoints=12)
    tp = tiny_params(tmp_path)["train"]
    obj = load_object(paths, "sphere_000", "sphere", "stitched", tp, 0)
    item = GraspDataset([obj], 8, tp["augment"])[0]
    batch = collate([item, item])
    assert batch["points"].shape == (2, 200, 3) and batch["cls_label"].shape == (2, 8)
    assert batch["gt_mask"].sum() == 2 * len(obj.targets.positives)
    assert float(batch["cls_label"].mean()) == 0.5
    # the positives' contacts are keypoints of the (augmented) cloud
    kp = batch["keypoints"][0]
    assert torch.cdist(batch["gt_c1"][0], kp).min(1).values.max() < 1e-6
    assert obj.region.any() and obj.targets.s_max > 0


@pytest.mark.slow
def test_train_tracks_exports_and_is_deterministic(tmp_path):
    import mlflow

    paths = write_dataset(tmp_path / "data", per_kind=2, points=200, keypoints=12)
    params = tiny_params(tmp_path)
    outs = []
    for run in ("a", "b"):
        tp = TrainPaths(data=paths, models=tmp_path / run / "models",
                        metrics=tmp_path / run / "train.json", figures=tmp_path / run / "fig")
        figures = train(params, tp)
        outs.append(tp)
    a, b = outs
    assert (a.models / "l2g.pt").read_bytes() == (b.models / "l2g.pt").read_bytes()
    net, info = load_l2g(a.models / "l2g.pt", a.models / "l2g.json")
    assert info["config"] == params["train"]["model"] and info["points"] == 200
    split = json.loads((a.models / "split.json").read_text())
    assert sorted(split) == ["test", "train", "val"] and len(split["train"]) == 2
    assert (a.figures / "curves.png").stat().st_size > 0
    assert figures["epochs"] == 1 and set(figures["val_by_kind"]) == {"sphere", "rectangular_prism"}

    mlflow.set_tracking_uri(params["train"]["mlflow_uri"])
    client = mlflow.MlflowClient()
    runs = client.search_runs([client.get_experiment_by_name("stablegrasp").experiment_id])
    assert len(runs) == 2
    run = runs[0]
    assert run.data.params["train.lr"] == "0.001" and run.data.params["base.seed"]
    assert {"train/loss", "val/loss", "val/stability_ratio"} <= set(run.data.metrics)
    versions = client.search_model_versions("name = 'stablegrasp-l2g'")
    assert len(versions) == 2
    served = mlflow.pytorch.load_model(f"models:/stablegrasp-l2g/{versions[0].version}")
    cloud = torch.rand(1, 200, 3) - 0.5
    with torch.no_grad():
        packed, direct = served(cloud), net(cloud)
    assert packed.shape == (1, TINY_MODEL["candidates"], 8)
    assert torch.allclose(packed[..., 7], direct["score"], atol=1e-5)


def test_pretraining_asks_mkl_for_reproducible_results_unless_told_otherwise(monkeypatch):
    """MKL's default dispatch gave other last bits from one process to the next (measured by
    ``benchmarks/repeat_pretrain.py``); a mode the caller set is kept."""
    monkeypatch.delenv("MKL_CBWR", raising=False)
    assert reproducible_mkl() == MKL_CBWR == os.environ["MKL_CBWR"]
    monkeypatch.setenv("MKL_CBWR", "COMPATIBLE")
    assert reproducible_mkl() == "COMPATIBLE" == os.environ["MKL_CBWR"]


@pytest.mark.parametrize("setting, problem", [
    ({"accelerator": "bogus"}, "You selected an invalid accelerator name"),
    ({"devices": 0}, "`Trainer(devices=0)` value is not a valid input"),
    ({"strategy": "bogus"}, "You selected an invalid strategy name"),
])
def test_a_trainer_lightning_refuses_is_one_params_line_and_no_mlflow_run(tmp_path, setting,
                                                                         problem):
    import mlflow

    paths = write_dataset(tmp_path / "data", per_kind=2, points=200, keypoints=12)
    params = tiny_params(tmp_path)
    params["train"].update(setting)
    tp = TrainPaths(data=paths, models=tmp_path / "models", metrics=tmp_path / "train.json",
                    figures=tmp_path / "fig")
    with pytest.raises(InputError) as err:
        train(params, tp)
    assert str(err.value).startswith("params.yaml: train.accelerator, devices, num_nodes or "
                                     f"strategy: {problem}") and "\n" not in str(err.value)
    assert not (tmp_path / "models").exists()
    mlflow.set_tracking_uri(params["train"]["mlflow_uri"])
    assert mlflow.search_runs(search_all_experiments=True).empty


@pytest.mark.parametrize("uri, problem", [
    ("bogus://store", "Model registry functionality is unavailable; got unsupported URI"),
    ("{tmp}/mlruns", "The filesystem tracking backend (e.g., './mlruns') is in maintenance mode"),
])
def test_a_tracking_store_mlflow_refuses_is_one_params_line(tmp_path, monkeypatch, caplog, uri,
                                                            problem):
    monkeypatch.delenv("MLFLOW_ALLOW_FILE_STORE", raising=False)
    uri = uri.format(tmp=tmp_path)
    paths = write_dataset(tmp_path / "data", per_kind=2, points=200, keypoints=12)
    params = tiny_params(tmp_path)
    params["train"]["mlflow_uri"] = uri
    tp = TrainPaths(data=paths, models=tmp_path / "models", metrics=tmp_path / "train.json",
                    figures=tmp_path / "fig")
    with pytest.raises(InputError) as err:
        train(params, tp)
    assert str(err.value).startswith(f"params.yaml: train.mlflow_uri {uri!r}: {problem}")
    assert "\n" not in str(err.value) and not (tmp_path / "models").exists()
    assert not (tmp_path / "mlruns").exists()
    assert not [r for r in caplog.records if r.levelno >= logging.INFO]  # no "Seed set to" either


def test_a_bad_network_config_is_refused_before_the_data_is_read(tmp_path):
    """The config is checked first, by train and by pretrain: here the data folder does not
    exist, and the line is the config's (in train it used to come after about a minute of
    loading the real data, in pretrain after its clouds)."""
    params = tiny_params(tmp_path)
    params["train"]["model"]["local_widths"] = []
    tp = TrainPaths(data=tmp_path / "missing", models=tmp_path / "models",
                    metrics=tmp_path / "train.json", figures=tmp_path / "fig")
    refusal = ("^params.yaml: train.model is not a valid network config: local_widths must be "
               "a non-empty list")
    with pytest.raises(InputError, match=refusal):
        train(params, tp)
    assert not (tmp_path / "models").exists()
    with pytest.raises(InputError, match=refusal):
        pretrain(params, tmp_path / "missing", tmp_path / "deco.pt")
    assert not (tmp_path / "deco.pt").exists()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_an_absent_tracking_server_is_one_params_line_before_the_data_is_read(tmp_path):
    """Nothing listens at the URI: one line at once (MLflow's client retried for about four
    minutes, after the data had loaded); the data folder here does not exist."""
    uri = f"http://127.0.0.1:{_free_port()}"
    params = tiny_params(tmp_path)
    params["train"]["mlflow_uri"] = uri
    tp = TrainPaths(data=tmp_path / "missing", models=tmp_path / "models",
                    metrics=tmp_path / "train.json", figures=tmp_path / "fig")
    with pytest.raises(InputError) as err:
        train(params, tp)
    assert str(err.value).startswith(f"params.yaml: train.mlflow_uri {uri!r}: no server answers "
                                     "within 10 s (")
    assert "\n" not in str(err.value) and not (tmp_path / "models").exists()


def test_a_tracking_server_that_answers_passes_and_one_that_hangs_is_refused(monkeypatch):
    class Health(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (the handler's name)
            self.send_response(200 if self.path == "/health" else 404)
            self.end_headers()

        def log_message(self, *args):
            pass

    with http.server.ThreadingHTTPServer(("127.0.0.1", 0), Health) as server:
        threading.Thread(target=server.serve_forever, daemon=True).start()
        try:
            require_server(f"http://127.0.0.1:{server.server_address[1]}/")
            require_server(f"http://127.0.0.1:{server.server_address[1]}/proxy")  # a 404 answers too
        finally:
            server.shutdown()
    monkeypatch.setattr(training, "SERVICE_TIMEOUT", 0.5)
    with socket.socket() as silent:  # accepts connections, never answers
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        uri = f"http://127.0.0.1:{silent.getsockname()[1]}"
        with pytest.raises(InputError, match=rf"^params.yaml: train.mlflow_uri '{uri}': no server "
                                             r"answers within 0.5 s \(timed out\)$"):
            require_server(uri)
    require_server("sqlite:///mlflow.db")  # not a server: MLflow's to judge


def test_pretraining_on_fewer_than_two_clouds_is_a_params_error(tmp_path):
    paths = write_dataset(tmp_path / "data", per_kind=2, points=200, keypoints=12)
    params = tiny_params(tmp_path)
    params["pretrain"]["max_objects"] = 1
    with pytest.raises(InputError, match="^params.yaml: pretraining contrasts clouds in batches of "
                                         "two or more, .* leave 1 training cloud$"):
        pretrain(params, paths.objects, tmp_path / "deco.pt")
    assert not (tmp_path / "deco.pt").exists()


@pytest.mark.slow
def test_pretrain_writes_loadable_branches(tmp_path):
    paths = write_dataset(tmp_path / "data", per_kind=2, points=200, keypoints=12)
    params = tiny_params(tmp_path)
    params["train"]["threads"] = 2
    losses = pretrain(params, paths.objects, tmp_path / "deco.pt")
    assert np.isfinite(losses["denoising"]) and np.isfinite(losses["contrast"])
    # Two threads, and the same bytes again (seeded, no per-thread denormal flushing).
    assert pretrain(params, paths.objects, tmp_path / "again.pt") == losses
    assert (tmp_path / "again.pt").read_bytes() == (tmp_path / "deco.pt").read_bytes()
    net = L2G(**params["train"]["model"])
    before = net.encoder.fuse_local.weight.clone()
    fresh = {k: v.clone() for k, v in encoder_branches(net).items()}
    load_pretrained_encoder(net, tmp_path / "deco.pt")
    saved = load_state(tmp_path / "deco.pt")
    loaded = encoder_branches(net)
    # Every branch tensor is now the file's, and pretraining changed the weights it learned.
    assert set(loaded) == set(saved) and all(torch.equal(loaded[k], saved[k]) for k in saved)
    assert any(not torch.equal(loaded[k], fresh[k]) for k in saved if k.endswith("weight"))
    assert torch.equal(net.encoder.fuse_local.weight, before)


@pytest.mark.slow
def test_overfitting_one_object_recovers_its_best_grasp(tmp_path):
    torch.manual_seed(0)
    torch.set_num_threads(1)
    paths = write_dataset(tmp_path, per_kind=1, points=300, keypoints=20, seed=2)
    tp = tiny_params(tmp_path)["train"]
    obj = load_object(paths, "rectangular_prism_000", "rectangular_prism", "stitched", tp, 0)
    batch = collate([GraspDataset([obj], 16)[0]])
    module = L2GModule(L2G(**{**tp["model"], **TINY_MODEL}), 3e-3, 0.0, 100, 0.5,
                       tp["loss_weights"], tp["rotation_weight"])
    optimiser = torch.optim.Adam(module.parameters(), lr=3e-3)
    losses = []
    for _ in range(200):
        loss = module.losses(batch)["loss"]
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(float(loss))
    assert np.mean(losses[-10:]) < 0.2 * np.mean(losses[:10])
    with torch.no_grad():
        ratio, distance = top_grasp_quality(module.net.eval()(batch["points"]), batch)
    assert float(ratio) >= 0.9 and float(distance) < 5.0


def test_pair_distance_in_either_order():
    from stablegrasp.model.module import pair_distance
    g1, g2 = torch.tensor([[[0.0, 0, 0]]]), torch.tensor([[[1.0, 0, 0]]])
    c1 = torch.tensor([[[1.0, 0.05, 0], [0.0, 0, 0], [0.0, 0.2, 0]]])
    c2 = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0.1], [1.0, 0, 0]]])
    d = pair_distance(c1, c2, g1, g2, torch.ones(1, 1, dtype=torch.bool))
    assert torch.allclose(d, torch.tensor([[0.05, 0.1, 0.2]]))
    none = pair_distance(c1, c2, g1, g2, torch.zeros(1, 1, dtype=torch.bool))
    assert torch.isinf(none).all()
