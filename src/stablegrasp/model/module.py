"""The LightningModule of L2G: its losses, the optimiser with a step learning rate, the metrics.

Metrics are namespaced ``train/...`` and ``val/...``: the four losses and their weighted total,
and on validation two quality figures of the top-scored grasp of each object (the network in eval
mode, as at inference): ``val/stability_ratio``, the S / S_max of the keypoint pair nearest its
two contacts (a proxy for the evaluation's ratio on the mesh), and ``val/pair_distance_mm``, the
mean distance of its contacts to those of the nearest positive.
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch

from stablegrasp.model.l2g import L2G
from stablegrasp.model.losses import (classification_loss, prediction_loss,
                                      simplification_loss)

LOSSES = ("simplification", "projection", "prediction", "classification")
#: Metres to millimetres.
MM = 1000.0


def top_grasp_quality(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor]
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """Stability ratio (B,) and pair distance in mm (B,) of each object's top-scored grasp.

    out : the network's eval-mode output; batch : as :func:`stablegrasp.model.data.collate`.
    """
    top = out["score"].argmax(dim=1)
    rows = torch.arange(len(top))
    c1, c2 = out["c1"][rows, top], out["c2"][rows, top]
    kp = batch["keypoints"]
    i = ((kp - c1[:, None]) ** 2).sum(-1).argmin(1)
    j = ((kp - c2[:, None]) ** 2).sum(-1).argmin(1)
    ratio = torch.where(i == j, torch.zeros_like(c1[:, 0]), batch["ratio"][rows, i, j])
    g1, g2, mask = batch["gt_c1"], batch["gt_c2"], batch["gt_mask"]
    straight = (g1 - c1[:, None]).norm(dim=-1) + (g2 - c2[:, None]).norm(dim=-1)
    swapped = (g2 - c1[:, None]).norm(dim=-1) + (g1 - c2[:, None]).norm(dim=-1)
    d = torch.minimum(straight, swapped).masked_fill(~mask, float("inf")).min(1).values / 2.0
    return ratio, d * batch["scale"] * MM


class L2GModule(L.LightningModule):
    """L2G's training: ``net`` an :class:`L2G`; weights of the four losses; Adam with step LR."""

    def __init__(self, net: L2G, lr: float, weight_decay: float, lr_step_epochs: int,
                 lr_gamma: float, loss_weights: dict[str, float], rotation_weight: float):
        super().__init__()
        self.net = net
        self.save_hyperparameters(ignore=["net"])
        self.loss_weights = {k: float(loss_weights[k]) for k in LOSSES}

    def losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The four losses and ``loss`` (their weighted sum) of one batch, projection path."""
        net, points = self.net, batch["points"]
        features, _, generated = net.encode(points)
        c1 = net.sampler.project(generated, points)
        c2, cos_theta = net.regressor(net.neighbourhood(c1, points, features), c1)
        logits = net.score(batch["cls_c1"], batch["cls_c2"], batch["cls_cos"], points, features)
        parts = {
            "simplification": simplification_loss(generated, points, batch["region"]),
            "projection": net.sampler.sigma(),
            "prediction": prediction_loss(c1, c2, cos_theta, batch["gt_c1"], batch["gt_c2"],
                                          batch["gt_cos"], batch["gt_mask"],
                                          self.hparams.rotation_weight),
            "classification": classification_loss(logits, batch["cls_label"]),
        }
        parts["loss"] = sum(self.loss_weights[k] * parts[k] for k in LOSSES)
        return parts

    def _log_parts(self, stage: str, parts: dict[str, torch.Tensor], batch_size: int) -> None:
        for name, value in parts.items():
            self.log(f"{stage}/{name}", value, on_step=False, on_epoch=True,
                     prog_bar=name == "loss", batch_size=batch_size)

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        parts = self.losses(batch)
        self._log_parts("train", parts, len(batch["points"]))
        return parts["loss"]

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        size = len(batch["points"])
        self._log_parts("val", self.losses(batch), size)
        ratio, distance = top_grasp_quality(self.net(batch["points"]), batch)
        self.log("val/stability_ratio", ratio.mean(), on_epoch=True, prog_bar=True,
                 batch_size=size)
        self.log("val/pair_distance_mm", distance.mean(), on_epoch=True, batch_size=size)

    def configure_optimizers(self) -> dict[str, Any]:
        hp = self.hparams
        optimiser = torch.optim.Adam(self.parameters(), lr=hp.lr, weight_decay=hp.weight_decay)
        schedule = torch.optim.lr_scheduler.StepLR(optimiser, step_size=hp.lr_step_epochs,
                                                   gamma=hp.lr_gamma)
        return {"optimizer": optimiser, "lr_scheduler": {"scheduler": schedule, "interval": "epoch"}}
