"""Helpers of the scale-out tests: tiny labelling inputs, and a two-process DDP training script.

``python tests/helpers_cluster.py OUT`` trains one step of the real :class:`L2GModule` on tiny
synthetic data with the Trainer built from the ``train`` params exactly as the train stage builds
it (``accelerator``, ``devices``, ``num_nodes``, ``strategy``), here ``cpu``, 2 devices, ``ddp``
(gloo on the CPU). Lightning relaunches this script for rank 1; each rank writes
``OUT/rank<r>.npz`` with its world size, backend, and its parameters before and after the step.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from stablegrasp.shapes import SOURCES
from stablegrasp.storage import save_json, save_npy, save_npz

#: Processes of the DDP run.
DDP_DEVICES = 2


def write_label_inputs(root: Path, per_kind: int = 2, keypoints: int = 12, seed: int = 0
                       ) -> tuple[Path, Path]:
    """``(objects_dir, keypoints_dir)`` of spheres and boxes for the label stage: index.json,
    meta.json (kind, mass, centre of mass) and (6, keypoints) keypoints of every source."""
    from helpers_model import box_cloud, sphere_cloud

    rng = np.random.default_rng(seed)
    objects, kp_dir = root / "objects", root / "keypoints"
    index = []
    for kind in ("sphere", "rectangular_prism"):
        for k in range(per_kind):
            oid = f"{kind}_{k:03d}"
            if kind == "sphere":
                radius = rng.uniform(0.02, 0.035)
                pts, nrm = sphere_cloud(radius, keypoints, rng)
                volume, com = 4 / 3 * np.pi * radius ** 3, [0.0, 0.0, radius]
            else:
                size = rng.uniform([0.02, 0.03, 0.03], [0.04, 0.07, 0.08])
                pts, nrm = box_cloud(size, keypoints, rng)
                volume, com = float(np.prod(size)), [0.0, 0.0, size[2] / 2]
            save_json(objects / oid / "meta.json", {"id": oid, "kind": kind,
                                                    "mass": 700.0 * volume,
                                                    "center_of_mass": com})
            for source in SOURCES:
                jitter = rng.normal(scale=1e-4, size=pts.shape)
                save_npy(kp_dir / oid / f"{source}.npy",
                         np.concatenate([pts + jitter, nrm], axis=1).T.astype(np.float32))
            index.append({"id": oid, "kind": kind})
    save_json(objects / "index.json", {"objects": index})
    return objects, kp_dir


def ddp_step(out: Path) -> None:
    """Train one DDP step (see the module docstring) and write this rank's ``rank<r>.npz``."""
    import lightning as L
    import torch
    import torch.distributed as dist

    from helpers_model import tiny_params, write_dataset
    from stablegrasp.model import L2G
    from stablegrasp.model.data import GraspDataModule
    from stablegrasp.model.module import L2GModule

    torch.set_num_threads(1)
    paths = write_dataset(out / "data", per_kind=4, points=128, keypoints=12)
    params = tiny_params(out)
    tp = params["train"]
    tp.update(batch_size=1, classifier_grasps=8, accelerator="cpu", devices=DDP_DEVICES,
              num_nodes=1, strategy="ddp")
    L.seed_everything(0, workers=True)
    net = L2G(**tp["model"])
    before = torch.cat([p.detach().flatten().clone() for p in net.parameters()]).numpy()
    module = L2GModule(net, tp["lr"], tp["weight_decay"], tp["lr_step_epochs"], tp["lr_gamma"],
                       tp["loss_weights"], tp["rotation_weight"])
    trainer = L.Trainer(max_steps=1, accelerator=tp["accelerator"], devices=tp["devices"],
                        num_nodes=tp["num_nodes"], strategy=tp["strategy"], deterministic=True,
                        limit_val_batches=0, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False)
    trainer.fit(module, datamodule=GraspDataModule(params, paths))
    after = torch.cat([p.detach().flatten() for p in net.parameters()]).numpy()
    save_npz(out / f"rank{trainer.global_rank}.npz", before=before, after=after,
             world_size=np.int64(trainer.world_size),
             backend=np.array(dist.get_backend() if dist.is_initialized() else "none"),
             loss=np.float64(trainer.callback_metrics["train/loss"]))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    ddp_step(Path(sys.argv[1]))
