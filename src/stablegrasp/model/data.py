"""The training data: objects split by shape, their ground truth, augmentation, and the loaders.

Each object is read once (its cloud, keypoints and labels, ``docs/data.md``), normalised to the
unit sphere, and given its ground truth (:mod:`stablegrasp.model.targets`): the positive grasps,
a sample of negatives, and the contact region the sampler should cover (the cloud points within
``train.contact_radius`` of a positive's contact). Every training item is augmented afresh: a
rotation about the vertical (which leaves the approach angles unchanged) and Gaussian jitter.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from stablegrasp.errors import InputError
from stablegrasp.layout import read_index, read_keypoints, read_labels
from stablegrasp.model.clouds import normalise
from stablegrasp.model.split import split_objects
from stablegrasp.model.targets import GraspTargets, grasp_targets
from stablegrasp.params import REPO_ROOT, rng
from stablegrasp.storage import load_npy


@dataclass(frozen=True)
class DataPaths:
    """Where the pipeline's inputs lie (defaults: this repository's ``data/``)."""

    objects: Path = REPO_ROOT / "data" / "objects"
    keypoints: Path = REPO_ROOT / "data" / "keypoints"
    labels: Path = REPO_ROOT / "data" / "labels"


@dataclass
class ObjectData:
    """One object ready for training, in its normalised frame.

    points : (N, 3) float32; keypoint_index : (n,) int64; ratio : (n, n) float32 S / S_max;
    region : (N,) bool the contact region; centre (3,), scale; targets its ground truth.
    """

    oid: str
    kind: str
    points: np.ndarray
    keypoint_index: np.ndarray
    ratio: np.ndarray
    region: np.ndarray
    centre: np.ndarray
    scale: float
    targets: GraspTargets = field(repr=False)


def load_object(paths: DataPaths, oid: str, kind: str, source: str, train: dict,
                seed: int) -> ObjectData:
    """Read and prepare object ``oid`` from the ``source`` clouds (``train`` = params' group)."""
    cloud = load_npy(paths.objects / oid / f"{source}.npy")
    _, keypoints, _ = read_keypoints(paths.keypoints / oid / f"{source}.npy")
    index = load_npy(paths.keypoints / oid / f"{source}_index.npy").astype(np.int64)
    n = len(keypoints)
    S = read_labels(paths.labels / oid / f"{source}.npz", n)["S"]
    if cloud.ndim != 2 or cloud.shape[0] != 3:
        raise InputError(paths.objects / oid / f"{source}.npy", f"expected (3, n), got {cloud.shape}")
    if index.shape != (n,) or index.min() < 0 or index.max() >= cloud.shape[1]:
        raise InputError(paths.keypoints / oid / f"{source}_index.npy", "bad keypoint indices")
    world = cloud.T.astype(np.float64)
    targets = grasp_targets(S, keypoints, world,
                            train["positive_ratio"], train["negative_ratio"],
                            train["negatives"], rng(seed, "train", "negatives", oid))
    points, centre, scale = normalise(world)
    contacts = points[index[np.unique(targets.positives)]]
    if len(contacts):
        d2 = ((points[:, None, :] - contacts[None]) ** 2).sum(-1).min(1)
        region = d2 <= (train["contact_radius"] / scale) ** 2
    else:
        region = np.zeros(len(points), dtype=bool)
    ratio = (S / targets.s_max if targets.s_max > 0 else np.zeros_like(S)).astype(np.float32)
    return ObjectData(oid, kind, points, index, ratio, region, centre, scale, targets)


class GraspDataset(Dataset):
    """Items of :func:`collate` for a list of objects; ``augment`` = params' ``train.augment``.

    The classifier's grasps of each item are drawn afresh from torch's generator: half from the
    positives and half from the negatives (all from one kind if the other is empty), each in a
    random contact order.
    """

    def __init__(self, objects: list[ObjectData], classifier_grasps: int,
                 augment: dict | None = None):
        self.objects = objects
        self.classifier_grasps = classifier_grasps
        self.augment = augment or {}

    def __len__(self) -> int:
        return len(self.objects)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        obj = self.objects[i]
        points = torch.from_numpy(obj.points)
        if self.augment.get("rotate_z"):
            a = float(torch.rand(()) * 2 * np.pi)
            c, s = np.cos(a), np.sin(a)
            rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=points.dtype)
            points = points @ rot.T
        if self.augment.get("jitter"):
            points = points + torch.randn_like(points) * (self.augment["jitter"] / obj.scale)
        keypoints = points[torch.from_numpy(obj.keypoint_index)]
        t = obj.targets
        pos = torch.from_numpy(t.positives)
        neg = torch.from_numpy(t.negatives)
        half = self.classifier_grasps // 2 if len(pos) and len(neg) else (
            self.classifier_grasps if len(pos) else 0)
        pairs, labels, thetas = [], [], []
        for source, theta, label, count in ((pos, t.positive_theta, 1.0, half),
                                            (neg, t.negative_theta, 0.0,
                                             self.classifier_grasps - half)):
            if count == 0:
                continue
            pick = torch.randint(len(source), (count,))
            chosen = source[pick]
            swap = torch.rand(count) < 0.5
            pairs.append(torch.where(swap[:, None], chosen.flip(1), chosen))
            thetas.append(torch.from_numpy(theta)[pick])
            labels.append(torch.full((count,), label))
        pairs_t = torch.cat(pairs)
        return {
            "points": points,
            "region": torch.from_numpy(obj.region),
            "gt_c1": keypoints[pos[:, 0]], "gt_c2": keypoints[pos[:, 1]],
            "gt_cos": torch.cos(torch.from_numpy(t.positive_theta)).float(),
            "cls_c1": keypoints[pairs_t[:, 0]], "cls_c2": keypoints[pairs_t[:, 1]],
            "cls_cos": torch.cos(torch.cat(thetas)).float(), "cls_label": torch.cat(labels),
            "keypoints": keypoints, "ratio": torch.from_numpy(obj.ratio),
            "scale": torch.tensor(obj.scale, dtype=torch.float32),
        }


def collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack items; the positives (variable in number) are padded, with ``gt_mask`` (B, P).

    Returns points (B, N, 3), region (B, N), gt_c1/gt_c2 (B, P, 3), gt_cos (B, P), cls_c1/cls_c2
    (B, G, 3), cls_cos/cls_label (B, G), keypoints (B, n, 3), ratio (B, n, n), scale (B,).
    """
    out: dict[str, torch.Tensor] = {}
    p_max = max(1, max(len(it["gt_c1"]) for it in items))
    for key in ("gt_c1", "gt_c2", "gt_cos"):
        padded = []
        for it in items:
            v = it[key]
            pad = torch.zeros((p_max - len(v), *v.shape[1:]), dtype=v.dtype)
            padded.append(torch.cat([v, pad]))
        out[key] = torch.stack(padded)
    out["gt_mask"] = torch.stack([torch.arange(p_max) < len(it["gt_c1"]) for it in items])
    for key in items[0]:
        if key not in out:
            out[key] = torch.stack([it[key] for it in items])
    return out


class GraspDataModule(L.LightningDataModule):
    """Splits ``data/objects/index.json`` and serves the train and validation objects.

    params : the whole of ``params.yaml`` (uses ``base.seed`` and ``train``).
    """

    def __init__(self, params: dict[str, Any], paths: DataPaths = DataPaths()):
        super().__init__()
        self.train_params = params["train"]
        self.seed = int(params["base"]["seed"])
        self.paths = paths
        index = read_index(paths.objects / "index.json")
        self.kinds = {o["id"]: o["kind"] for o in index}
        self.split = split_objects(index, self.train_params["split"], self.seed)
        self.objects: dict[str, list[ObjectData]] = {}

    def _load(self, name: str) -> list[ObjectData]:
        if name not in self.objects:
            tp = self.train_params
            self.objects[name] = [load_object(self.paths, oid, self.kinds[oid], tp["cloud_source"],
                                              tp, self.seed) for oid in self.split[name]]
        return self.objects[name]

    def setup(self, stage: str | None = None) -> None:
        self._load("train")
        self._load("val")

    def _loader(self, name: str, augment: dict | None, shuffle: bool) -> DataLoader:
        tp = self.train_params
        dataset = GraspDataset(self._load(name), tp["classifier_grasps"], augment)
        return DataLoader(dataset, batch_size=tp["batch_size"], shuffle=shuffle,
                          num_workers=tp["num_workers"], collate_fn=collate,
                          persistent_workers=tp["num_workers"] > 0)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", self.train_params["augment"], shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", None, shuffle=False)
