"""What every figure shares: the headless backend, the shapes' order and colours, atomic saving."""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

from stablegrasp.shapes import KINDS  # noqa: E402
from stablegrasp.storage import atomic_path  # noqa: E402

SHAPE_COLOURS = dict(zip(KINDS, plt.get_cmap("tab10").colors))


def save_figure(fig: "plt.Figure", path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` as PNG atomically and close it; returns the path. A character the font
    lacks (a file name in another script in a title) is drawn as a box without matplotlib's
    two-line warning."""
    path = Path(path)
    with atomic_path(path, ".png") as tmp, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Glyph .* missing from", category=UserWarning)
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png",
                    metadata={"Software": None})
    plt.close(fig)
    return path
