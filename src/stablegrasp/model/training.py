"""The train stage's work: build L2G, train it with Lightning, track it in MLflow, export it.

:func:`train` seeds everything from ``base.seed``, splits and loads the data, optionally starts
the encoder from the pretext-trained weights, fits with a Lightning ``Trainer`` (accelerator,
devices, nodes and strategy straight from the params), keeps the epoch with the best validation
stability ratio, and writes ``models/l2g.pt``, ``models/l2g.json``, ``models/split.json``, the
training curves and ``reports/metrics/train.json``. MLflow receives every parameter, the per-epoch
metrics, the checkpoint and the final model (with a signature, registered under
``train.registered_model``).
"""

from __future__ import annotations

import contextlib
import logging
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import lightning as L
import numpy as np
import torch
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.loggers import MLFlowLogger

from stablegrasp.errors import SERVICE_TIMEOUT, InputError
from stablegrasp.model.data import DataPaths, GraspDataModule, ObjectData, GraspDataset, collate
from stablegrasp.model.l2g import L2G
from stablegrasp.model.module import L2GModule, top_grasp_quality
from stablegrasp.params import PARAMS_NAME, REPO_ROOT, int_seed
from stablegrasp.plots.training import plot_training_curves
from stablegrasp.model.weights import (build_l2g, check_l2g_config, load_pretrained_encoder,
                                        save_state)
from stablegrasp.storage import save_json

log = logging.getLogger(__name__)

#: The metric that picks the exported epoch, and which way is better.
MONITOR = ("val/stability_ratio", "max")


@dataclass(frozen=True)
class TrainPaths:
    """The train stage's inputs and outputs (defaults: this repository's)."""

    data: DataPaths = field(default_factory=DataPaths)
    models: Path = REPO_ROOT / "models"
    pretrained: Path = REPO_ROOT / "models" / "deco_pretrained.pt"
    metrics: Path = REPO_ROOT / "reports" / "metrics" / "train.json"
    figures: Path = REPO_ROOT / "reports" / "figures" / "train"


def flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (lists stay values)."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def resolve_tracking_uri(uri: str, root: Path = REPO_ROOT) -> str:
    """A relative ``sqlite:///file`` or plain path taken from the repository root (MLflow 3
    refuses a plain path, its file store, unless ``MLFLOW_ALLOW_FILE_STORE=true``)."""
    prefix = "sqlite:///"
    if uri.startswith(prefix) and not uri[len(prefix):].startswith("/"):
        return prefix + str((root / uri[len(prefix):]).resolve())
    if "://" not in uri and not Path(uri).is_absolute():
        return str((root / uri).resolve())
    return uri


def require_server(uri: str) -> None:
    """For an ``http(s)://`` tracking URI, an InputError naming ``train.mlflow_uri`` unless
    something answers at its ``/health`` (an MLflow server's) within ``SERVICE_TIMEOUT``; any
    HTTP answer will do (MLflow itself judges it). Other URIs are left to MLflow."""
    from urllib.error import HTTPError
    from urllib.request import urlopen

    if not uri.startswith(("http://", "https://")):
        return
    try:
        urlopen(uri.rstrip("/") + "/health", timeout=SERVICE_TIMEOUT).close()
    except HTTPError:
        pass
    except (OSError, ValueError) as exc:  # urllib's URLError and a timeout are OSErrors
        reason = getattr(exc, "reason", exc)
        raise InputError(PARAMS_NAME, f"train.mlflow_uri {uri!r}: no server answers within "
                                      f"{SERVICE_TIMEOUT:g} s ({reason})") from None


@contextlib.contextmanager
def store_errors(uri: str) -> Iterator[None]:
    """Inside the block, MLflow's refusal of the tracking store is one line naming
    ``train.mlflow_uri``."""
    from mlflow.exceptions import MlflowException

    try:
        yield
    except MlflowException as exc:
        raise InputError(PARAMS_NAME, f"train.mlflow_uri {uri!r}: "
                                      f"{str(exc).strip().splitlines()[0]}") from None


