"""Benchmark: are the pretext encoder's weights the same bytes from one process to the next?

    .venv/bin/python benchmarks/repeat_pretrain.py [--runs 6] [--objects 60] [--threads 2]

Runs :func:`stablegrasp.model.pretraining.pretrain` on the workspace's training clouds (the first
``--objects`` of them, ``pretrain.max_objects``) in ``--runs`` fresh processes, once with MKL's
default dispatch (``MKL_CBWR`` empty) and once with the project's reproducible mode, in turn.
Prints, per mode, how many different weight files the runs wrote and their median time, and the
time ratio of the two. Needs ``dvc repro generate`` (``data/objects``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from stablegrasp.model.pretraining import MKL_CBWR

#: One pretraining in this process: argv is the output file, the objects and the threads.
RUN_ONE = """
import sys
from pathlib import Path
from stablegrasp.model.pretraining import pretrain
from stablegrasp.params import load_params
params = load_params()
params["pretrain"]["max_objects"] = int(sys.argv[2])
params["train"]["threads"] = int(sys.argv[3])
pretrain(params, out=Path(sys.argv[1]))
"""


def run(out: Path, objects: int, threads: int, mode: str) -> tuple[str, float]:
    """(md5 of the weights, seconds) of one pretraining in a fresh process under ``mode``."""
    env = {**os.environ, "MKL_CBWR": mode}
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", RUN_ONE, str(out), str(objects), str(threads)],
                   env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return hashlib.md5(out.read_bytes()).hexdigest(), time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=6)
    parser.add_argument("--objects", type=int, default=60)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    modes = {"default": "", "reproducible": MKL_CBWR}
    digests: dict[str, list[str]] = {name: [] for name in modes}
    seconds: dict[str, list[float]] = {name: [] for name in modes}
    with tempfile.TemporaryDirectory(prefix="repeat-pretrain-") as tmp:
        for i in range(args.runs):  # the two modes in turn, so that load drifts affect both
            for name, mode in modes.items():
                digest, took = run(Path(tmp) / f"{name}-{i}.pt", args.objects, args.threads, mode)
                digests[name].append(digest)
                seconds[name].append(took)
    result = {name: {"MKL_CBWR": modes[name], "runs": args.runs,
                     "different_files": len(set(digests[name])),
                     "median_s": round(statistics.median(seconds[name]), 2)} for name in modes}
    result["time_ratio_reproducible_to_default"] = round(
        result["reproducible"]["median_s"] / result["default"]["median_s"], 3)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
