"""Benchmark: the cost of one knock trial and of one critical-mass bisection on this machine.

    .venv/bin/python benchmarks/bench_sim.py [--repeats 5]

Times :func:`stablegrasp.sim.trial.run_trial` (plan, approach, close, carry, then the ball in a
fresh world restored to the held state) and :func:`stablegrasp.sim.critical_mass.critical_mass`
at the defaults of ``params.yaml`` on Fig. 10's box 1 grasped across its longer side; prints
medians as JSON. The baseline is a bisection that grasps and carries anew for every trial:
(its trials) x (one trial). The ``simulate`` stage costs about (its grasps) x (bisection) / n_jobs.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import stablegrasp  # noqa: F401  (before NumPy: the stages' CPU kernels, stablegrasp.kernels)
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
    trial_s, bisection_s = statistics.median(trial), statistics.median(bisection)
    print(json.dumps({"trial_s": trial_s, "bisection_s": bisection_s,
                      "trials_per_bisection": trials, "carry_every_trial_s": trials * trial_s,
                      "speedup": trials * trial_s / bisection_s, "repeats": args.repeats},
                     indent=2))


if __name__ == "__main__":
    main()
