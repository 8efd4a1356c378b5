"""Speed of the analytic search, measured the same way by the benchmark and by the pipeline.

For one object of each shape, the fast traversal (:func:`stablegrasp.mechanics.object_labels`,
every pair of its keypoints) is timed whole, and the paper's literal method
(:func:`stablegrasp.mechanics.literal_pair_stability`) on a sample of pairs (half of them the
best by S, half random, seeded), scaled to all pairs. Both on one core, warm; wall and CPU
(process) seconds are both kept, the CPU figure being the steadier on a shared machine.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Callable

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from stablegrasp.errors import InputError  # noqa: E402
from stablegrasp.layout import read_keypoints, read_meta  # noqa: E402
from stablegrasp.mechanics import (StabilityConfig, literal_pair_stability, object_labels,  # noqa: E402
                                   object_radius)
from stablegrasp.params import PARAMS_NAME, rng  # noqa: E402
from stablegrasp.shapes import KINDS  # noqa: E402


def timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """``(result, wall seconds, CPU seconds)`` of ``fn()``."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = fn()
    return result, time.perf_counter() - wall, time.process_time() - cpu


def traversal_speed(points: np.ndarray, normals: np.ndarray, com: np.ndarray, mass: float,
                    config: StabilityConfig, pairs: int, seed: int) -> dict[str, Any]:
    """Fast and literal (scaled) seconds for one object's keypoints ``(n, 3)`` and normals."""
    iu, ju = np.triu_indices(len(points), 1)
    if pairs > len(iu):
        raise InputError(PARAMS_NAME, f"speed.literal_pairs ({pairs}) must not exceed the "
                                      f"{len(iu)} pairs of {len(points)} keypoints "
                                      "(keypoints.count)")
    labels, wall, cpu = timed(lambda: object_labels(points, normals, center=com, mass=mass,
                                                    config=config))
    order = np.argsort(-labels.S[iu, ju], kind="stable")
    sample = list(order[: pairs // 2]) + list(
        rng(seed, "speed").choice(len(iu), pairs - pairs // 2, replace=False))
    radius = object_radius(points, com, None)
    lit = [timed(lambda: literal_pair_stability(points[iu[k]], normals[iu[k]], points[ju[k]],
                                                normals[ju[k]], center=com, mass=mass,
                                                config=config, radius=radius))[1:]
           for k in sample]
    lit_wall, lit_cpu = np.median(np.array(lit), axis=0) * len(iu)
    return {"pairs": int(len(iu)), "fast_wall_s": wall, "fast_cpu_s": cpu,
            "literal_wall_s": float(lit_wall), "literal_cpu_s": float(lit_cpu),
            "literal_pairs_timed": len(sample),
            "holding": int(np.count_nonzero(labels.S[iu, ju] > 0)),
            "refined": int(labels.refined[iu, ju].sum())}


def measure(objects_dir: Path, keypoints_dir: Path, config: StabilityConfig, source: str,
            pairs: int, seed: int) -> dict[str, Any]:
    """Per shape (its first object) and the medians over shapes, with their ratio."""
    by_kind = {}
    for kind in KINDS:
        path = Path(keypoints_dir) / f"{kind}_000" / f"{source}.npy"
        if not path.exists():
            continue
        _, points, normals = read_keypoints(path)
        com, mass, _ = read_meta(Path(objects_dir) / f"{kind}_000" / "meta.json")
        if not by_kind:  # compile and warm the kernels on the first object
            object_labels(points, normals, center=com, mass=mass, config=config)
        by_kind[kind] = traversal_speed(points, normals, com, mass, config, pairs, seed)
    median = {key: float(np.median([r[key] for r in by_kind.values()]))
              for key in ("fast_wall_s", "fast_cpu_s", "literal_wall_s", "literal_cpu_s")}
    return {"by_kind": by_kind, "median": median, "n_directions": config.n_directions,
            "source": source,
            "ratio_wall": median["literal_wall_s"] / median["fast_wall_s"],
            "ratio_cpu": median["literal_cpu_s"] / median["fast_cpu_s"]}
