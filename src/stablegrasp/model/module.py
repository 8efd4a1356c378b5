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
from stablegrasp.params import LOSSES

#: Metres to millimetres.
MM = 1000.0


def pair_distance(c1: torch.Tensor, c2: torch.Tensor, gt_c1: torch.Tensor, gt_c2: torch.Tensor,
                  gt_mask: torch.Tensor, combine=torch.maximum) -> torch.Tensor:
    """Distance (B, M) of each grasp c1, c2 (B, M, 3) to the nearest positive gt_c1, gt_c2
    (B, P, 3) where gt_mask (B, P), in the better contact order; ``combine`` joins the two
    contacts' distances (max: both within; mean: on average). No positive: inf."""
    def far(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return (a[:, :, None, :] - b[:, None, :, :]).norm(dim=-1)
    straight = combine(far(c1, gt_c1), far(c2, gt_c2))
    swapped = combine(far(c1, gt_c2), far(c2, gt_c1))
    d = torch.minimum(straight, swapped).masked_fill(~gt_mask[:, None, :], float("inf"))
    return d.min(dim=2).values


def _mean(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a + b) / 2.0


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
    d = pair_distance(c1[:, None], c2[:, None], batch["gt_c1"], batch["gt_c2"], batch["gt_mask"],
                      _mean)[:, 0]
    return ratio, d * batch["scale"] * MM


class L2GModule(L.LightningModule):
    """L2G's training: ``net`` an :class:`L2G`; weights of the four losses; Adam with step LR.

    With ``match_radius`` (metres) > 0 the classifier also learns on the regressor's own grasps
    (their contacts and angle held fixed), labelled positive when both contacts lie within
    ``match_radius`` of a positive's: it then ranks the grasps it will actually be asked to rank,
    regressor errors included. L2G trains it on ground-truth grasps only (``match_radius = 0``).
    """

    def __init__(self, net: L2G, lr: float, weight_decay: float, lr_step_epochs: int,
                 lr_gamma: float, loss_weights: dict[str, float], rotation_weight: float,
                 match_radius: float = 0.0):
        super().__init__()
        self.net = net
        self.save_hyperparameters(ignore=["net"])
        self.loss_weights = {k: float(loss_weights[k]) for k in LOSSES}

    def losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The four losses and ``loss`` (their weighted sum) of one batch, projection path."""
        net, points = self.net, batch["points"]
        features, _, generated = net.encode(points)
        c1 = net.sampler.project(generated, points)
        nbr = net.neighbourhood(c1, points, features)
        c2, cos_theta = net.regressor(nbr, c1)
        logits = net.score(batch["cls_c1"], batch["cls_c2"], batch["cls_cos"], points, features)
        labels = batch["cls_label"]
        if self.hparams.match_radius > 0:
            with torch.no_grad():
                hit = pair_distance(c1, c2, batch["gt_c1"], batch["gt_c2"], batch["gt_mask"]
                                    ) <= self.hparams.match_radius / batch["scale"][:, None]
            own = net.classifier(nbr, c2.detach(), cos_theta.detach())
            logits, labels = torch.cat([logits, own], 1), torch.cat([labels, hit.float()], 1)
        parts = {
            "simplification": simplification_loss(generated, points, batch["region"]),
            "projection": net.sampler.sigma(),
            "prediction": prediction_loss(c1, c2, cos_theta, batch["gt_c1"], batch["gt_c2"],
                                          batch["gt_cos"], batch["gt_mask"],
                                          self.hparams.rotation_weight),
            "classification": classification_loss(logits, labels),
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
