"""Benchmark: the simulation of two checkouts on the same grasps, their critical masses and time.

    PYTHONPATH=<checkout A>/src .venv/bin/python benchmarks/sim_checkouts.py run a.json [--per-kind 3]
    PYTHONPATH=<checkout B>/src .venv/bin/python benchmarks/sim_checkouts.py run b.json [--per-kind 3]
    .venv/bin/python benchmarks/sim_checkouts.py compare a.json b.json

``run`` bisects, one grasp after another on one core, the ten Fig. 10 grasps and, for
``--per-kind`` objects of each shape drawn as ``generate`` draws sizes (seeded from ``base.seed``),
the chord through the centre of mass across the narrowest width and one 6 mm off it, as the
``simulate`` stage does (``experiments.simulate_grasp``, the stage's approach fan); it writes each
grasp's result and seconds. ``compare`` prints how many critical masses differ, by how many
bisection steps, and the median and total time ratio of the second run to the first. Made to
check a change of the simulator against the commit before it, on meshes alone (no pipeline data).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

import stablegrasp  # noqa: F401  (before NumPy: the stages' CPU kernels, stablegrasp.kernels)
import numpy as np

from stablegrasp.grasp import approach_angles
from stablegrasp.params import load_params, rng
from stablegrasp.shapes import KINDS, build_mesh, draw_sizes, mass_properties
from stablegrasp.sim.critical_mass import resolution
from stablegrasp.sim.experiments import FIG10, fig10_box, fig10_pairs, simulate_grasp
from stablegrasp.sim.grasps import intuitive_pair
from stablegrasp.sim.scene import SimConfig, SimObject

#: The second chord's offset from the centre of mass (m): off the axis, and higher.
OFF_CENTRE = np.array([0.004, -0.003, 0.004])


def cases(params: dict[str, Any], per_kind: int) -> list[tuple[str, SimObject, np.ndarray, np.ndarray]]:
    """(name, object, c1 (3,), c2 (3,)) of every grasp ``run`` bisects."""
    gen, out = params["generate"], []
    for index, size, _, _ in FIG10:
        _, box = fig10_box(np.asarray(size), float(gen["density"]))
        for span, (c1, c2) in fig10_pairs(np.asarray(size)).items():
            out.append((f"box_{index}:{span}", box, c1, c2))
    for kind in KINDS:
        stream = rng(int(params["base"]["seed"]), "sim_checkouts", kind)
        for k in range(per_kind):
            sizes = draw_sizes(kind, gen["sizes"], stream)
            mesh = build_mesh(kind, sizes, float(stream.uniform(0.0, 2.0 * np.pi)),
                              gen["mesh"]["sphere_subdivisions"], gen["mesh"]["sections"])
            props = mass_properties(mesh, float(gen["density"]))
            obj = SimObject.from_record(mesh, props)
            for name, centre in (("centre", props["center_of_mass"]),
                                 ("off", props["center_of_mass"] + OFF_CENTRE)):
                out.append((f"{kind}_{k}:{name}", obj, *intuitive_pair(mesh, centre)))
    return out


def run(path: str, per_kind: int) -> None:
    params = load_params()
    config = SimConfig.from_params(params)
    angles = tuple(float(a) for a in approach_angles(int(params["simulate"]["approach_angles"])))
    results = {}
    for name, obj, c1, c2 in cases(params, per_kind):
        start = time.perf_counter()
        result = simulate_grasp(obj, c1, c2, angles, config)
        results[name] = {**result, "seconds": time.perf_counter() - start}
    with open(path, "w", encoding="utf-8") as fh:
        json.dump({"resolution": resolution(config), "grasps": results}, fh, indent=1)
    print(f"{len(results)} grasps in {sum(r['seconds'] for r in results.values()):.1f} s")


def compare(first: dict[str, Any], second: dict[str, Any]) -> dict[str, Any]:
    """The grasps of both runs (``run``'s JSON): how many critical masses differ, the bisection
    steps of each difference, and the second run's time over the first's."""
    a, b = first["grasps"], second["grasps"]
    names = sorted(set(a) & set(b))
    step = float(first["resolution"])
    steps = [round(abs(a[n]["critical_mass"] - b[n]["critical_mass"]) / step) for n in names]
    ratios = [b[n]["seconds"] / a[n]["seconds"] for n in names]
    return {"grasps": len(names), "differ": sum(s > 0 for s in steps),
            "steps": sorted(s for s in steps if s > 0),
            "median_time_ratio": statistics.median(ratios),
            "total_time_ratio": sum(b[n]["seconds"] for n in names) / sum(a[n]["seconds"] for n in names)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    one = sub.add_parser("run")
    one.add_argument("out")
    one.add_argument("--per-kind", type=int, default=3)
    two = sub.add_parser("compare")
    two.add_argument("first")
    two.add_argument("second")
    args = parser.parse_args()
    if args.command == "run":
        run(args.out, args.per_kind)
        return
    with open(args.first, encoding="utf-8") as fa, open(args.second, encoding="utf-8") as fb:
        print(json.dumps(compare(json.load(fa), json.load(fb)), indent=2))


if __name__ == "__main__":
    main()
