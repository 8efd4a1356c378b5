"""Pictures of the learned predictor: a cloud with its grasps, and the evaluate stage's figures.

:func:`draw_grasps` is what ``stablegrasp predict --plot`` draws: the cloud, each grasp's contacts
joined by a segment, and an arrow along its approach towards the grasp centre (the hand comes from
the arrow's tail). :func:`draw_examples` puts one test object of each shape side by side, and
:func:`draw_stability_ratios` is the per-shape bar chart of the evaluate stage.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from stablegrasp.grasp import Grasp
from stablegrasp.plots.common import SHAPE_COLOURS, plt
from stablegrasp.shapes import KINDS

#: The approach arrow's length as a fraction of the cloud's largest extent.
ARROW_FRACTION = 0.35
#: Points drawn at most per cloud (a random-free stride keeps the picture deterministic).
MAX_DRAWN_POINTS = 3000


def _draw_on(ax, points: np.ndarray, grasps: Sequence[Grasp], title: str | None) -> None:
    """Draw ``points`` ``(n, 3)`` and ``grasps`` on the 3-D axes ``ax``, best grasp in red."""
    stride = max(1, len(points) // MAX_DRAWN_POINTS)
    shown = points[::stride]
    ax.scatter(shown[:, 0], shown[:, 1], shown[:, 2], s=1.0, c="0.55", alpha=0.3, depthshade=False)
    extent = float(np.ptp(points, axis=0).max())
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, max(len(grasps), 1)))
    for rank, grasp in reversed(list(enumerate(grasps))):
        colour = "red" if rank == 0 else colours[rank]
        c1, c2 = np.asarray(grasp.c1), np.asarray(grasp.c2)
        ax.plot(*np.column_stack([c1, c2]), color=colour, lw=2.5 if rank == 0 else 1.2)
        ax.scatter(*np.column_stack([c1, c2]), color=colour, s=14, depthshade=False)
        approach = grasp.rotation[:, 2] * ARROW_FRACTION * extent
        tail = grasp.center + approach
        ax.quiver(*tail, *(-approach), color=colour, arrow_length_ratio=0.25,
                  lw=1.5 if rank == 0 else 0.8)
    lo, hi = points.min(0), points.max(0)
    mid, half = (lo + hi) / 2.0, extent * (0.5 + ARROW_FRACTION)
    ax.set(xlim=(mid[0] - half, mid[0] + half), ylim=(mid[1] - half, mid[1] + half),
           zlim=(mid[2] - half, mid[2] + half), xlabel="x", ylabel="y", zlabel="z")
    ax.set_box_aspect((1, 1, 1))
    ax.tick_params(labelsize=6)
    if title:
        ax.set_title(title, fontsize=9)


def draw_grasps(points: np.ndarray, grasps: Sequence[Grasp], title: str | None = None) -> "plt.Figure":
    """A figure of the cloud ``points`` ``(n, 3)`` with ``grasps`` (best first, drawn in red)."""
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    _draw_on(ax, np.asarray(points, dtype=np.float64), grasps, title)
    return fig


def draw_examples(examples: Mapping[str, tuple[str, np.ndarray, Sequence[Grasp]]]) -> "plt.Figure":
    """One panel per shape: ``examples[kind] = (object id, points (n, 3), grasps)``."""
    kinds = [k for k in KINDS if k in examples]
    fig = plt.figure(figsize=(4 * max(len(kinds), 1) / 2 + 2, 8))
    for i, kind in enumerate(kinds):
        oid, points, grasps = examples[kind]
        ax = fig.add_subplot(2, (len(kinds) + 1) // 2, i + 1, projection="3d")
        _draw_on(ax, np.asarray(points, dtype=np.float64), grasps, oid)
    return fig


def draw_stability_ratios(series: Mapping[str, Mapping[str, Sequence[float]]],
                          threshold: float) -> "plt.Figure":
    """Grouped bars of the mean stability ratio per shape, one bar per series, its objects as
    dots, ``threshold`` dashed.

    series : ``{name: {kind: per-object ratios}}`` (e.g. the network alone, and with the physics
        check), for the kinds of :data:`KINDS` present; drawn light to dark in their order.
    """
    kinds = [k for k in KINDS if any(k in by_kind for by_kind in series.values())]
    width = 0.8 / max(len(series), 1)
    fig, ax = plt.subplots(figsize=(9, 4.6))
    for s, (name, by_kind) in enumerate(series.items()):
        for x, kind in enumerate(kinds):
            values = np.asarray(by_kind.get(kind, []), dtype=np.float64)
            mean = values.mean() if len(values) else 0.0
            at = x - 0.4 + width * (s + 0.5)
            ax.bar(at, mean, width=width * 0.9, color=SHAPE_COLOURS[kind],
                   alpha=0.3 + 0.6 * s / max(len(series) - 1, 1),
                   label=name if x == 0 else None, edgecolor="k", lw=0.5)
            ax.annotate(f"{mean:.2f}", (at, mean), ha="center", va="bottom", fontsize=6,
                        xytext=(0, 2), textcoords="offset points")
            ax.scatter(np.full(len(values), at) + np.linspace(-width / 3, width / 3, len(values)),
                       values, s=5, color="k", zorder=3)
    ax.axhline(threshold, color="k", ls="--", lw=1, label=f"success threshold {threshold:g}")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=len(series) + 1, fontsize=8,
              frameon=False)
    ax.set_xticks(range(len(kinds)), [k.replace("_", "\n") for k in kinds], fontsize=8)
    ax.set_ylabel("S(predicted top grasp) / S(best keypoint pair)")
    ax.set_title("Stability ratio on the test objects, mean per shape and each object")
    return fig
