"""Benchmark of the checks `label` and `predict` run on a user's cloud besides their answer.

Times ``stablegrasp.loader.stray_points`` (points apart from the rest),
``stablegrasp.loader.table_plane`` (a table or floor the scan took in) and the crop at that
plane (``TablePlane.kept`` and ``apart``, ``--crop-table``'s) on clouds of a 5 x 4 x 7 cm box
standing on a table out to 30 cm, with 0.5 mm of noise, from 2 000 to a million points, and
prints each one's median wall time and its ratio to ``canonical_rows`` (the sort of the cloud
that both commands make anyway), measured in the same run, and how many of the table's points
the crop keeps. It fails unless the table is named and no point is taken for a stray (there
are none).

    .venv/bin/python benchmarks/bench_cloud_checks.py [--sizes 2000 100000 1000000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from stablegrasp.loader import canonical_rows, stray_points, table_plane

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers_data import on_a_table  # noqa: E402  (the tests' scene, the same points)

#: The table's radius (m) and the scan's noise (m) around the tests' 5 x 4 x 7 cm box.
TABLE_RADIUS = 0.3
NOISE = 5e-4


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
    print(f"{'points':>9} {'sort ms':>9} {'strays ms':>10} {'x sort':>7} {'table ms':>9} "
          f"{'x sort':>7} {'crop ms':>8} {'x sort':>7}  table named; of its points kept")
    for size in args.sizes:
        points, on_table = on_a_table(TABLE_RADIUS, size, noise=NOISE)
        repeats = 5 if size <= 100_000 else 1
        table_plane(points[:2000])  # imports and first calls out of the timing
        sort = median_seconds(lambda: canonical_rows(points), repeats)
        strays = median_seconds(lambda: stray_points(points), repeats)
        table = median_seconds(lambda: table_plane(points), repeats)
        found = table_plane(points)
        if not len(found.rows) or len(stray_points(points).rows):
            raise SystemExit(f"the table of the {size}-point cloud was not named, or strays were")
        crop = median_seconds(lambda: found.apart(points, found.kept(points)), repeats)
        kept = int(found.kept(points)[:on_table].sum())
        print(f"{size:>9} {sort * 1e3:>9.1f} {strays * 1e3:>10.1f} {strays / sort:>7.1f} "
              f"{table * 1e3:>9.1f} {table / sort:>7.1f} {crop * 1e3:>8.1f} {crop / sort:>7.1f}  "
              f"{len(found.rows)} points, reach {found.reach:.1f}; {kept}")


if __name__ == "__main__":
    main()
