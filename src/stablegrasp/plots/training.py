"""Training curves: the losses per epoch (train and validation) and the validation quality."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from stablegrasp.plots.common import save_figure

LOSS_NAMES = ("loss", "simplification", "prediction", "classification")


def plot_training_curves(history: list[dict[str, float]], path: str | Path) -> Path:
    """One PNG: each loss of ``history`` (one dict of ``train/...``, ``val/...`` per epoch, with
    ``epoch``) for train and validation, and the validation stability ratio."""
    fig, axes = plt.subplots(1, len(LOSS_NAMES) + 1, figsize=(4 * (len(LOSS_NAMES) + 1), 3.2))
    epochs = [h["epoch"] for h in history]
    for ax, name in zip(axes, LOSS_NAMES):
        for stage, style in (("train", "-"), ("val", "--")):
            key = f"{stage}/{name}"
            ax.plot(epochs, [h.get(key, float("nan")) for h in history], style, label=stage)
        ax.set_title(name)
        ax.set_xlabel("epoch")
        ax.set_yscale("log")
        ax.legend()
    ax = axes[-1]
    ax.plot(epochs, [h.get("val/stability_ratio", float("nan")) for h in history], "o-")
    ax.set_ylim(0, 1.05)
    ax.set_title("val stability ratio (keypoint proxy)")
    ax.set_xlabel("epoch")
    fig.tight_layout()
    return save_figure(fig, path)