class History(Callback):
    """Collects the epoch-level metrics, one dict per epoch (with ``epoch``)."""

    def __init__(self) -> None:
        self.epochs: list[dict[str, float]] = []
        self.started = time.perf_counter()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
        self.epochs.append({"epoch": trainer.current_epoch, **metrics})
        log.info("epoch %d (%.0f s): %s", trainer.current_epoch,
                 time.perf_counter() - self.started,
                 ", ".join(f"{k} {v:.4g}" for k, v in sorted(metrics.items())))


def quality_by_kind(net: L2G, objects: list[ObjectData], batch_size: int) -> dict[str, dict]:
    """Per kind: mean keypoint-proxy stability ratio and pair distance (mm) of the top grasps."""
    loader = torch.utils.data.DataLoader(GraspDataset(objects, 2), batch_size=batch_size,
                                         collate_fn=collate)
    ratios, distances = [], []
    net.eval()
    with torch.no_grad():
        for batch in loader:
            r, d = top_grasp_quality(net(batch["points"]), batch)
            ratios.append(r)
            distances.append(d)
    ratio, distance = torch.cat(ratios).numpy(), torch.cat(distances).numpy()
    kinds = np.array([o.kind for o in objects])
    return {str(kind): {"stability_ratio": float(ratio[kinds == kind].mean()),
                   "pair_distance_mm": float(distance[kinds == kind].mean()),
                   "objects": int((kinds == kind).sum())}
            for kind in dict.fromkeys(kinds)}


class ServedL2G(torch.nn.Module):
    """L2G as MLflow serves it: clouds (B, N, 3) -> one tensor (B, M, 8), columns c1 (3), c2 (3),
    cos theta, score (MLflow's PyTorch flavour wants a single output tensor)."""

    def __init__(self, net: L2G):
        super().__init__()
        self.net = net

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        out = self.net(points)
        return torch.cat([out["c1"], out["c2"], out["cos_theta"][..., None],
                          out["score"][..., None]], dim=-1)


def log_final_model(net: L2G, points: int, registered_model: str) -> None:
    """Log ``net`` as an MLflow model (signature from an example cloud) in the active run."""
    import mlflow
    from mlflow.models import infer_signature

    example = np.zeros((1, points, 3), dtype=np.float32)
    example[0, :, 0] = np.linspace(-1.0, 1.0, points)
    served = ServedL2G(net).eval()
    with torch.no_grad():
        output = served(torch.from_numpy(example)).numpy()
    mlflow.pytorch.log_model(served, name="model", input_example=example,
                             signature=infer_signature(example, output),
                             registered_model_name=registered_model,
                             pip_requirements=[f"torch=={torch.__version__.split('+')[0]}",
                                               f"numpy=={np.__version__}"])


