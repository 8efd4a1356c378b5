"""Stage ``simulate``: critical ball masses in pybullet (four grasps, validity of S, Fig. 10)."""

import logging

from stablegrasp.params import REPO_ROOT, load_params
from stablegrasp.sim.experiments import Paths, simulate

if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    simulate(load_params(), Paths.under(REPO_ROOT))
