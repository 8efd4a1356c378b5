"""Pictures of the knock experiment: a film strip of one trial, critical masses by grasp and shape,
and S against the critical mass.

The film strip is rendered by pybullet's software renderer (``ER_TINY_RENDERER``, no display
needed) from a fixed camera beside the ball's path: before the ball rolls, at the impact, after
the observation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stablegrasp.plots.common import SHAPE_COLOURS, plt, save_figure
from stablegrasp.shapes import KINDS

CAMERA_DISTANCE = 0.35
CAMERA_RISE = 0.12
FRAME_SIZE = (320, 240)
PHASES = ("before", "impact", "after")


class FilmStrip:
    """A ``trial.Snapshot`` that renders one RGB frame (H, W, 3) uint8 per phase.

    The camera is fixed at the first frame: beside the ball's path (perpendicular to it, from the
    robot's side), looking at the middle between the ball and the object, ``CAMERA_DISTANCE`` away
    and ``CAMERA_RISE`` above.
    """

    def __init__(self) -> None:
        self.frames: dict[str, np.ndarray] = {}
        self.view: list[float] | None = None

    def __call__(self, world, phase: str, ball: int) -> None:
        import pybullet as p

        c = world.client
        if self.view is None:
            obj = np.asarray(p.getBasePositionAndOrientation(world.obj, physicsClientId=c)[0])
            start = np.asarray(p.getBasePositionAndOrientation(ball, physicsClientId=c)[0])
            target = (obj + start) / 2
            path = (start - obj) * np.array([1.0, 1.0, 0.0])
            side = np.cross([0.0, 0.0, 1.0], path / max(np.linalg.norm(path), 1e-9))
            if np.dot(side, world.base - obj) < 0:
                side = -side
            eye = target + CAMERA_DISTANCE * side + np.array([0.0, 0.0, CAMERA_RISE])
            self.view = p.computeViewMatrix(eye.tolist(), target.tolist(), [0, 0, 1])
        width, height = FRAME_SIZE
        proj = p.computeProjectionMatrixFOV(45.0, width / height, 0.02, 3.0)
        image = p.getCameraImage(width, height, self.view, proj, renderer=p.ER_TINY_RENDERER,
                                 physicsClientId=c)[2]
        self.frames[phase] = np.reshape(np.asarray(image, dtype=np.uint8), (height, width, 4))[..., :3]


def film_strip(frames: dict[str, np.ndarray], title: str, path: str | Path) -> Path:
    """Write the frames (each (H, W, 3) uint8) side by side, in ``PHASES`` order, as PNG."""
    shown = [ph for ph in PHASES if ph in frames]
    fig, axes = plt.subplots(1, max(1, len(shown)), figsize=(3.4 * max(1, len(shown)), 2.8))
    for ax, phase in zip(np.atleast_1d(axes), shown):
        ax.imshow(frames[phase])
        ax.set_title(phase)
        ax.axis("off")
    fig.suptitle(title)
    return save_figure(fig, path)


def critical_mass_bars(per_shape: dict[str, dict[str, float | None]], names: tuple[str, ...],
                       path: str | Path) -> Path:
    """Bars of the median critical mass (kg) of each grasp in ``names`` for each shape (a missing
    grasp, None, leaves a gap)."""
    shapes = [k for k in KINDS if k in per_shape]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    width = 0.8 / len(names)
    x = np.arange(len(shapes))
    for i, name in enumerate(names):
        values = [per_shape[s].get(name) for s in shapes]
        ax.bar(x + i * width, [np.nan if v is None else v for v in values], width, label=name)
    ax.set_xticks(x + width * (len(names) - 1) / 2, [s.replace("_", "\n") for s in shapes])
    ax.set_ylabel("critical ball mass (kg)")
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def stability_scatter(rows: list[tuple[str, dict[str, tuple[np.ndarray, np.ndarray]],
                                      dict[str, float | None]]], path: str | Path) -> Path:
    """One row of panels per ``(label, points, rho)`` of ``rows``: per shape, the measure
    ``label`` (n,) against the critical mass (n,) kg, each panel titled with its Spearman ``rho``
    (None: not defined)."""
    shapes = [k for k in KINDS if any(k in points for _, points, _ in rows)]
    cols, nrows = max(1, len(shapes)), max(1, len(rows))
    fig, axes = plt.subplots(nrows, cols, figsize=(2.8 * cols, 2.9 * nrows), squeeze=False)
    for line, (label, points, rho) in zip(axes, rows):
        for ax, shape in zip(line, shapes):
            if shape in points:
                s, m = points[shape]
                ax.scatter(s, m, s=10, color=SHAPE_COLOURS[shape])
            r = rho.get(shape)
            ax.set_title(f"{shape}\nSpearman rho = " + ("n/a" if r is None else f"{r:.2f}"),
                         fontsize=9)
            ax.set_xlabel(label, fontsize=8)
        line[0].set_ylabel("critical ball mass (kg)")
    fig.tight_layout()
    return save_figure(fig, path)
