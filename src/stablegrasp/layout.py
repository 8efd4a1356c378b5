"""Where the pipeline's stages read and write (``docs/data.md``), in one place."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class StagePaths:
    """The data a stage reads and the metrics file and figure folder it writes."""

    objects: Path
    keypoints: Path
    labels: Path
    models: Path
    metrics: Path
    figures: Path

    @classmethod
    def under(cls, root: Path, stage: str) -> "StagePaths":
        """The layout of a checkout at ``root`` for ``stage`` (``reports/metrics/<stage>.json``,
        ``reports/figures/<stage>/``)."""
        root = Path(root)
        return cls(objects=root / "data/objects", keypoints=root / "data/keypoints",
                   labels=root / "data/labels", models=root / "models",
                   metrics=root / "reports/metrics" / f"{stage}.json",
                   figures=root / "reports/figures" / stage)
