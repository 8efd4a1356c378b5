"""DeCo's pretext tasks on the training clouds: denoising (local branch), contrast (global branch).

The local branch learns to move noisy points (Gaussian, ``pretrain.noise_sigma`` in the normalised
frame) back onto the clean cloud; the global branch learns, SimCLR-style (NT-Xent at
``pretrain.temperature``), that two views of one object are alike and views of different objects
are not. A view removes the ``pretrain.crop`` fraction of points nearest a random viewpoint
(refilled by repeats, so every view has N points), rotates about the vertical, scales and jitters.
The encoder is the one ``train.model`` builds; its two branches go to ``models/deco_pretrained.pt``.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from stablegrasp.errors import InputError
from stablegrasp.layout import read_index
from stablegrasp.model.clouds import normalise
from stablegrasp.model.deco import ContrastHead, DenoiseHead, DeCoEncoder
from stablegrasp.model.split import split_objects
from stablegrasp.model.weights import build_l2g, check_l2g_config, encoder_branches, save_state
from stablegrasp.params import PARAMS_NAME, REPO_ROOT, int_seed
from stablegrasp.storage import load_npy

log = logging.getLogger(__name__)

#: Jitter of a contrastive view, in the normalised frame.
VIEW_JITTER = 0.005

#: MKL's conditional numerical reproducibility for pretraining's matrix products: the AVX2 code
#: branch, strict mode. On two threads MKL's default dispatch gave other last bits from one process
#: to the next (2 or 3 different weight files in 6 or 7 runs on 60 objects; measured by
#: ``benchmarks/repeat_pretrain.py``); in this mode every run agreed, at about the same speed. MKL
#: reads it at its first call, so a process that used MKL before :func:`pretrain` keeps its mode.
MKL_CBWR = "AVX2,STRICT"


def reproducible_mkl() -> str:
    """Ask MKL for reproducible results (``MKL_CBWR``) unless the caller set a mode; returns it."""
    return os.environ.setdefault("MKL_CBWR", MKL_CBWR)


def random_view(points: torch.Tensor, crop: float, scale: tuple[float, float]) -> torch.Tensor:
    """A random view (B, N, 3) of clouds (B, N, 3) for the contrastive task."""
    b, n, _ = points.shape
    viewpoint = F.normalize(torch.randn(b, 1, 3), dim=-1) * 2.0
    keep = n - int(round(crop * n))
    kept = ((points - viewpoint) ** 2).sum(-1).topk(keep, dim=1).indices
    refill = torch.randint(keep, (b, n - keep))
    index = torch.cat([kept, torch.gather(kept, 1, refill)], dim=1)
    view = torch.gather(points, 1, index[..., None].expand(-1, -1, 3))
    angle = torch.rand(b) * 2 * math.pi
    c, s, z, o = torch.cos(angle), torch.sin(angle), torch.zeros(b), torch.ones(b)
    rot = torch.stack([c, -s, z, s, c, z, z, z, o], dim=1).view(b, 3, 3)
    factor = torch.empty(b, 1, 1).uniform_(*scale)
    return view @ rot.transpose(1, 2) * factor + torch.randn_like(view) * VIEW_JITTER


def nt_xent(za: torch.Tensor, zb: torch.Tensor, temperature: float) -> torch.Tensor:
    """SimCLR's loss for unit embeddings za, zb (B, D) of two views of the same B objects."""
    z = torch.cat([za, zb])
    sim = z @ z.T / temperature
    sim.fill_diagonal_(float("-inf"))
    b = len(za)
    target = torch.cat([torch.arange(b, 2 * b), torch.arange(b)])
    return F.cross_entropy(sim, target)


def pretext_losses(encoder: DeCoEncoder, denoise: DenoiseHead, contrast: ContrastHead,
                   points: torch.Tensor, pp: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
    """(denoising MSE, contrastive NT-Xent) of one batch of clean clouds (B, N, 3)."""
    noisy = points + torch.randn_like(points) * pp["noise_sigma"]
    denoising = F.mse_loss(noisy + denoise(encoder.local_features(noisy)), points)
    views = [random_view(points, pp["crop"], tuple(pp["scale"])) for _ in range(2)]
    embeddings = [contrast(encoder.global_descriptor(v)) for v in views]
    return denoising, nt_xent(*embeddings, pp["temperature"])


def load_training_clouds(params: dict[str, Any], objects_dir: Path) -> torch.Tensor:
    """The normalised clouds (T, N, 3) of the training split (``pretrain.max_objects`` > 0 caps T)."""
    tp, pp = params["train"], params["pretrain"]
    index = read_index(objects_dir / "index.json")
    ids = split_objects(index, tp["split"], int(params["base"]["seed"]))["train"]
    if pp["max_objects"]:
        ids = ids[:: max(1, math.ceil(len(ids) / pp["max_objects"]))]
    clouds = [normalise(load_npy(objects_dir / oid / f"{tp['cloud_source']}.npy").T)[0]
              for oid in ids]
    return torch.from_numpy(np.stack(clouds))


def pretrain(params: dict[str, Any], objects_dir: Path = REPO_ROOT / "data" / "objects",
             out: Path = REPO_ROOT / "models" / "deco_pretrained.pt") -> dict[str, float]:
    """Run both pretext tasks for ``pretrain.epochs``; save the branches; returns the last losses."""
    tp, pp = params["train"], params["pretrain"]
    reproducible_mkl()
    torch.set_num_threads(int(tp["threads"]) or os.cpu_count() or 1)
    # Subnormals are not flushed here: the flag is per thread, so with two threads a result
    # depended on which thread computed which chunk, and two runs differed in the last bits.
    torch.set_flush_denormal(False)
    torch.manual_seed(int_seed(params["base"]["seed"], "pretrain"))
    check_l2g_config(tp["model"], PARAMS_NAME, "train.model")
    clouds = load_training_clouds(params, objects_dir)
    if len(clouds) < 2:
        raise InputError(PARAMS_NAME, f"pretraining contrasts clouds in batches of two or more, "
                                      f"but pretrain.max_objects and train.split leave "
                                      f"{len(clouds)} training cloud")
    net = build_l2g(tp["model"], PARAMS_NAME, "train.model", clouds.shape[1])
    encoder = net.encoder.train()
    denoise = DenoiseHead(encoder.local.width)
    contrast = ContrastHead(encoder.global_dim)
    parameters = [*encoder.parameters(), *denoise.parameters(), *contrast.parameters()]
    optimiser = torch.optim.Adam(parameters, lr=pp["lr"])
    batch = int(pp["batch_size"])
    last: dict[str, float] = {}
    for epoch in range(int(pp["epochs"])):
        order = torch.randperm(len(clouds))
        steps = [order[i:i + batch] for i in range(0, len(order) - 1, batch)
                 if len(order[i:i + batch]) > 1]
        sums = np.zeros(2)
        for idx in tqdm(steps, desc=f"pretrain epoch {epoch}", disable=None):
            denoising, contrastive = pretext_losses(encoder, denoise, contrast, clouds[idx], pp)
            optimiser.zero_grad()
            (denoising + contrastive).backward()
            optimiser.step()
            sums += [denoising.item(), contrastive.item()]
        last = {"denoising": float(sums[0]) / len(steps), "contrast": float(sums[1]) / len(steps)}
        log.info("pretrain epoch %d: denoising %.5f, contrast %.4f", epoch, *last.values())
    save_state(encoder_branches(net), out)
    return last
