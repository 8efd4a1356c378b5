"""Benchmark of the stability model's general path (``label.torsion_alpha`` other than 2).

On the first object of each shape in ``data/`` (its sampled keypoints), the first ``--pairs``
pairs that hold at alpha = 2 are scored at each ``--alpha`` on ``--directions`` directions by
``pair_labels``, with gravity on (pairs inside D) and off (most pairs on D's boundary), and, as
the baseline in the same run, by the alpha = 2 path on the same pairs. Prints the median seconds
a pair and the ratio to alpha = 2.

Run: ``.venv/bin/python benchmarks/bench_general_path.py [--pairs 5] [--directions 2000]
[--alpha 1.5 3]`` (about a minute at the defaults on this machine's one core).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

from stablegrasp.layout import read_keypoints, read_meta
from stablegrasp.mechanics import StabilityConfig, direction_set, object_radius, pair_labels
from stablegrasp.params import REPO_ROOT, load_params
from stablegrasp.shapes import KINDS


def _holding_pairs(points, normals, com, mass, config, count):
    """The first ``count`` pairs (i, j) that hold at alpha = 2 (S > 0 on 16 directions)."""
    radius = object_radius(points, com, None)
    found = []
    for i in range(len(points)):
        for j in range(i + 1, len(points)):
            S = pair_labels(points[i], normals[i], points[j], normals[j], center=com, mass=mass,
                            config=config, directions=direction_set(16), radius=radius)[0]
            if S > 0:
                found.append((i, j))
                if len(found) == count:
                    return found
    return found


def _seconds_a_pair(points, normals, com, mass, pairs, config, directions) -> float:
    radius = object_radius(points, com, None)
    times = []
    for i, j in pairs:
        start = time.perf_counter()
        pair_labels(points[i], normals[i], points[j], normals[j], center=com, mass=mass,
                    config=config, directions=directions, radius=radius)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=5, help="holding pairs per object")
    parser.add_argument("--directions", type=int, default=2000, help="directions per pair")
    parser.add_argument("--alpha", type=float, nargs="+", default=[1.5, 3.0])
    args = parser.parse_args()
    base = StabilityConfig.from_params(load_params()["label"])
    directions = direction_set(args.directions)
    objects = REPO_ROOT / "data/objects"
    ids = {kind: sorted(p.name for p in objects.glob(f"{kind}_*")) for kind in KINDS}
    if not any(ids.values()):
        raise SystemExit("no objects under data/objects: run `dvc repro keypoints` first")
    rows = []
    for kind, names in ids.items():
        if not names:
            continue
        com, mass, _ = read_meta(objects / names[0] / "meta.json")
        _, points, normals = read_keypoints(REPO_ROOT / "data/keypoints" / names[0] / "sampled.npy")
        pairs = _holding_pairs(points, normals, com, mass, base, args.pairs)
        for gravity in (True, False):
            config = dataclasses.replace(base, gravity=gravity)
            exact = _seconds_a_pair(points, normals, com, mass, pairs, config, directions)
            for alpha in args.alpha:
                general = _seconds_a_pair(points, normals, com, mass, pairs,
                                          dataclasses.replace(config, torsion_alpha=alpha),
                                          directions)
                rows.append((general, exact))
                print(f"{names[0]:24s} gravity {'on ' if gravity else 'off'} alpha {alpha:4.2f}: "
                      f"{general:6.3f} s a pair, alpha = 2 {1e3 * exact:7.2f} ms "
                      f"({general / exact:5.0f}x) over {len(pairs)} pairs")
    general = statistics.median(r[0] for r in rows)
    exact = statistics.median(r[1] for r in rows)
    print(f"\nmedian over objects, gravity and alpha: the general path {general:.3f} s a pair at "
          f"{args.directions} directions, alpha = 2 {1e3 * exact:.2f} ms ({general / exact:.0f}x)")


if __name__ == "__main__":
    main()
