"""Figures of the ``label`` stage: per shape, one object's best five grasps and its S matrix.

Left: the object's keypoints (grey) with its five best pairs drawn as segments coloured by S;
right: the heat map of the S matrix (keypoints in file order). One PNG per shape.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import cm, colors

from stablegrasp.plots.common import save_figure
from stablegrasp.shapes import KINDS
from stablegrasp.storage import load_npy, load_npz

BEST = 5


def best_pairs(S: np.ndarray, count: int = BEST) -> list[tuple[int, int]]:
    """The ``count`` pairs (i < j) of largest S, best first, from S (n, n) symmetric."""
    i, j = np.triu_indices(len(S), 1)
    order = np.argsort(-S[i, j], kind="stable")[:count]
    return [(int(i[k]), int(j[k])) for k in order if S[i[k], j[k]] > 0]


def grasp_figure(points: np.ndarray, S: np.ndarray, title: str) -> plt.Figure:
    """The two-panel figure of one cloud: points (n, 3) keypoints, S (n, n)."""
    fig = plt.figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.scatter(*points.T, s=8, c="0.6", depthshade=False)
    pairs = best_pairs(S)
    vmax = float(S.max()) if S.max() > 0 else 1.0
    norm = colors.Normalize(vmin=0.0, vmax=vmax)
    cmap = plt.get_cmap("viridis")
    for rank, (i, j) in enumerate(reversed(pairs)):
        seg = points[[i, j]]
        ax.plot(*seg.T, color=cmap(norm(S[i, j])), lw=2.5 if rank == len(pairs) - 1 else 1.5)
        ax.scatter(*seg.T, color=cmap(norm(S[i, j])), s=25, depthshade=False)
    span = np.ptp(points, axis=0).max() / 2
    mid = points.mean(axis=0)
    for setter, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid):
        setter(m - span, m + span)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{title}: best {len(pairs)} pairs")
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.6, pad=0.15, label="S")
    ax2 = fig.add_subplot(1, 2, 2)
    im = ax2.imshow(S, cmap="magma", interpolation="nearest")
    ax2.set_title("S of every keypoint pair")
    ax2.set_xlabel("keypoint")
    ax2.set_ylabel("keypoint")
    fig.colorbar(im, ax=ax2, shrink=0.8, label="S")
    return fig


def label_figures(summaries: Sequence[dict[str, Any]], keypoints_dir: Path, out_dir: Path
                  ) -> list[Path]:
    """One figure per shape (its first object with a holding pair); returns the paths written."""
    written = []
    for kind in KINDS:
        row = next((r for r in summaries if r["kind"] == kind and r["best_S"] > 0), None)
        if row is None:
            continue
        points = load_npy(keypoints_dir / row["id"] / f"{row['source']}.npy")[:3].T
        S = load_npz(row["path"])["S"]
        fig = grasp_figure(np.asarray(points, dtype=np.float64), S,
                           f"{row['id']} ({row['source']})")
        written.append(save_figure(fig, out_dir / f"{kind}.png"))
    return written
