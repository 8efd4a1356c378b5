"""Fidelity: the torsion a pybullet pinch resists, against the stability model's torsion limit.

    .venv/bin/python benchmarks/probe_torsion.py [--max-torque 3.0]

For objects held at P through the centre of mass by the Panda at the defaults of ``params.yaml``
(Fig. 10's five boxes, each across its shorter and its longer span, and a cylinder), and for the
default ``torsion_k`` and two larger ones (smaller pad spinning friction mu / sqrt(k)), it ramps
a torque about the grasp axis (:func:`stablegrasp.sim.probe.torsion_capacity`) and prints, as
JSON, the torque at which the object gave way beside the model's torsion capacity for the same pair
(``mechanics.wrench_capacity`` of a unit moment about the grasp axis, on top of the weight), and
their ratio. A ratio of 1 is a simulator that implements the model's k; ``null`` is an object
that never gave way up to ``--max-torque``. Each pinch is probed with pybullet's cone friction on
(``simulate.cone_friction``, the default) and off (see ``stablegrasp.sim.scene``).
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json

import stablegrasp  # noqa: F401  (before NumPy: the stages' CPU kernels, stablegrasp.kernels)
import numpy as np
import trimesh

from stablegrasp.grasp import Grasp
from stablegrasp.mechanics import StabilityConfig, wrench_capacity
from stablegrasp.params import load_params
from stablegrasp.sim.experiments import FIG10, fig10_box, fig10_pairs
from stablegrasp.sim.probe import torsion_capacity
from stablegrasp.sim.scene import SimConfig, SimObject

TORSION_K = (1.0e4, 1.0e5, 1.0e6)
CYLINDER = (0.02, 0.08)  # radius, height (m)


def _objects(density: float) -> list[tuple[str, SimObject, np.ndarray, np.ndarray, np.ndarray]]:
    """(name, object, c1, c2, outward normal at c1) of each probed pinch."""
    out = []
    for index, size, _, _ in FIG10:
        size = np.asarray(size)
        _, obj = fig10_box(size, density)
        for span, (c1, c2) in fig10_pairs(size).items():
            out.append((f"box {index} {span}", obj, c1, c2, (c1 - c2) / np.linalg.norm(c1 - c2)))
    radius, height = CYLINDER
    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=64)
    mesh.apply_translation([0.0, 0.0, height / 2])
    c1, c2 = np.array([radius, 0.0, height / 2]), np.array([-radius, 0.0, height / 2])
    out.append(("cylinder", SimObject.from_mesh(mesh, mesh.volume * density), c1, c2,
                np.array([1.0, 0.0, 0.0])))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-torque", type=float, default=3.0)
    args = parser.parse_args()
    params = load_params()
    for name, obj, c1, c2, normal in _objects(float(params["generate"]["density"])):
        for cone, k in itertools.product((True, False), TORSION_K):
            varied = copy.deepcopy(params)
            varied["label"]["torsion_k"] = k
            varied["simulate"]["cone_friction"] = cone
            model = wrench_capacity(c1, normal, c2, -normal, [0, 0, 0, *normal],
                                    center=obj.center_of_mass, mass=obj.mass,
                                    config=StabilityConfig.from_params(varied["label"]))
            config = SimConfig.from_params(varied)
            sim = torsion_capacity(obj, Grasp(c1, c2, np.pi / 2), config, args.max_torque)
            print(json.dumps({"object": name, "mass_kg": round(obj.mass, 4), "cone_friction": cone,
                              "torsion_k": k, "pad_spinning_m": config.pad_spinning,
                              "model_Nm": round(model, 4),
                              "pybullet_Nm": None if sim is None else round(sim, 4),
                              "ratio": None if sim is None else round(sim / model, 2)}),
                  flush=True)


if __name__ == "__main__":
    main()
