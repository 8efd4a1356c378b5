"""How alike several runs of the ``simulate`` stage rank the same grasps, and how S ranks them.

    .venv/bin/python benchmarks/knock_agreement.py RUN RUN [RUN ...] [--json]

Each RUN is a ``grasps.csv`` of the stage (a path), ``workspace`` (this checkout's
``reports/figures/simulate/grasps.csv``) or the name of a DVC experiment (``dvc exp run -n
NAME``), read from its git ref. The runs must hold the same grasps in the same order: runs of one
code state that differ only in the knock or the simulation (``simulate.aim_*``,
``simulate.knock_side``, ``simulate.time_step``, ...). Per shape, over the validity grasps the
Panda could execute, within each object and pooled over the objects as the stage pools them
(``experiments.pooled_spearman``), it prints:

* ``S``: rho(S, critical mass) of each run, the stage's ``spearman``;
* ``between``: rho between the critical masses of each two runs, over the grasps the ball reached
  in both (a grasp it never reached is credited the bisection's upper bound), with the 95 %
  bootstrap interval of each (``experiments.pooled_spearman_interval``, seeded from
  ``base.seed``): how far the physics ranks the grasps alike under the runs' knocks;
* ``S_mean``: rho(S, the critical mass averaged over the runs), S against several knocks at once.

Two runs whose knocks are mirror images of each other (``knock_side``) measure the same grasp
twice, up to the arm: their ``between`` is the experiment's own repeatability, and under the
reading of two parallel measurements its square root caps what any grasp measure can reach.
Two runs at different ``time_step`` measure the same knock twice, up to the integration: their
``between`` says whether the critical mass has converged in the step.
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import subprocess
from pathlib import Path

import stablegrasp  # noqa: F401  (before NumPy: the stages' CPU kernels, stablegrasp.kernels)
import numpy as np

from stablegrasp.errors import InputError, run_stage
from stablegrasp.params import REPO_ROOT, load_params, rng
from stablegrasp.shapes import KINDS
from stablegrasp.sim.experiments import pooled_spearman, pooled_spearman_interval

GRASPS_CSV = "reports/figures/simulate/grasps.csv"
#: The columns that name a grasp: two runs must agree on them row by row.
IDENTITY = ("group", "kind", "object", "name", "p1", "p2")
NEEDED = (*IDENTITY, "S", "feasible", "held", "impacted", "critical_mass")


def read_run(run: str, root: Path = REPO_ROOT) -> list[dict[str, str]]:
    """The rows of ``run``'s grasps.csv (see the module docstring for what ``run`` may be)."""
    path = root / GRASPS_CSV if run == "workspace" else Path(run)
    if path.is_file():
        text = path.read_text(encoding="utf-8")
    elif run == "workspace":
        raise InputError(path, "no such file (run `dvc repro` first)")
    elif run.endswith(".csv"):
        raise InputError(run, "no such file")
    else:
        text = _experiment_file(run, root)
    rows = list(csv.DictReader(io.StringIO(text)))
    missing = [c for c in NEEDED if rows and c not in rows[0]]
    if not rows or missing:
        raise InputError(run, f"not a grasps.csv of the simulate stage (lacks "
                              f"{', '.join(missing) or 'rows'})")
    return rows


def _experiment_file(name: str, root: Path) -> str:
    refs = subprocess.run(["git", "for-each-ref", "--format=%(refname)", "refs/exps"], cwd=root,
                          capture_output=True, text=True, check=False).stdout.split()
    found = [r for r in refs if r.rsplit("/", 1)[-1] == name]
    if len(found) != 1:
        raise InputError(name, "no such file or DVC experiment" if not found else
                         f"names {len(found)} DVC experiments; give a grasps.csv instead")
    shown = subprocess.run(["git", "show", f"{found[0]}:{GRASPS_CSV}"], cwd=root,
                           capture_output=True, text=True, check=False)
    if shown.returncode != 0:
        raise InputError(name, f"the experiment has no {GRASPS_CSV}")
    return shown.stdout


def agreement(runs: dict[str, list[dict[str, str]]], seed: int) -> dict[str, dict]:
    """Per shape of ``KINDS`` (those with validity grasps): {"S": {run: rho}, "between":
    [{"runs": [a, b], "rho": r, "interval": [low, high], "grasps": n}, ...], "S_mean": rho}
    (see the module docstring). ``runs``: name to rows, every run the same grasps."""
    names = list(runs)
    first = runs[names[0]]
    for name in names[1:]:
        rows = runs[name]
        if len(rows) != len(first) or any(a[c] != b[c] for a, b in zip(first, rows)
                                          for c in IDENTITY):
            raise InputError(name, f"holds other grasps than {names[0]} (runs of another code "
                                   "state or stage size cannot be compared row by row)")
    out: dict[str, dict] = {}
    for kind in KINDS:
        index = [i for i, r in enumerate(first) if r["group"] == "validity" and r["kind"] == kind
                 and r["feasible"] == "True"]
        if not index:
            continue
        objects = [first[i]["object"] for i in index]
        S = [float(first[i]["S"]) for i in index]
        mass = {n: [float(runs[n][i]["critical_mass"]) for i in index] for n in names}
        entry = {"S": {n: pooled_spearman(S, mass[n], objects) for n in names}, "between": []}
        for a, b in itertools.combinations(names, 2):
            both = [k for k, i in enumerate(index)
                    if all(runs[n][i]["held"] != "True" or runs[n][i]["impacted"] == "True"
                           for n in (a, b))]
            pick = [[values[k] for k in both] for values in (mass[a], mass[b], objects)]
            interval = pooled_spearman_interval(*pick, rng(seed, "knock_agreement", kind, a, b))
            entry["between"].append({"runs": [a, b], "grasps": len(both),
                                     "rho": pooled_spearman(*pick), "interval": interval})
        mean = np.mean([mass[n] for n in names], axis=0)
        entry["S_mean"] = pooled_spearman(S, list(mean), objects)
        out[kind] = entry
    return out


def _fmt(value: float | None) -> str:
    return "   -" if value is None else f"{value:+.2f}"


def table(result: dict[str, dict]) -> str:
    """``agreement``'s result as text: one block per shape."""
    lines = []
    for kind, entry in result.items():
        lines.append(f"{kind}: rho(S, mass) " + ", ".join(f"{n} {_fmt(r)}" for n, r in
                                                           entry["S"].items())
                     + f"; rho(S, mean mass) {_fmt(entry['S_mean'])}")
        for pair in entry["between"]:
            low, high = pair["interval"] or (None, None)
            lines.append(f"  {pair['runs'][0]} vs {pair['runs'][1]}: rho {_fmt(pair['rho'])} "
                         f"(95 % {_fmt(low)} to {_fmt(high)}) over {pair['grasps']} grasps")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", metavar="RUN")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args()
    if len(set(args.runs)) < 2:
        raise InputError("RUN", "give two different runs or more to compare")
    seed = int(load_params()["base"]["seed"])
    result = agreement({run: read_run(run) for run in args.runs}, seed)
    print(json.dumps(result, indent=1) if args.json else table(result))


if __name__ == "__main__":
    run_stage(main)
