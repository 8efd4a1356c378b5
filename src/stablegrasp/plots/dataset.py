"""The dataset's contact sheet: a few objects of each shape, mesh, stitched cloud and keypoints.

One 3D panel per object (kinds in columns, in the order of ``KINDS``): the mesh as a faint
surface in its shape's colour, the stitched cloud as small grey dots, and the keypoints in black
with their outward normals drawn as short arrows.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from stablegrasp.layout import read_index
from stablegrasp.plots.common import SHAPE_COLOURS, plt, save_figure
from stablegrasp.shapes import KINDS
from stablegrasp.storage import load_npy

#: Length of the drawn normals as a fraction of the object's largest extent.
NORMAL_LENGTH = 0.15


def _panel(ax, mesh: trimesh.Trimesh, cloud: np.ndarray, keys: np.ndarray, colour, title: str
           ) -> None:
    v = mesh.vertices
    ax.plot_trisurf(v[:, 0], v[:, 1], v[:, 2], triangles=mesh.faces, color=colour, alpha=0.25,
                    linewidth=0.0, shade=True)
    ax.scatter(cloud[0], cloud[1], cloud[2], s=0.15, c="0.35", alpha=0.6, depthshade=False)
    length = NORMAL_LENGTH * float(mesh.extents.max())
    ax.quiver(keys[0], keys[1], keys[2], keys[3], keys[4], keys[5], length=length, color="crimson",
              linewidth=0.8)
    ax.scatter(keys[0], keys[1], keys[2], s=9, c="k", depthshade=False)
    centre, half = mesh.bounds.mean(axis=0), 0.5 * float(mesh.extents.max()) + length
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1), zoom=1.35)
    ax.view_init(elev=30, azim=-60)
    ax.set_axis_off()
    ax.set_title(title, fontsize=8)


def contact_sheet(objects_dir: str | Path, keypoints_dir: str | Path, path: str | Path,
                  per_kind: int = 2, source: str = "stitched") -> Path:
    """Draw the first ``per_kind`` objects of each kind (their ``source`` cloud and keypoints)
    to the PNG ``path``; returns it."""
    objects_dir, keypoints_dir = Path(objects_dir), Path(keypoints_dir)
    index = read_index(objects_dir / "index.json")
    fig = plt.figure(figsize=(2.8 * len(KINDS), 3.0 * per_kind))
    for col, kind in enumerate(KINDS):
        ids = [e["id"] for e in index if e["kind"] == kind][:per_kind]
        for row, oid in enumerate(ids):
            ax = fig.add_subplot(per_kind, len(KINDS), row * len(KINDS) + col + 1,
                                 projection="3d")
            mesh = trimesh.load(objects_dir / oid / "mesh.obj", force="mesh", process=False)
            _panel(ax, mesh, load_npy(objects_dir / oid / f"{source}.npy"),
                   load_npy(keypoints_dir / oid / f"{source}.npy"), SHAPE_COLOURS[kind],
                   f"{oid} ({source})")
    fig.suptitle(f"Objects, {source} clouds (grey), keypoints and normals (black, red)",
                 fontsize=10)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.9, wspace=0.0, hspace=0.08)
    return save_figure(fig, path, dpi=150)
