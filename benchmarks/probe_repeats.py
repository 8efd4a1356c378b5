"""Repeatability: the ``simulate`` stage's critical masses under micrometre moves of the contacts,
and the issue's figures on the median of several runs.

    .venv/bin/python benchmarks/probe_repeats.py [--repeats 5] [--jitter-um 1] [--n-jobs 2] [--json]

It builds the stage's grasps as the stage does (``experiments.build_jobs`` on ``params.yaml``:
the four grasps of every test object, the validity and zero pairs, Fig. 10's boxes) and bisects
each of them ``--repeats`` times. The first run is the stage's own; in each other run both
contacts of every grasp move by ``--jitter-um`` in random directions (seeded from ``base.seed``),
far below anything a hand could place. One ``critical-mass`` answer moves with a nanometre (the
README), and this probe says how much that matters to the stage's figures. Per shape it prints:

* ``rho``: rho(S, critical mass) over the validity grasps, the stage's ``spearman``, of the first
  run and of the median run;
* ``between``: the median over pairs of runs of rho between their critical masses (how alike a
  micrometre leaves the ranking of the validity grasps), and ``sd``: the median over those
  grasps of the standard deviation of a grasp's critical masses (kg), both over the validity
  grasps the Panda executed in every run;
* the medians over objects of the network's, the analytic best's and the intuitive grasp's
  critical mass, of the first run and of the median run;

then Fig. 10's critical masses, and the issue's claims (``experiments.claims``), of the first
run and of the median run. The
median run of a grasp is the run whose critical mass is the median of its runs
(``critical_mass.median_run``), taken whole (how the grasp gave way, where the pads held), so
the figures of the median run are the stage's figures computed on it (``experiments.figures``).
With ``--json``, one JSON object with every run's critical masses instead.
"""

from __future__ import annotations

import argparse
import itertools
import json
from dataclasses import replace

import numpy as np

from stablegrasp.errors import run_stage
from stablegrasp.params import REPO_ROOT, load_params, rng
from stablegrasp.shapes import KINDS
from stablegrasp.sim.critical_mass import median_run, moved_contacts
from stablegrasp.sim.experiments import (Job, Paths, add_measures, build_jobs, figures,
                                         pooled_spearman, run_jobs)
from stablegrasp.sim.scene import SimConfig

NAMES = ("network", "analytic_best", "intuitive")


def jittered(jobs: list[Job], distance: float, gen: np.random.Generator) -> list[Job]:
    """``jobs`` with each contact moved by ``distance`` (m) in a random direction."""
    return [replace(job, **dict(zip(("p1", "p2"), moved_contacts(job.p1, job.p2, distance, gen))))
            for job in jobs]


def median_results(runs: list[list[dict]]) -> list[dict]:
    """Per grasp, the result of its median run (``critical_mass.median_run``)."""
    return [run_results[median_run([r["critical_mass"] for r in run_results])]
            for run_results in zip(*runs)]


def executed(jobs: list[Job], runs: list[list[dict]], kind: str) -> list[int]:
    """The indices of ``kind``'s validity grasps the Panda executed in every run."""
    return [i for i, j in enumerate(jobs) if j.kind == kind and j.group == "validity"
            and all(run[i]["feasible"] for run in runs)]


def between(jobs: list[Job], runs: list[list[dict]], kind: str) -> float | None:
    """The median over pairs of runs of rho between their ``executed`` grasps' critical masses."""
    keep = executed(jobs, runs, kind)
    objects = [jobs[i].oid for i in keep]
    rhos = [pooled_spearman([a[i]["critical_mass"] for i in keep],
                            [b[i]["critical_mass"] for i in keep], objects)
            for a, b in itertools.combinations(runs, 2)]
    rhos = [r for r in rhos if r is not None]
    return float(np.median(rhos)) if rhos else None


def spread(jobs: list[Job], runs: list[list[dict]], kind: str) -> float | None:
    """The median over the ``executed`` grasps of the standard deviation of their masses (kg)."""
    keep = executed(jobs, runs, kind)
    if not keep:
        return None
    return float(np.median([np.std([run[i]["critical_mass"] for run in runs]) for i in keep]))


def _number(value: float | None, digits: int = 3) -> str:
    return "   -  " if value is None else f"{value:+.{digits}f}"


def _kg(value: float | None) -> str:
    """A median critical mass, or "-" where the shape has no such grasp (no network model)."""
    return "-" if value is None else f"{value:.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--jitter-um", type=float, default=1.0)
    parser.add_argument("--n-jobs", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.repeats < 2:
        parser.error("--repeats must be at least 2")
    params = load_params()
    seed = int(params["base"]["seed"])
    config = SimConfig.from_params(params)
    builder = build_jobs(params, Paths.under(REPO_ROOT), config)
    gen = rng(seed, "probe_repeats")
    runs = []
    for k in range(args.repeats):
        jobs = builder.jobs if k == 0 else jittered(builder.jobs, args.jitter_um * 1e-6, gen)
        runs.append(add_measures(builder, jobs, run_jobs(jobs, builder.objects, config, args.n_jobs)))
    jobs = builder.jobs  # the stage's grasps: S and epsilon are theirs in every run
    first, middle = runs[0], median_results(runs)
    stats = {name: figures(jobs, results, seed, config) for name, results in
             (("first", first), ("median", middle))}
    if args.json:
        print(json.dumps({"repeats": args.repeats, "jitter_um": args.jitter_um,
                          "grasps": [{"group": j.group, "kind": j.kind, "object": j.oid,
                                      "name": j.name, "S": j.S,
                                      "critical_mass": [run[i]["critical_mass"] for run in runs]}
                                     for i, j in enumerate(jobs)],
                          "claims": {name: m["claims"] for name, m in stats.items()}}))
        return
    print(f"{args.repeats} runs, contacts moved by {args.jitter_um:g} um in all but the first; "
          "first / median run")
    print(f"{'shape':18} {'rho':>15} {'between':>8} {'sd kg':>6}  "
          + "  ".join(f"{n:>13}" for n in NAMES))
    for kind in KINDS:
        if kind not in stats["first"]:
            continue
        rho = [stats[run][kind]["spearman"] for run in ("first", "median")]
        masses = "  ".join(f"{_kg(stats['first'][kind][n]):>6}/{_kg(stats['median'][kind][n])}"
                           for n in NAMES)
        sd, alike = spread(jobs, runs, kind), between(jobs, runs, kind)
        print(f"{kind:18} {_number(rho[0])}/{_number(rho[1])} {_number(alike):>8} "
              f"{'   -' if sd is None else f'{sd:6.3f}'}  {masses}")
    for first_row, median_row in zip(stats["first"]["fig10"], stats["median"]["fig10"]):
        print(f"Fig. 10 box {first_row['index']}: " + ", ".join(
            f"{span}er span {first_row[span]['critical_mass']:.3f}/"
            f"{median_row[span]['critical_mass']:.3f} kg" for span in ("short", "long")))
    for name, m in stats.items():
        c = m["claims"]
        print(f"claims, {name} run: Fig. 10 {c['fig10']['longer_holds_more']} of "
              f"{c['fig10']['boxes']} (S agrees {c['fig10']['S_agrees']}); "
              f"rho >= {c['spearman']['threshold']} on {c['spearman']['met']}; "
              f"network on {c['network']['met']} "
              f"(within resolution: {c['network']['within_resolution']})")


if __name__ == "__main__":
    run_stage(main)
