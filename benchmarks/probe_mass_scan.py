"""The bisection's premise: every ball up to the critical mass survives, every heavier one breaks.

    .venv/bin/python benchmarks/probe_mass_scan.py [--kinds sphere box ...] [--masses 64] [--n-jobs 2]

``critical_mass`` bisects the ball's mass, so it finds one threshold only if the trials are
monotone in the mass. This probe tests that on the ``simulate`` stage's own grasps: the validity
grasps of the shapes in ``--kinds`` and, for ``box``, the ten Fig. 10 grasps, as the workspace's
``reports/figures/simulate/grasps.csv`` lists them (run ``dvc repro`` first), at this checkout's
``params.yaml``. Each grasp is rebuilt from the file (its object from ``data/objects``, or the
Fig. 10 box; its contacts and approach angle), bisected again, and tried once with each of
``--masses`` balls evenly spaced up to the upper bound of ``simulate.mass_bounds``. At the
default 64, or any count that divides 128 at the default bounds and tolerance, every mass scanned
is one the bisection could have tried.

One JSON line per grasp: the trials (``S`` survived, ``.`` broke), the lightest ball that broke
it, how often a ball survived right after a lighter one broke the grasp, and on how many masses
the rebuilt bisection's critical mass predicts the trial wrongly. Then per kind, the totals and
Spearman rho between the stage's critical masses and the rebuilt ones (within objects, pooled as
the stage pools): ``grasps.csv`` keeps six significant digits of each contact and angle, so this
rho says how much a perturbation of about a micrometre and a microradian reorders the grasps.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

import stablegrasp  # noqa: F401  (before NumPy: the stages' CPU kernels, stablegrasp.kernels)
import numpy as np
from joblib import delayed

from knock_agreement import GRASPS_CSV, read_run
from stablegrasp.errors import InputError, run_stage
from stablegrasp.grasp import Grasp
from stablegrasp.params import REPO_ROOT, load_params
from stablegrasp.shapes import KINDS
from stablegrasp.sim.critical_mass import critical_mass
from stablegrasp.sim.experiments import FIG10, fig10_box, in_parallel, pooled_spearman
from stablegrasp.sim.inputs import load_mesh
from stablegrasp.sim.scene import SimConfig, SimObject
from stablegrasp.sim.trial import run_trial
from stablegrasp.storage import load_json

#: ``--kinds`` beside the shapes: the Fig. 10 boxes.
BOX = "box"


def chosen_rows(rows: list[dict[str, str]], kinds: list[str]) -> list[dict[str, str]]:
    """The rows of ``kinds`` that the Panda executed and that held the object: validity grasps
    of the shapes, Fig. 10 grasps of ``box``."""
    return [r for r in rows if r["kind"] in kinds and r["feasible"] == "True" and r["held"] == "True"
            and r["group"] == ("fig10" if r["kind"] == BOX else "validity")]


def rebuilt_object(oid: str, density: float) -> SimObject:
    """The object ``oid`` of a grasps.csv row: a Fig. 10 box (``box_<index>``) or a test object."""
    boxes = {f"box_{index}": size for index, size, _, _ in FIG10}
    if oid in boxes:
        return fig10_box(np.asarray(boxes[oid]), density)[1]
    folder = REPO_ROOT / "data" / "objects" / oid
    return SimObject.from_record(load_mesh(folder / "mesh.obj"), load_json(folder / "meta.json"))


def rebuilt_grasp(row: dict[str, str]) -> Grasp:
    """The grasp of a grasps.csv row (its contacts p1, p2 and approach angle, as written)."""
    try:
        return Grasp(np.array(row["p1"].split(), dtype=np.float64),
                     np.array(row["p2"].split(), dtype=np.float64), float(row["angle"]))
    except ValueError:
        raise InputError(REPO_ROOT / GRASPS_CSV,
                         f"row {row['object']} {row['name']}: unreadable contacts or angle") from None


def bisect(obj: SimObject, grasp: Grasp, config: SimConfig) -> float:
    """The critical mass (kg) of ``grasp`` on ``obj``, bisected afresh."""
    return critical_mass(obj, grasp, config).critical_mass


def survives(obj: SimObject, grasp: Grasp, mass: float, config: SimConfig) -> bool:
    """Whether ``grasp`` keeps ``obj`` through one trial with a ball of ``mass`` kg."""
    return run_trial(obj, grasp, mass, config).survived


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kinds", nargs="+", default=[*KINDS, BOX], choices=[*KINDS, BOX])
    parser.add_argument("--masses", type=int, default=64)
    parser.add_argument("--n-jobs", type=int, default=2)
    args = parser.parse_args()
    if args.masses < 1:
        parser.error("--masses: give a count >= 1")
    params = load_params()
    config = SimConfig.from_params(params)
    density = float(params["generate"]["density"])
    rows = chosen_rows(read_run("workspace"), args.kinds)
    objects = {oid: rebuilt_object(oid, density) for oid in dict.fromkeys(r["object"] for r in rows)}
    grasps = [rebuilt_grasp(r) for r in rows]
    masses = [config.mass_bounds[1] * k / args.masses for k in range(1, args.masses + 1)]
    calls = [delayed(bisect)(objects[r["object"]], g, config) for r, g in zip(rows, grasps)]
    calls += [delayed(survives)(objects[r["object"]], g, m, config)
              for r, g in zip(rows, grasps) for m in masses]
    done = in_parallel(iter(calls), len(calls), "mass scan", args.n_jobs)
    by_kind = defaultdict(lambda: defaultdict(list))
    for i, row in enumerate(rows):
        kg = done[i]
        held = done[len(rows) + i * args.masses:len(rows) + (i + 1) * args.masses]
        broke = [m for m, ok in zip(masses, held) if not ok]
        line = {"kind": row["kind"], "object": row["object"], "name": row["name"],
                "stage_critical_mass": float(row["critical_mass"]), "critical_mass": kg,
                "trials": "".join("S" if ok else "." for ok in held),
                "lightest_breaking": broke[0] if broke else None,
                "survived_after_a_break": sum(b and not a for a, b in zip(held, held[1:])),
                "bisection_wrong": sum((m <= kg) != ok for m, ok in zip(masses, held))}
        print(json.dumps(line), flush=True)
        for key in ("object", "stage_critical_mass", "critical_mass", "survived_after_a_break",
                    "bisection_wrong"):
            by_kind[row["kind"]][key].append(line[key])
    for kind, got in by_kind.items():
        rho = pooled_spearman(got["stage_critical_mass"], got["critical_mass"], got["object"])
        shift = np.abs(np.subtract(got["stage_critical_mass"], got["critical_mass"]))
        print(json.dumps({"kind": kind, "grasps": len(got["object"]),
                          "trials": len(got["object"]) * args.masses,
                          "bisection_wrong": sum(got["bisection_wrong"]),
                          "survived_after_a_break": sum(got["survived_after_a_break"]),
                          "rho_stage_rebuilt": None if rho is None else round(rho, 4),
                          "stage_rebuilt_differ": int((shift > 0).sum()),
                          "stage_rebuilt_max_kg": float(shift.max())}))


if __name__ == "__main__":
    run_stage(main)
