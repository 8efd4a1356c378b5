"""Robustness: how far Fig. 10's ordering survives a small shift of the grasp line.

    .venv/bin/python benchmarks/probe_fig10.py [--shifts-mm -4 -2 -1 0 1 2 4] [--n-jobs 2]

The ``simulate`` stage grasps each of the paper's five boxes (``experiments.FIG10``) exactly
through its centroid, across its shorter and its longer horizontal side. This probe repeats those
ten bisections (``critical_mass``, the defaults of ``params.yaml``) with the grasp line moved
vertically by each of ``--shifts-mm``, the knock following the grasp as the design fixes it. A
shift of 0 reproduces the stage's Fig. 10 exactly. It prints one JSON line per bisection (box,
span, shift, critical mass, how the grasp gave way), then, per shift, in how many boxes the
longer span held the heavier ball, and per box at how many shifts it did: an ordering that flips
under a millimetre is within the simulation's sensitivity, not a property of the grasp.
"""

from __future__ import annotations

import argparse
import json

import stablegrasp  # noqa: F401  (before NumPy: the stages' CPU kernels, stablegrasp.kernels)
import numpy as np
from joblib import delayed

from stablegrasp.grasp import Grasp
from stablegrasp.params import load_params
from stablegrasp.sim.critical_mass import critical_mass
from stablegrasp.sim.experiments import FIG10, fig10_box, fig10_pairs, in_parallel
from stablegrasp.sim.scene import SimConfig

SPANS = ("short", "long")


def bisect(size: tuple[float, float, float], span: str, shift: float, density: float,
           config: SimConfig) -> tuple[float, str | None]:
    """Critical mass (kg) and failure of the box of ``size`` (m) gripped from above across
    ``span``, with the grasp line ``shift`` m above its centroid."""
    extent = np.asarray(size)
    _, obj = fig10_box(extent, density)
    up = np.array([0.0, 0.0, shift])
    c1, c2 = fig10_pairs(extent)[span]
    result = critical_mass(obj, Grasp(c1 + up, c2 + up, np.pi / 2), config)
    return result.critical_mass, result.failure


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shifts-mm", type=float, nargs="+",
                        default=[-4.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0])
    parser.add_argument("--n-jobs", type=int, default=2)
    args = parser.parse_args()
    params = load_params()
    config = SimConfig.from_params(params)
    density = float(params["generate"]["density"])
    jobs = [(index, size, span, mm) for index, size, _, _ in FIG10 for span in SPANS
            for mm in args.shifts_mm]
    calls = (delayed(bisect)(size, span, mm / 1000, density, config)
             for _, size, span, mm in jobs)
    mass = {}
    for (index, _, span, mm), (kg, failure) in zip(
            jobs, in_parallel(calls, len(jobs), "fig10 shifts", args.n_jobs)):
        mass[index, span, mm] = kg
        print(json.dumps({"box": index, "span": span, "shift_mm": mm, "critical_mass": kg,
                          "failure": failure}), flush=True)
    boxes = [index for index, *_ in FIG10]
    longer = {(index, mm): mass[index, "long", mm] > mass[index, "short", mm]
              for index in boxes for mm in args.shifts_mm}
    print(json.dumps({"longer_holds_more_by_shift_mm":
                      {str(mm): sum(longer[i, mm] for i in boxes) for mm in args.shifts_mm},
                      "boxes": len(boxes)}))
    print(json.dumps({"shifts_where_longer_holds_more_by_box":
                      {str(i): sum(longer[i, mm] for mm in args.shifts_mm) for i in boxes},
                      "shifts": len(args.shifts_mm)}))


if __name__ == "__main__":
    main()
