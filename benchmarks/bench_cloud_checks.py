"""Benchmark of the checks `label` and `predict` run on a user's cloud besides their answer.

Times ``stablegrasp.loader.stray_points`` (points apart from the rest) and
``stablegrasp.loader.table_plane`` (a table or floor the scan took in) on clouds of a 5 x 4 x 7
cm box standing on a table out to 30 cm, with 0.5 mm of noise, from 2 000 to a million points,
and prints each one's median wall time and its ratio to ``canonical_rows`` (the sort of the
cloud that both commands make anyway), measured in the same run. It fails unless the table is
named and no point is taken for a stray (there are none).

    .venv/bin/python benchmarks/bench_cloud_checks.py [--sizes 2000 100000 1000000]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from stablegrasp.loader import canonical_rows, stray_points, table_plane

#: The box's half sides and the table's radius (m).
HALF = np.array([0.025, 0.02, 0.035])
TABLE_RADIUS = 0.3


def box_on_a_table(count: int, gen: np.random.Generator) -> np.ndarray:
    """``(count, 3)`` points: the box's four sides and top, the table around it at z = 0 (each
    share by its area), 0.5 mm of noise."""
    sides = 4.0 * np.array([HALF[1] * HALF[2], HALF[1] * HALF[2], HALF[0] * HALF[2],
                            HALF[0] * HALF[2], HALF[0] * HALF[1]])
    table_area = np.pi * TABLE_RADIUS ** 2 - 4.0 * HALF[0] * HALF[1]
    on_box = int(round(count * sides.sum() / (sides.sum() + table_area)))
    face = gen.choice(5, size=on_box, p=sides / sides.sum())
    box = gen.uniform(-HALF, HALF, (on_box, 3))
    axis, sign = np.array([0, 0, 1, 1, 2])[face], np.array([1, -1, 1, -1, 1])[face]
    box[np.arange(on_box), axis] = sign * HALF[axis]
    radius = TABLE_RADIUS * np.sqrt(gen.uniform(0.0, 1.0, 2 * (count - on_box)))
    angle = gen.uniform(0.0, 2.0 * np.pi, len(radius))
    table = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(len(radius))])
    table = table[~np.all(np.abs(table[:, :2]) <= HALF[:2], axis=1)][:count - on_box]
    points = np.vstack([table, box + [0.0, 0.0, HALF[2]]])
    return points + gen.normal(0.0, 5e-4, points.shape)


def median_seconds(run, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2000, 100_000, 1_000_000])
    args = parser.parse_args()
    gen = np.random.default_rng(0)
    print(f"{'points':>9} {'sort ms':>9} {'strays ms':>10} {'x sort':>7} {'table ms':>9} "
          f"{'x sort':>7}  table named")
    for size in args.sizes:
        points = box_on_a_table(size, gen)
        repeats = 5 if size <= 100_000 else 1
        table_plane(points[:2000])  # imports and first calls out of the timing
        sort = median_seconds(lambda: canonical_rows(points), repeats)
        strays = median_seconds(lambda: stray_points(points), repeats)
        table = median_seconds(lambda: table_plane(points), repeats)
        found = table_plane(points)
        named = f"{len(found.rows)} points, reach {found.reach:.1f}" if len(found.rows) else "no"
        print(f"{size:>9} {sort * 1e3:>9.1f} {strays * 1e3:>10.1f} {strays / sort:>7.1f} "
              f"{table * 1e3:>9.1f} {table / sort:>7.1f}  {named}")
        if not len(found.rows) or len(stray_points(points).rows):
            raise SystemExit(f"the table of the {size}-point cloud was not named, or strays were")


if __name__ == "__main__":
    main()
