"""Benchmark of the stability model: the issue's three figures, printed with the literal method.

1. ``object_stability`` on 50-keypoint objects (1225 pairs, 2000 directions), one core, warm:
   median over one object of each shape of the dataset (or a synthetic sphere without data).
2. The paper's literal method on the same objects, timed on a sample of pairs and scaled to
   1225 pairs: the ratio of the medians.
3. With ``--dataset``, the whole default dataset labelled on ``label.n_jobs`` cores into a
   temporary directory (otherwise the figure of the last ``dvc repro label``, if any).

Run: ``.venv/bin/python benchmarks/bench_stability.py [--dataset] [--pairs 4]``. Wall and CPU
(process) seconds are both printed: on a shared machine the CPU figure is the steadier one.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from stablegrasp.labelling import config_from_params, label_dataset, read_keypoints, read_meta  # noqa: E402
from stablegrasp.mechanics import literal_pair_stability, object_labels  # noqa: E402
from stablegrasp.params import REPO_ROOT, load_params  # noqa: E402
from stablegrasp.shapes import KINDS  # noqa: E402


def _objects() -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray, float]]:
    """(name, points, normals, com, mass) of one 50-keypoint object per shape."""
    kp_dir, obj_dir = REPO_ROOT / "data/keypoints", REPO_ROOT / "data/objects"
    out = []
    for kind in KINDS:
        path = kp_dir / f"{kind}_000" / "sampled.npy"
        if path.exists():
            _, points, normals = read_keypoints(path)
            com, mass, _ = read_meta(obj_dir / f"{kind}_000" / "meta.json")
            out.append((f"{kind}_000", points, normals, com, mass))
    if not out:  # no dataset: a 3 cm sphere, Fibonacci keypoints
        k = np.arange(50) + 0.5
        z = 1 - 2 * k / 50
        phi = np.pi * (1 + 5 ** 0.5) * k
        n = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
        com = np.array([0.0, 0.0, 0.03])
        out.append(("sphere (synthetic)", com + 0.03 * n, n, com, 700 * 4 / 3 * np.pi * 0.03 ** 3))
    return out


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    result = fn()
    return result, time.perf_counter() - w, time.process_time() - c


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", action="store_true", help="also label the whole dataset")
    parser.add_argument("--pairs", type=int, default=4, help="literal-method pairs per object")
    args = parser.parse_args()
    params = load_params()
    config = config_from_params(params["label"])
    objects = _objects()
    object_labels(*objects[0][1:3], center=objects[0][3], mass=objects[0][4], config=config)
    rows = []
    for name, points, normals, com, mass in objects:
        labels, wall, cpu = _timed(lambda: object_labels(points, normals, center=com, mass=mass,
                                                         config=config))
        iu, ju = np.triu_indices(len(points), 1)
        rng = np.random.default_rng(0)
        order = np.argsort(-labels.S[iu, ju])
        sample = list(order[: args.pairs // 2]) + list(rng.choice(len(iu), args.pairs - args.pairs // 2,
                                                                    replace=False))
        radius = float(np.max(np.linalg.norm(points - com, axis=1)))
        lit_wall, lit_cpu = [], []
        for k in sample:
            i, j = iu[k], ju[k]
            _, w, c = _timed(lambda: literal_pair_stability(points[i], normals[i], points[j],
                                                            normals[j], center=com, mass=mass,
                                                            config=config, radius=radius))
            lit_wall.append(w)
            lit_cpu.append(c)
        pairs = len(iu)
        rows.append((name, wall, cpu, np.median(lit_wall) * pairs, np.median(lit_cpu) * pairs,
                     int(np.count_nonzero(labels.S[iu, ju] > 0)), int(labels.refined[iu, ju].sum())))
        print(f"{name:24s} object_stability {wall:6.3f} s wall {cpu:6.3f} s cpu | literal "
              f"{rows[-1][3]:7.1f} s wall {rows[-1][4]:7.1f} s cpu (scaled from {len(sample)} "
              f"pairs) | holding {rows[-1][5]} refined {rows[-1][6]} of {pairs}")
    fast_w, fast_c = np.median([r[1] for r in rows]), np.median([r[2] for r in rows])
    lit_w, lit_c = np.median([r[3] for r in rows]), np.median([r[4] for r in rows])
    print(f"\n[1] object_stability, 50 keypoints, {config.n_directions} directions, median: "
          f"{fast_w:.3f} s wall, {fast_c:.3f} s cpu (target <= 0.5 s)")
    print(f"[2] literal method scaled to an object, median: {lit_w:.1f} s wall, {lit_c:.1f} s cpu;"
          f" ratio {lit_w / fast_w:.0f}x wall, {lit_c / fast_c:.0f}x cpu (target >= 1000x)")
    if args.dataset:
        with tempfile.TemporaryDirectory() as tmp:
            metrics, wall, _ = _timed(lambda: label_dataset(
                REPO_ROOT / "data/objects", REPO_ROOT / "data/keypoints", Path(tmp) / "labels",
                Path(tmp) / "label.json", None, params["label"]))
        print(f"[3] dataset: {metrics['clouds']} clouds on {metrics['n_jobs']} cores: {wall:.0f} s"
              f" (target <= 300 s)")
    else:
        path = REPO_ROOT / "reports/metrics/label.json"
        if path.exists():
            m = json.loads(path.read_text())
            print(f"[3] last dvc repro label: {m['clouds']} clouds, {m['computed']} computed, "
                  f"{m['wall_seconds']:.0f} s wall on {m['n_jobs']} cores (target <= 300 s)")


if __name__ == "__main__":
    main()
