"""Benchmark of the generate and keypoints stages on the default dataset (``params.yaml``).

Runs the stages' library functions with the repository's parameters (600 objects, both cloud
sources, ``generate.n_jobs`` workers) into a temporary directory and prints the wall time of
each. ``--objects-per-shape N`` shrinks the dataset for a quick look.

    .venv/bin/python benchmarks/bench_generate.py
"""

from __future__ import annotations

import argparse
import copy
import json
import tempfile
import time
from pathlib import Path

from stablegrasp.dataset import generate_dataset
from stablegrasp.keypoints import keypoints_dataset
from stablegrasp.params import load_params

#: The issue's budget for the default dataset on the 2-core machine (s).
BUDGET_S = 180.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects-per-shape", type=int, default=None)
    args = parser.parse_args()
    params = load_params()
    gen = copy.deepcopy(params["generate"])
    if args.objects_per_shape is not None:
        gen["objects_per_shape"] = args.objects_per_shape
    seed = params["base"]["seed"]
    with tempfile.TemporaryDirectory(prefix="bench_generate_") as tmp:
        start = time.perf_counter()
        metrics = generate_dataset(Path(tmp) / "objects", gen, seed)
        generate_s = time.perf_counter() - start
        start = time.perf_counter()
        keypoints_dataset(Path(tmp) / "objects", Path(tmp) / "keypoints", params["keypoints"], seed)
        keypoints_s = time.perf_counter() - start
    result = {"objects": metrics["objects"], "n_jobs": gen["n_jobs"],
              "generate_s": round(generate_s, 1), "keypoints_s": round(keypoints_s, 1),
              "budget_s": BUDGET_S, "within_budget": generate_s <= BUDGET_S}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