def train(params: dict[str, Any], paths: TrainPaths = TrainPaths(),
          fast_dev_run: bool = False) -> dict[str, Any]:
    """Train, track and export L2G; returns the figures written to ``reports/metrics/train.json``.

    params : the whole of ``params.yaml`` (``base.seed``, ``train``; every key goes to MLflow).
    """
    import mlflow

    tp = params["train"]
    torch.set_num_threads(int(tp["threads"]) or os.cpu_count() or 1)
    torch.set_flush_denormal(True)  # subnormal floats are many times slower on a CPU
    # verbose=False: Lightning's "Seed set to ..." line would precede a bad-input error's one line
    L.seed_everything(int_seed(params["base"]["seed"], "train"), workers=True, verbose=False)
    started = time.perf_counter()
    config = tp["model"]
    check_l2g_config(config, PARAMS_NAME, "train.model")
    require_server(tp["mlflow_uri"])  # before the data, not after MLflow's minutes of retries
    data = GraspDataModule(params, paths.data)
    data.setup()
    points = int(data.objects["train"][0].points.shape[0])
    net = build_l2g(config, PARAMS_NAME, "train.model", points)
    if tp["pretrained"]:
        load_pretrained_encoder(net, paths.pretrained)
    module = L2GModule(net, lr=float(tp["lr"]), weight_decay=float(tp["weight_decay"]),
                       lr_step_epochs=tp["lr_step_epochs"], lr_gamma=tp["lr_gamma"],
                       loss_weights=tp["loss_weights"], rotation_weight=tp["rotation_weight"],
                       match_radius=float(tp["match_radius"]))
    tracking_uri = resolve_tracking_uri(tp["mlflow_uri"])
    artifacts = (REPO_ROOT / tp["mlflow_artifacts"]).resolve().as_uri()
    with store_errors(tp["mlflow_uri"]):  # a scheme MLflow has no store for
        logger = MLFlowLogger(experiment_name=tp["experiment"], tracking_uri=tracking_uri,
                              artifact_location=artifacts, log_model=True)
    history = History()
    with tempfile.TemporaryDirectory(prefix="l2g-ckpt-") as ckpt_dir:
        checkpoint = ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor=MONITOR[0],
                                     mode=MONITOR[1], save_top_k=1)
        try:
            trainer = L.Trainer(max_epochs=tp["max_epochs"], accelerator=tp["accelerator"],
                                devices=tp["devices"], num_nodes=tp["num_nodes"],
                                strategy=tp["strategy"], deterministic=True, logger=logger,
                                callbacks=[checkpoint, history], log_every_n_steps=1,
                                fast_dev_run=fast_dev_run, enable_model_summary=False)
        except (MisconfigurationException, ValueError, TypeError) as exc:
            raise InputError(PARAMS_NAME, "train.accelerator, devices, num_nodes or strategy: "
                                          f"{str(exc).splitlines()[0]}") from None
        with store_errors(tp["mlflow_uri"]):  # the store refuses (a file store) or is away
            logger.log_hyperparams(flatten(params))  # after the Trainer: a refused one logs no run
        trainer.fit(module, datamodule=data)
        best = checkpoint.best_model_path
        if best:
            state = torch.load(best, weights_only=True, map_location="cpu")["state_dict"]
            module.load_state_dict(state)
    seconds = time.perf_counter() - started
    if not trainer.is_global_zero:
        return {}
    net.eval()
    paths.models.mkdir(parents=True, exist_ok=True)
    save_state(net.state_dict(), paths.models / "l2g.pt")
    save_json(paths.models / "l2g.json", {"config": config, "points": points,
                                          "params": {"base": params["base"], "train": tp}})
    save_json(paths.models / "split.json", data.split)
    val = quality_by_kind(net, data.objects["val"], tp["batch_size"])
    figures = {
        "epochs": len(history.epochs), "seconds": round(seconds, 1),
        "best_epoch": _best_epoch(history.epochs),
        "val_by_kind": val,
        "history": history.epochs,
    }
    save_json(paths.metrics, {k: v for k, v in figures.items() if k != "history"})
    save_json(paths.figures / "history.json", history.epochs)
    plot_training_curves(history.epochs, paths.figures / "curves.png")
    mlflow.set_tracking_uri(tracking_uri)
    with mlflow.start_run(run_id=logger.run_id):
        mlflow.log_metric("train/seconds", seconds)
        for kind, q in val.items():
            mlflow.log_metric(f"val/stability_ratio/{kind}", q["stability_ratio"])
        mlflow.log_artifact(str(paths.figures / "curves.png"))
        log_final_model(net, points, tp["registered_model"])
    log.info("trained %d epochs in %.0f s", len(history.epochs), seconds)
    return figures


def _best_epoch(epochs: list[dict[str, float]]) -> int | None:
    scored = [e for e in epochs if MONITOR[0] in e]
    if not scored:
        return None
    return int(max(scored, key=lambda e: e[MONITOR[0]])["epoch"])
