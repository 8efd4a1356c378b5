"""Benchmark: the predictor's latency per cloud on one core, against the paper's 0.5 s.

    .venv/bin/python benchmarks/bench_inference.py [--model models/l2g.pt] [--clouds 20] [--profile]

Times :meth:`stablegrasp.inference.Predictor.predict` (resampling, normalisation, the network,
snapping and the grasp frames) on one core (``inference.one_core``), after a warm-up, on the test
clouds of the pipeline when they exist (else synthetic box clouds of 2000 points). Without a
trained model it times a randomly initialised network of the default config: the cost is the same.
Both orders are timed in the same run, interleaved cloud by cloud: the network's own
(``refine=False``) and the physics check of :mod:`stablegrasp.refinement` (``refine=True``), with
the check's share. ``--profile`` adds where the time goes: each part of the network (forward hooks) and torch's
operator table.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import stablegrasp  # noqa: F401  (before NumPy: the stages' CPU kernels, stablegrasp.kernels)
import numpy as np
import torch

from stablegrasp.inference import DEFAULT_MODEL, DEFAULT_POINTS, Predictor, one_core
from stablegrasp.params import REPO_ROOT, load_params, rng

PAPER_SECONDS = 0.5
TARGET_MS = 100.0
WARMUP = 3
#: The network's parts timed by --profile (attribute paths in L2G).
PARTS = ("encoder.local", "encoder.glob", "sampler", "regressor", "classifier")


def _clouds(count: int, seed: int, source: str) -> tuple[list[np.ndarray], str]:
    split = REPO_ROOT / "models" / "split.json"
    objects = REPO_ROOT / "data" / "objects"
    if split.is_file() and objects.is_dir():
        ids = json.loads(split.read_text())["test"][:count]
        paths = [objects / oid / f"{source}.npy" for oid in ids]
        if ids and all(p.is_file() for p in paths):
            return [np.load(p, allow_pickle=False).T.astype(np.float64) for p in paths], "test clouds"
    gen = rng(seed, "bench", "inference")
    clouds = []
    for _ in range(count):
        half = gen.uniform(0.01, 0.04, size=3)
        pts = gen.uniform(-half, half, size=(DEFAULT_POINTS, 3))
        axis = gen.integers(0, 3, size=DEFAULT_POINTS)
        pts[np.arange(DEFAULT_POINTS), axis] = gen.choice([-1, 1], size=DEFAULT_POINTS) * half[axis]
        clouds.append(pts + [0.0, 0.0, half[2]])
    return clouds, "synthetic box clouds"


def _predictor(model: Path, seed: int) -> tuple[Predictor, str]:
    if model.is_file():
        return Predictor.load(model, seed=seed), str(model)
    from stablegrasp.model import L2G

    torch.manual_seed(seed)
    return Predictor(net=L2G(), points=DEFAULT_POINTS, seed=seed), "untrained L2G() (default config)"


def _part_times(predictor: Predictor, clouds: list[np.ndarray]) -> dict[str, float]:
    """Median ms per cloud spent in each of :data:`PARTS` (forward hooks)."""
    spent: dict[str, list[float]] = {name: [] for name in PARTS}
    starts: dict[str, float] = {}
    handles = []
    for name in PARTS:
        module = predictor.net.get_submodule(name)
        handles.append(module.register_forward_pre_hook(
            lambda m, a, name=name: starts.__setitem__(name, time.perf_counter())))
        handles.append(module.register_forward_hook(
            lambda m, a, o, name=name: spent[name].append(time.perf_counter() - starts[name])))
    per_cloud: dict[str, list[float]] = {name: [] for name in PARTS}
    for cloud in clouds:
        for name in PARTS:
            spent[name].clear()
        predictor.predict(cloud, top=1, refine=False)
        for name in PARTS:
            per_cloud[name].append(sum(spent[name]) * 1e3)
    for h in handles:
        h.remove()
    return {name: statistics.median(v) for name, v in per_cloud.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--clouds", type=int, default=20)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()

    params = load_params()
    seed = int(params["base"]["seed"])
    with one_core():
        run(args, seed, params)


def run(args: argparse.Namespace, seed: int, params: dict) -> None:
    """Time and print (see the module docstring), inside :func:`one_core`."""
    predictor, what = _predictor(args.model, seed)
    clouds, where = _clouds(args.clouds, seed, params["train"]["cloud_source"])
    for cloud in clouds[:WARMUP]:
        for refine in (False, True):
            predictor.predict(cloud, top=1, refine=refine)
    times: dict[bool, list[float]] = {False: [], True: []}
    cpu: dict[bool, list[float]] = {False: [], True: []}
    for cloud in clouds:
        for refine in (False, True):
            start, start_cpu = time.perf_counter(), time.thread_time()
            predictor.predict(cloud, top=1, refine=refine)
            times[refine].append((time.perf_counter() - start) * 1e3)
            cpu[refine].append((time.thread_time() - start_cpu) * 1e3)
    print(f"model: {what}; {len(clouds)} {where}; N = {predictor.points}; one core "
          "(torch and BLAS threads = 1)")
    for refine, name in ((False, "network only"), (True, "network + physics check")):
        median = statistics.median(times[refine])
        print(f"{name}: latency per cloud median {median:.1f} ms, min {min(times[refine]):.1f}, "
              f"max {max(times[refine]):.1f} (target <= {TARGET_MS:.0f} ms: "
              f"{'met' if median <= TARGET_MS else 'NOT met'}); paper 0.5 s / ours = "
              f"{PAPER_SECONDS * 1e3 / median:.1f}x; CPU time of the thread: median "
              f"{statistics.median(cpu[refine]):.1f} ms")
    # On a shared machine wall time includes waiting for the core; the thread's CPU time does not.
    share = [b - a for a, b in zip(times[False], times[True])]
    print(f"the physics check's share: median {statistics.median(share):.1f} ms per cloud")
    if args.profile:
        parts = _part_times(predictor, clouds)
        print("median ms per cloud by part: " + ", ".join(f"{k} {v:.1f}" for k, v in parts.items()))
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for cloud in clouds[:5]:
                predictor.predict(cloud, top=1)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))


if __name__ == "__main__":
    main()
