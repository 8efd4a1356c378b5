"""Helpers of the pipeline tests: a tiny params copy and the data stages run into a folder.

``python tests/helpers_pipeline.py ROOT DELAY`` runs the ``label`` stage's function on the data
under ``ROOT`` (written by :func:`run_data_stages`) into ``ROOT/labels``, one cloud at a time,
sleeping ``DELAY`` seconds after each cloud is computed so that a test can kill it part way.
"""

from __future__ import annotations

import copy
import sys
import time
from pathlib import Path

from stablegrasp.params import load_params

#: The tiny profile: one object per shape, small clouds, few keypoints and directions.
TINY = {"objects_per_shape": 1, "points": 400, "keypoints": 16, "n_directions": 64}
TINY_SEED = 4242


def tiny_params() -> dict:
    """The repository's params reduced to :data:`TINY` (one process per stage)."""
    params = copy.deepcopy(load_params())
    params["base"]["seed"] = TINY_SEED
    params["generate"].update(objects_per_shape=TINY["objects_per_shape"], points=TINY["points"],
                              n_jobs=1)
    params["keypoints"]["count"] = TINY["keypoints"]
    params["label"].update(n_directions=TINY["n_directions"], n_jobs=1, backend="loky")
    return params


def run_data_stages(root: Path, params: dict) -> None:
    """The ``generate`` and ``keypoints`` stages' functions into ``root/objects``,
    ``root/keypoints`` (metrics into ``root/metrics``)."""
    from stablegrasp.dataset import generate_dataset
    from stablegrasp.keypoints import keypoints_dataset

    seed = params["base"]["seed"]
    generate_dataset(root / "objects", params["generate"], seed,
                     metrics_path=root / "metrics" / "generate.json")
    keypoints_dataset(root / "objects", root / "keypoints", params["keypoints"], seed,
                      metrics_path=root / "metrics" / "keypoints.json")


def run_label_stage(root: Path, params: dict) -> dict:
    """The ``label`` stage's function on ``root``'s data into ``root/labels``; its metrics."""
    from stablegrasp.labelling import label_dataset

    return label_dataset(root / "objects", root / "keypoints", root / "labels",
                         root / "metrics" / "label.json", None, params["label"])


def _slow_label(root: Path, delay: float) -> None:
    import stablegrasp.labelling as labelling

    compute = labelling.label_cloud

    def slowly(*args, **kwargs):
        result = compute(*args, **kwargs)
        time.sleep(delay)
        return result

    labelling.label_cloud = slowly
    run_label_stage(root, tiny_params())


if __name__ == "__main__":
    _slow_label(Path(sys.argv[1]), float(sys.argv[2]))
