"""Benchmark: the cost of one knock trial and of one critical-mass bisection on this machine.

    .venv/bin/python benchmarks/bench_sim.py [--repeats 5]

Times :func:`stablegrasp.sim.trial.run_trial` (a fresh DIRECT world, plan, approach, close,
carry, ball) and :func:`stablegrasp.sim.critical_mass.critical_mass` at the defaults of
``params.yaml`` on Fig. 10's box 1 grasped across its longer side; prints medians as JSON. The
``simulate`` stage costs about (its grasps) x (bisection) / n_jobs.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from stablegrasp.grasp import Grasp
from stablegrasp.params import load_params
from stablegrasp.sim.critical_mass import critical_mass
from stablegrasp.sim.experiments import FIG10, fig10_pairs
from stablegrasp.sim.scene import SimConfig, SimObject, box_mesh
from stablegrasp.sim.trial import run_trial


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    params = load_params()
    config = SimConfig.from_params(params)
    size = np.asarray(FIG10[0][1])
    mesh = box_mesh(size, [0.0, 0.0, size[2] / 2])
    obj = SimObject.from_mesh(mesh, mesh.volume * float(params["generate"]["density"]))
    c1, c2 = fig10_pairs(size)["long"]
    grasp = Grasp(c1, c2, np.pi / 2)
    trial, bisection, trials = [], [], 0
    for _ in range(args.repeats):
        start = time.perf_counter()
        run_trial(obj, grasp, 0.3, config)
        trial.append(time.perf_counter() - start)
        start = time.perf_counter()
        trials = critical_mass(obj, grasp, config).trials
        bisection.append(time.perf_counter() - start)
    print(json.dumps({"trial_s": statistics.median(trial), "bisection_s": statistics.median(bisection),
                      "trials_per_bisection": trials, "repeats": args.repeats}, indent=2))


if __name__ == "__main__":
    main()
