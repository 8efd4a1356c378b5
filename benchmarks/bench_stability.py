"""Benchmark of the stability model: the issue's three figures, printed with the literal method.

1. ``object_stability`` on 50-keypoint objects (1225 pairs, 2000 directions), one core, warm:
   median over one object of each shape of the dataset (``stablegrasp.speed``).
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
import tempfile
from pathlib import Path

from stablegrasp.labelling import label_dataset
from stablegrasp.mechanics import StabilityConfig
from stablegrasp.params import REPO_ROOT, load_params
from stablegrasp.speed import measure, timed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", action="store_true", help="also label the whole dataset")
    parser.add_argument("--pairs", type=int, default=4, help="literal-method pairs per object")
    parser.add_argument("--source", default="sampled", help="cloud source of the keypoints")
    args = parser.parse_args()
    params = load_params()
    config = StabilityConfig.from_params(params["label"])
    result = measure(REPO_ROOT / "data/objects", REPO_ROOT / "data/keypoints", config,
                     args.source, args.pairs, params["base"]["seed"])
    if not result["by_kind"]:
        raise SystemExit("no keypoints under data/keypoints: run `dvc repro keypoints` first")
    for name, r in result["by_kind"].items():
        print(f"{name:24s} object_stability {r['fast_wall_s']:6.3f} s wall {r['fast_cpu_s']:6.3f}"
              f" s cpu | literal {r['literal_wall_s']:7.1f} s wall {r['literal_cpu_s']:7.1f} s cpu"
              f" (scaled from {r['literal_pairs_timed']} pairs) | holding {r['holding']} refined"
              f" {r['refined']} of {r['pairs']}")
    m = result["median"]
    print(f"\n[1] object_stability, 50 keypoints, {config.n_directions} directions, median: "
          f"{m['fast_wall_s']:.3f} s wall, {m['fast_cpu_s']:.3f} s cpu (target <= 0.5 s)")
    print(f"[2] literal method scaled to an object, median: {m['literal_wall_s']:.1f} s wall, "
          f"{m['literal_cpu_s']:.1f} s cpu; ratio {result['ratio_wall']:.0f}x wall, "
          f"{result['ratio_cpu']:.0f}x cpu (target >= 1000x)")
    if args.dataset:
        with tempfile.TemporaryDirectory() as tmp:
            metrics, wall, _ = timed(lambda: label_dataset(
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
